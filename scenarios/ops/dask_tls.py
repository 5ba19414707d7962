"""Dask's TLS material, in ``DIR/dask/`` of ``sff certs DIR``: who may reach a sweep's cluster.

Anyone who reaches a Dask scheduler runs code on its workers (and can answer for the sweep's points),
so the cluster of ``sff cluster scheduler|worker`` and ``sff sweep --scheduler tls://...`` speaks
mutual TLS only: every connection (client, worker, scheduler) shows a certificate of this
directory's own authority, and the scheduler and the workers refuse one without (Dask's
``Security``: ``CERT_REQUIRED`` both ways, encryption required). The authority is not the Zenoh
deployment's: the certificates handed to every agent host do not open the cluster.

    dask/ca.pem, ca.key           the Dask authority (keep ca.key offline)
    dask/scheduler.pem, .key      the scheduler's          (sff cluster scheduler --certs DIR)
    dask/worker.pem, .key         every worker's           (sff cluster worker ... --certs DIR)
    dask/client.pem, .key         the sweeping client's    (sff sweep ... --certs DIR)
    dask/scheduler.yaml, worker.yaml, client.yaml
                                  the same as Dask configuration, for Dask's own tools and clients
                                  (copied into ~/.config/dask/ on that machine)

A machine needs ``ca.pem`` and its role's two files only. Hosts are not checked against the
certificates (Dask does not check host names: the cluster's own authority is the check), so one
directory serves any addresses.
"""

from __future__ import annotations

import json
import ssl
from dataclasses import dataclass
from pathlib import Path

DASK_DIR = "dask"
ROLES = ("scheduler", "worker", "client")
# What a Dask process of ours runs with, as Dask configuration (environment form): encryption
# required, and of the HTTP server that Dask starts even without a dashboard, only its health check
# (the info pages and the proxy would tell anyone who reaches them about the cluster).
NODE_ENV = {"DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True",
            "DASK_DISTRIBUTED__SCHEDULER__HTTP__ROUTES": "['distributed.http.health']",
            "DASK_DISTRIBUTED__WORKER__HTTP__ROUTES": "['distributed.http.health']"}


class DaskTLSError(Exception):
    """The Dask TLS material is missing or unusable; the message names the file."""


def write_dask_tls(directory: Path) -> list[Path]:
    """An authority, a key and certificate per role and a Dask configuration per role in
    ``directory``; returns the configurations written."""
    from sff.scenarios.ops.certs import Authority

    directory.mkdir(parents=True, exist_ok=True)
    directory = directory.resolve()
    authority = Authority(directory, "sff Dask CA")
    written = []
    for role in ROLES:
        key, cert = authority.issue(role, [])
        tls = {"ca-file": str(directory / "ca.pem"), role: {"cert": str(cert), "key": str(key)}}
        path = directory / f"{role}.yaml"
        config = {"distributed": {"comm": {"require-encryption": True, "tls": tls}}}
        # JSON is YAML (and writes without PyYAML, which comes with Dask, not with sff)
        path.write_text(f"# Dask configuration of the cluster's {role}, written by `sff certs`.\n"
                        + json.dumps(config, indent=2) + "\n")
        written.append(path)
    return written


@dataclass(frozen=True)
class DaskTLS:
    """One role's files: the authority's certificate, the role's certificate and key."""

    role: str
    ca_file: Path
    cert: Path
    key: Path

    @staticmethod
    def of(certs: Path, role: str) -> DaskTLS:
        """``role``'s files in ``certs`` (the directory ``sff certs`` wrote: its ``dask/``), checked
        to be there and to make a TLS context."""
        directory = Path(certs) / DASK_DIR
        tls = DaskTLS(role, directory / "ca.pem", directory / f"{role}.pem", directory / f"{role}.key")
        for path in (tls.ca_file, tls.cert, tls.key):
            if not path.is_file():
                raise DaskTLSError(f"--certs {certs}: no {path} (sff certs DIR writes Dask's TLS material in "
                                   f"DIR/{DASK_DIR}/; this machine needs ca.pem, {role}.pem and {role}.key)")
        try:
            context = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=str(tls.ca_file))
            context.load_cert_chain(str(tls.cert), str(tls.key))
        except (ssl.SSLError, OSError) as error:
            raise DaskTLSError(f"--certs {certs}: {role}.pem, {role}.key and ca.pem do not make a TLS "
                               f"context ({error})") from None
        return tls

    def security(self):
        """Dask's Security for this role: mutual TLS against the authority, encryption required."""
        from distributed.security import Security

        return Security(tls_ca_file=str(self.ca_file), require_encryption=True,
                        **{f"tls_{self.role}_cert": str(self.cert), f"tls_{self.role}_key": str(self.key)})

    def cli_args(self) -> list[str]:
        """The same as options of ``dask scheduler`` / ``dask worker``."""
        return ["--tls-ca-file", str(self.ca_file), "--tls-cert", str(self.cert), "--tls-key", str(self.key)]
