"""Sweeps on a real Dask cluster (issue 19, item 1; issue 25, item 5): `sff cluster scheduler` and two
`sff cluster worker` processes on loopback, mutual TLS with the certificates of `sff certs`, started
and ended by the test; the points run on the workers and their run directories come back; a client
without the cluster's certificate is refused; a worker SIGKILLed mid-sweep loses no point and leaves
nothing running; SIGTERM stops the scheduler and a worker cleanly."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import ssl
import subprocess
import time
from pathlib import Path

import pytest

from sff.plant.results import digest_of
from sff.scenarios.launch.reference import simulate
from sff.scenarios.ops.dask_tls import DaskTLS
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import SFF, pid_alive, sff, stop_children, wait_for

# The workers' runs import this checkout, as the tests' other runs do, and so find numba's kernels
# already compiled there (an installed copy elsewhere would compile them again, ~20 s).
WORKER_ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(
    p for p in (str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH")) if p)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_processes(worker: int) -> list[int]:
    """The processes of the worker's runs: its descendants but its zygote (which stays, warm, for the
    next point: a direct child of the worker; the processes it forks are its children)."""
    def is_zygote(pid: int) -> bool:
        try:
            return b"sff.scenarios.launch.zygote" in Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            return False

    direct = {int(c) for task in Path(f"/proc/{worker}/task").iterdir() for c in (task / "children").read_text().split()}
    return [p for p in descendants(worker) if not (p in direct and is_zygote(p))]


def descendants(pid: int) -> list[int]:
    """Every process below pid (from /proc's children lists)."""
    out, todo = [], [pid]
    while todo:
        current = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{current}/task")
        except OSError:
            continue
        for task in tasks:
            try:
                children = Path(f"/proc/{current}/task/{task}/children").read_text().split()
            except OSError:
                continue
            for child in map(int, children):
                out.append(child)
                todo.append(child)
    return out


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """The certificates of `sff certs`, a TLS scheduler and two one-swarm workers on loopback, for this
    module's tests (the last two kill a worker and stop the others); everything they started ends
    with the module."""
    tmp_path = tmp_path_factory.mktemp("cluster")
    certs = tmp_path / "certs"
    assert sff("certs", str(certs)).returncode == 0
    port = free_port()
    address = f"tls://127.0.0.1:{port}"
    scheduler = subprocess.Popen([*SFF, "cluster", "scheduler", "--certs", str(certs), "--host", "127.0.0.1",
                                  "--port", str(port)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    workers = [subprocess.Popen([*SFF, "cluster", "worker", address, "--certs", str(certs), "--host", "127.0.0.1",
                                 "--name", f"w{n}", "--local-directory", str(tmp_path / f"w{n}")],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                env=WORKER_ENV)
               for n in range(2)]
    children = [scheduler, *workers]
    try:
        from distributed import Client

        with Client(address, security=DaskTLS.of(certs, "client").security(), timeout=60) as client:
            wait_for(lambda: len(client.scheduler_info()["workers"]) == 2, 60, "two Dask workers")
        yield address, certs, scheduler, workers
    finally:
        below = [p for child in children for p in descendants(child.pid)]
        stop_children(children)
        for pid in below:  # a run a test left on a worker
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def rows(out: Path) -> list[dict]:
    return list(csv.DictReader((out / "sweep.csv").open()))


def digest(run_dir: str) -> str:
    return json.loads((Path(run_dir) / "summary.json").read_text())["digest"]


def test_a_sweep_on_a_dask_cluster_gives_the_local_sweeps_table_point_by_point(cluster, tmp_path):
    address, certs, _, _ = cluster
    out = tmp_path / "sweep"
    grid = ["--grid", "follower.1.mass_kg=1.0,1.2", "--grid", "controller.kappa1=2,10"]
    result = subprocess.run([*SFF, "sweep", "paper", "--out", str(out), "--scheduler", address, "--certs", str(certs),
                             "--quiet",
                             "--no-figures", "--set", "sim.duration_s=0.3", *grid],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    table = rows(out)
    assert [(r["follower.1.mass_kg"], r["controller.kappa1"]) for r in table] == [
        ("1.0", "2"), ("1.0", "10"), ("1.2", "2"), ("1.2", "10")]
    for r in table:  # each run came back whole: its digest is that of its point, computed here
        assert r["status"] == "completed" and Path(r["run_dir"]).parent == out
        point = ["sim.duration_s=0.3", f"follower.1.mass_kg={r['follower.1.mass_kg']}",
                 f"controller.kappa1={r['controller.kappa1']}"]
        assert digest(r["run_dir"]) == digest_of(simulate(load_scenario("paper", point)))
        assert (Path(r["run_dir"]) / "results.h5").is_file() and (Path(r["run_dir"]) / "logs" / "plant.log").is_file()
    assert len({digest(r["run_dir"]) for r in table}) == 4
    assert {r["worker"] for r in table} <= {"w0", "w1"} and all(r["worker"] for r in table)


def test_a_client_without_the_clusters_certificate_is_refused_by_the_scheduler(cluster, tmp_path):
    """Plain TCP, TLS without a client certificate, a certificate of another `sff certs` and one of the
    same deployment's Zenoh roles (another authority) are all refused by the scheduler; the
    cluster's client certificate gets in, and the cluster is as it was."""
    from distributed import Client
    from distributed.security import Security

    from sff.scenarios.ops.dask_tls import write_dask_tls

    address, certs, _, _ = cluster
    port = int(address.rpartition(":")[2])
    ca = str(certs / "dask" / "ca.pem")
    with pytest.raises(OSError):  # Dask's CommClosedError: the scheduler reset the connection
        Client(f"tcp://127.0.0.1:{port}", timeout=10, set_as_default=False)
    context = ssl.create_default_context(cafile=ca)  # trusts the scheduler, shows no certificate
    context.check_hostname = False
    # Accepted, Dask would send its handshake message first; refused, the connection ends with the
    # alert "certificate required" (or, racing it, without: EOF in the TLS protocol, a reset)
    with pytest.raises((ssl.SSLError, ConnectionResetError)):
        with socket.create_connection(("127.0.0.1", port), timeout=10) as raw, context.wrap_socket(raw) as tls:
            tls.recv(1)
    write_dask_tls(tmp_path / "other")
    for cert, key in ((tmp_path / "other" / "client.pem", tmp_path / "other" / "client.key"),
                      (certs / "plant.pem", certs / "plant.key")):
        foreign = Security(tls_ca_file=ca, tls_client_cert=str(cert), tls_client_key=str(key), require_encryption=True)
        with pytest.raises(OSError, match="SSL"):
            Client(address, security=foreign, timeout=10, set_as_default=False)
    with Client(address, security=DaskTLS.of(certs, "client").security(), timeout=30, set_as_default=False) as client:
        assert len(client.scheduler_info()["workers"]) == 2


def start_sweep(address: str, certs: Path, out: Path, duration_s: float, masses: str) -> subprocess.Popen:
    """sff sweep on the cluster in the background, over the first follower's mass."""
    return subprocess.Popen([*SFF, "sweep", "paper", "--out", str(out), "--scheduler", address, "--certs", str(certs),
                             "--quiet",
                             "--no-figures", "--set", f"sim.duration_s={duration_s}", "--grid",
                             f"follower.1.mass_kg={masses}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def test_ctrl_c_stops_a_cluster_sweeps_runs_which_keep_their_completed_steps(cluster, tmp_path):
    address, certs, _, workers = cluster
    out = tmp_path / "sweep"
    sweep = start_sweep(address, certs, out, 60, "1.0,1.1")
    try:
        wait_for(lambda: all(len(run_processes(w.pid)) >= 5 for w in workers), 120, "a run on each worker")
        time.sleep(2.0)  # into their steps
        runs = [p for w in workers for p in run_processes(w.pid)]
        sweep.send_signal(signal.SIGINT)
        _, stderr = sweep.communicate(timeout=120)
    finally:
        stop_children([sweep])
    assert sweep.returncode == 130, stderr
    table = rows(out)
    assert [r["status"] for r in table] == ["interrupted", "interrupted"]
    for r in table:  # each came back with the steps it completed
        assert 0 < json.loads((Path(r["run_dir"]) / "summary.json").read_text())["steps"] < 6000
    wait_for(lambda: not [p for p in runs if pid_alive(p)], 20, "the runs' processes to end")


def test_a_worker_killed_mid_sweep_loses_no_point_and_leaves_nothing_running(cluster, tmp_path):
    address, certs, _, workers = cluster
    out = tmp_path / "sweep"
    sweep = start_sweep(address, certs, out, 3, "1.0,1.1,1.2,1.3")
    try:
        victim = workers[0]
        # kill the worker once its point's processes (sff run, its plant, its agents) are up
        runs = wait_for(lambda: len(descendants(victim.pid)) >= 5 and descendants(victim.pid), 120,
                        "a run on the first worker")
        time.sleep(1.0)
        victim.kill()
        stdout, stderr = sweep.communicate(timeout=300)
    finally:
        stop_children([sweep])
    assert sweep.returncode == 0, stderr
    table = rows(out)
    assert [r["follower.1.mass_kg"] for r in table] == ["1.0", "1.1", "1.2", "1.3"]  # no point lost, none twice
    assert all(r["status"] == "completed" for r in table)
    for r in table:
        point = ["sim.duration_s=3", f"follower.1.mass_kg={r['follower.1.mass_kg']}"]
        assert digest(r["run_dir"]) == digest_of(simulate(load_scenario("paper", point)))
    wait_for(lambda: not [p for p in runs if pid_alive(p)], 20, "the killed worker's run to end with it")


def test_sigterm_stops_the_scheduler_and_the_workers_cleanly(cluster):
    """`sff cluster scheduler|worker` are Dask's own commands: SIGTERM closes them, exit 0."""
    _, _, scheduler, workers = cluster
    for process in [*(w for w in workers if w.poll() is None), scheduler]:  # the test before killed one
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 0
