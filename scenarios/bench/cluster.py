"""``sff bench --cluster``: what running a Monte Carlo on a Dask cluster costs against a local sweep.

The same Monte Carlo (``samples`` paper runs of 10 s, the first follower's mass drawn from a normal)
runs twice: as a local sweep with ``--jobs 2``, and on a Dask scheduler with two one-swarm workers
that the bench starts on loopback (and ends), secured as a user's (``sff cluster``, mutual TLS with
certificates the bench writes) - or, with ``--netns``, the scheduler and the client
on one network namespace and a worker on each of two others (three machines on veth links). The
report gives both wall times and their ratio (the issue's target: the cluster within 1.3 x the
local sweep on this machine).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sff.scenarios.launch.montecarlo import MonteCarlo, parse_random
from sff.scenarios.launch.sweep import run_sweep
from sff.scenarios.ops.dask_tls import DASK_DIR, DaskTLS, write_dask_tls


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def start_cluster(machines, work: Path, certs: Path) -> tuple[str, list[subprocess.Popen]]:
    """A TLS scheduler and two one-swarm workers (``sff cluster``): on loopback, or (``machines``) the
    scheduler on the first namespace and a worker on each of the next two."""
    host = machines.address(0) if machines else "127.0.0.1"
    port = 8786 if machines else _free_port()
    address = f"tls://{host}:{port}"

    def start(where: int, argv: list[str]) -> subprocess.Popen:
        if machines is None:
            return _start(argv)
        return machines.start(where, [sys.executable, "-m", *argv], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)

    cluster = ["sff.scenarios.cli", "cluster"]
    processes = [start(0, [*cluster, "scheduler", "--certs", str(certs), "--host", host, "--port", str(port)])]
    for n in range(2):
        worker_host = machines.address(n + 1) if machines else "127.0.0.1"
        processes.append(start(n + 1, [*cluster, "worker", address, "--certs", str(certs), "--host", worker_host,
                                       "--name", f"worker{n + 1}", "--local-directory", str(work / f"w{n}")]))
    return address, processes


def stop_cluster(processes: list[subprocess.Popen]) -> None:
    """End the scheduler and the workers ``start_cluster`` started (their process groups)."""
    for process in processes:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        process.wait(timeout=20)


def _cluster_sweep_in_namespace(machines, address: str, certs: Path, samples: int, duration_s: float,
                                out: Path) -> None:
    """The client's sweep from the scheduler's namespace (the sff command a user there would type)."""
    ready = machines.start(0, [sys.executable, "-c", "import sys; from pathlib import Path; "
                               "from distributed import Client; from sff.scenarios.ops.dask_tls import DaskTLS; "
                               "Client(sys.argv[1], security=DaskTLS.of(Path(sys.argv[2]), 'client').security(), "
                               "timeout=60).wait_for_workers(2, timeout=60)", address, str(certs)])
    if ready.wait(timeout=120) != 0:
        raise RuntimeError("the two workers did not join the scheduler across the namespaces")
    sweep = machines.start(0, [sys.executable, "-m", "sff.scenarios.cli", "sweep", "paper", "--out", str(out),
                               "--scheduler", address, "--certs", str(certs), "--samples", str(samples), "--seed", "1",
                               "--random", "follower.1.mass_kg=normal:1.0,0.05", "--set", f"sim.duration_s={duration_s!r}",
                               "--quiet", "--no-figures"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)
    _, err = sweep.communicate(timeout=3600)
    if sweep.returncode != 0:
        raise RuntimeError(f"the cluster Monte Carlo failed (exit {sweep.returncode}): {err[-2000:]}")


def run_cluster_bench(samples: int = 40, duration_s: float = 10.0, out: Path | None = None, log=print,
                      netns: bool = False) -> dict:
    """``netns``: the scheduler and the client on one network namespace and a worker on each of two
    others, as three machines (needs root and ``ip netns``)."""
    from distributed import Client

    monte_carlo = MonteCarlo(samples, 1, (parse_random("follower.1.mass_kg=normal:1.0,0.05"),))
    sets = [f"sim.duration_s={duration_s!r}"]
    machines = None
    processes: list[subprocess.Popen] = []
    with tempfile.TemporaryDirectory(prefix="sff-bench-cluster-") as tmp:
        work = Path(tmp)
        certs = work / "certs"
        write_dask_tls(certs / DASK_DIR)
        try:
            if netns:
                from sff.scenarios.bench.netns import Machines

                machines = Machines(3)
            address, processes = start_cluster(machines, work, certs)
            if machines is None:
                with Client(address, security=DaskTLS.of(certs, "client").security(), timeout=60) as client:
                    client.wait_for_workers(2, timeout=60)
            timings = {}
            for name, scheduler in (("local", None), ("cluster", address)):
                started = time.perf_counter()
                if machines is not None and scheduler is not None:
                    _cluster_sweep_in_namespace(machines, address, certs, samples, duration_s, work / name)
                else:
                    code, table = run_sweep("paper", [], sets, work / name, jobs=2, show_progress=False, figures=False,
                                            monte_carlo=monte_carlo, scheduler=scheduler,
                                            certs=certs if scheduler else None)
                    if code != 0:
                        raise RuntimeError(f"the {name} Monte Carlo failed (exit {code}): {table}")
                timings[name] = time.perf_counter() - started
                log(f"  {name:7s}: {samples} runs in {timings[name]:.1f} s")
        finally:
            stop_cluster(processes)
            if machines is not None:
                machines.close()
    report = {"when": time.strftime("%Y-%m-%d %H:%M:%S"), "samples": samples, "duration_s": duration_s,
              "local_jobs": 2, "workers": 2, "across_namespaces": netns, "wall_s": timings,
              "ratio": timings["cluster"] / timings["local"], "target_ratio": 1.3}
    log(f"cluster / local: {report['ratio']:.3f} (target <= 1.3)")
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=2) + "\n")
    return report
