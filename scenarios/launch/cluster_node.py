"""``sff cluster scheduler|worker``: Dask's own scheduler and worker for ``sff sweep --scheduler``, TLS required.

    sff cluster scheduler --certs DIR --host HOST --port 8786     # on one machine
    sff cluster worker tls://HOST:8786 --certs DIR                # on each worker machine

Each becomes (``exec``) Dask's command - ``dask scheduler`` / ``dask worker`` - with the role's
certificate of ``DIR/dask`` (``sff certs``; scenarios.ops.dask_tls) and encryption required, so
it listens on ``tls://`` only and refuses a peer without a certificate of the cluster's authority.
A worker runs without a nanny (a point's ``sff run`` dies with it), with ``--swarms K`` SWARM
resources and as many threads (one swarm per resource). Dask's own handlers stop either cleanly
on Ctrl-C or SIGTERM (the worker's running points stop with it; the scheduler runs them again
elsewhere). The dashboard is off, and of Dask's HTTP server only its health check answers.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from sff.scenarios.ops.dask_tls import NODE_ENV, DaskTLS, DaskTLSError

DEFAULT_PORT = 8786


def tls_address(text: str, what: str) -> tuple[str, int]:
    """(host, port) of ``tls://HOST:PORT``; a DaskTLSError naming ``what`` otherwise."""
    protocol, sep, rest = text.partition("://")
    host, colon, port = rest.rpartition(":")
    if not sep or protocol != "tls":
        raise DaskTLSError(f"{what} {text!r}: the cluster speaks TLS only; expected tls://HOST:PORT")
    if not colon or not host.strip("[]") or not port.isdigit() or not 0 < int(port) < 65536:
        raise DaskTLSError(f"{what} {text!r}: expected tls://HOST:PORT with a port in 1-65535")
    return host.strip("[]"), int(port)


def scheduler_argv(certs: Path, host: str, port: int) -> list[str]:
    tls = DaskTLS.of(certs, "scheduler")
    return [sys.executable, "-m", "distributed.cli.dask_scheduler", "--protocol", "tls", "--host", host,
            "--port", str(port), *tls.cli_args(), "--no-dashboard", "--dashboard-address", f"{host}:0"]


def worker_argv(scheduler: str, certs: Path, host: str | None, swarms: int, name: str | None,
                local_directory: Path | None) -> list[str]:
    tls_address(scheduler, "sff cluster worker")
    tls = DaskTLS.of(certs, "worker")
    argv = [sys.executable, "-m", "distributed.cli.dask_worker", scheduler, "--protocol", "tls", *tls.cli_args(),
            "--no-nanny", "--nthreads", str(swarms), "--resources", f"SWARM={swarms}", "--no-dashboard"]
    if host is not None:
        argv += ["--host", host, "--dashboard-address", f"{host}:0"]
    if name is not None:
        argv += ["--name", name]
    if local_directory is not None:
        argv += ["--local-directory", str(local_directory)]
    return argv


def become(argv: list[str]) -> None:
    """Replace this process by ``argv`` (so that Ctrl-C and SIGTERM reach Dask's own handlers)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(argv[0], argv, {**os.environ, **NODE_ENV})
