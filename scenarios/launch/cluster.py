"""Sweeps on a Dask cluster: every point of ``sff sweep ... --scheduler tls://HOST:8786 --certs DIR`` is a task.

    sff certs DIR                                                  # once; DIR/dask to every machine
    sff cluster scheduler --certs DIR --host HOST --port 8786      # one machine
    sff cluster worker tls://HOST:8786 --certs DIR                 # each machine (SWARM=1)

Anyone who reaches a Dask scheduler runs code on its workers and could answer for the sweep's
points, so the client speaks mutual TLS with the cluster's authority (scenarios.ops.dask_tls,
scenarios.launch.cluster_node): a ``tls://`` scheduler needs ``--certs DIR``, and a plain
``tcp://`` one is refused unless ``--insecure`` is given (then with a warning).

A task runs its point's ``sff run`` as a subprocess on its worker (not multiprocessing: a worker
is daemonic), from the point's resolved scenario text, so the worker needs sff but not the
client's files; it needs one ``SWARM`` resource, so that a worker runs one swarm per resource and
runs do not share its cores. The run directory comes back as a tar archive and is unpacked into
the client's ``--out``, so the sweep's table, statistics and ``open_run`` work as for a local
sweep. A worker that dies mid-sweep takes its ``sff run`` with it (the run asks the kernel for
SIGTERM when its worker dies) and the scheduler runs the point again elsewhere: the point's row
is the run that completed, once. Ctrl-C sets the sweep's Dask Event: running tasks stop their
runs as Ctrl-C does (status interrupted), tasks that start after it run nothing ("not run").
"""

from __future__ import annotations

import atexit
import io
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import uuid
from pathlib import Path

from sff.bus.process import PARENT_ENV

INSECURE_WARNING = ("a plain tcp:// Dask scheduler authenticates no one: anyone who reaches it runs code on the "
                    "workers (and can forge the sweep's rows)")
STOP_WAIT_S = 10.0  # after the stop, how long a run may take to stop (then SIGKILL)
POLL_S = 0.5


def cluster_security(scheduler: str, certs: Path | None, insecure: bool):
    """Dask's Security for the client of ``scheduler`` (None for a plain one with ``insecure``);
    a ScenarioError, before anything starts, for what would not be secured."""
    from sff.scenarios.ops.dask_tls import DaskTLS, DaskTLSError
    from sff.scenarios.spec.loader import ScenarioError

    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ScenarioError("--scheduler needs Dask: pip install 'sff[cluster]'") from None
    protocol = scheduler.partition("://")[0] if "://" in scheduler else "tcp"  # Dask's default
    if protocol == "tls":
        if certs is None:
            raise ScenarioError(f"--scheduler {scheduler}: give --certs DIR, the directory `sff certs` wrote (its "
                                f"dask/ holds the client's certificate)")
        if insecure:
            raise ScenarioError(f"--insecure: --scheduler {scheduler} is secured; --insecure is for a tcp:// one")
        try:
            return DaskTLS.of(certs, "client").security()
        except DaskTLSError as error:
            raise ScenarioError(str(error)) from None
    if protocol != "tcp":
        raise ScenarioError(f"--scheduler {scheduler}: expected tls://HOST:PORT (sff cluster scheduler), or "
                            f"tcp://HOST:PORT with --insecure")
    if certs is not None:
        raise ScenarioError(f"--certs: --scheduler {scheduler} is plain TCP; give the cluster's tls:// address")
    if not insecure:
        raise ScenarioError(f"--scheduler {scheduler}: refused: {INSECURE_WARNING}. Start the cluster with "
                            f"`sff cluster scheduler --certs DIR` and give --scheduler tls://HOST:PORT --certs DIR, "
                            f"or --insecure to use this one anyway")
    print(f"sff: warning: --insecure: {INSECURE_WARNING}", file=sys.stderr)
    return None


_ZYGOTE: list = []  # this worker's zygote, started by its first point (and ended with the worker)
_ZYGOTE_LOCK = threading.Lock()


def worker_zygote():
    """The worker's zygote: every point's processes are forked from it, imports done (None when it
    cannot be started: then they start cold, said once in the worker's log)."""
    from sff.scenarios.launch.zygote import Zygote

    with _ZYGOTE_LOCK:
        if not _ZYGOTE:
            try:
                _ZYGOTE.append(Zygote())
                atexit.register(_ZYGOTE[0].close)
            except OSError as error:
                print(f"sff: warning: no warm processes on this worker ({error}); its points start cold",
                      file=sys.stderr)
                _ZYGOTE.append(None)
        return _ZYGOTE[0]


def run_point_on_worker(scenario_text: str, figures: bool, stop_event: str) -> dict:
    """On a Dask worker: ``sff run`` the resolved scenario in a directory of the worker's, in a process
    group of its own; returns its exit code, its output and the run directory as a tar archive."""
    from distributed import Event, get_worker

    from sff.scenarios.launch.children import child_environment, python_command
    from sff.scenarios.launch.sweep import signal_group

    stop = Event(stop_event)
    worker = get_worker()
    if stop.is_set():
        return {"exit_code": None, "output": "", "archive": b"", "worker": str(worker.name)}
    work = Path(tempfile.mkdtemp(prefix="sff-point-", dir=worker.local_directory))
    (work / "point.toml").write_text(scenario_text)
    run_dir = work / "run"
    args = ["run", str(work / "point.toml"), "--out", str(run_dir), "--quiet"]
    if not figures:
        args.append("--no-figures")
    env = {**child_environment(), PARENT_ENV: str(os.getpid())}  # the run dies with this worker (die_with_parent)
    with tempfile.TemporaryFile(mode="w+") as output:
        zygote = worker_zygote()
        started = time.perf_counter()
        if zygote is not None:  # warm: forked from the worker's zygote (scenarios.launch.zygote)
            process = zygote.fork(args, env, stdout=output, stderr=output)
        else:
            process = subprocess.Popen(python_command("sff.scenarios.cli", *args), stdout=output,
                                       stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True)
        deadline = None
        while process.poll() is None:
            try:
                process.wait(timeout=POLL_S)
            except subprocess.TimeoutExpired:
                if deadline is None and stop.is_set():
                    signal_group(process, signal.SIGINT)  # as Ctrl-C: the run keeps its completed steps
                    deadline = time.monotonic() + STOP_WAIT_S
                elif deadline is not None and time.monotonic() > deadline:
                    signal_group(process, signal.SIGKILL)
        wall_time_s = time.perf_counter() - started
        output.seek(0)
        text = output.read()
    archive = io.BytesIO()
    if run_dir.exists():
        with tarfile.open(fileobj=archive, mode="w:gz") as tar:
            tar.add(run_dir, arcname=".")
    shutil.rmtree(work, ignore_errors=True)
    return {"exit_code": process.returncode, "output": text, "archive": archive.getvalue(), "worker": str(worker.name),
            "wall_time_s": wall_time_s}


def unpack(archive: bytes, run_dir: Path) -> None:
    """A run directory from its archive (members that would land outside it are refused)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
        tar.extractall(run_dir, filter="data")


class ClusterRunner:
    """The sweep's points as tasks of a Dask cluster; the same interface as the local PointRunner."""

    def __init__(self, scheduler: str, security, out: Path, resolved: list[str], figures: bool) -> None:
        from distributed import Client, Event

        try:
            self.client = Client(scheduler, security=security, timeout=30, set_as_default=False)
        except (OSError, TimeoutError) as error:
            from sff.scenarios.spec.loader import ScenarioError

            raise ScenarioError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({error})") from None
        self.out, self.resolved, self.figures = out, resolved, figures
        self.token = uuid.uuid4().hex[:12]
        self.stop_event = f"sff-sweep-stop-{self.token}"
        self.event = Event(self.stop_event, client=self.client)
        self.stopped_by: int | None = None

    def run(self, index: int, point: dict, reused: bool) -> dict:
        from sff.scenarios.launch.sweep import point_row

        run_dir = self.out / f"run-{index:03d}"
        if reused:
            return point_row(point, run_dir, 0, reused=True) | {"worker": ""}
        if self.stopped_by is not None:
            return point_row(point, run_dir, 0) | {"status": "not run", "worker": ""}
        future = self.client.submit(run_point_on_worker, self.resolved[index], self.figures, self.stop_event,
                                    key=f"sff-point-{self.token}-{index}", resources={"SWARM": 1}, pure=False)
        try:
            result = future.result()
        except Exception as error:  # the scheduler gave up on the task (KilledWorker: its workers kept dying)
            return point_row(point, run_dir, 1) | {"status": f"failed ({type(error).__name__}: {error})", "worker": ""}
        if result["exit_code"] is None:
            return point_row(point, run_dir, 0) | {"status": "not run", "worker": result["worker"]}
        if result["archive"]:
            unpack(result["archive"], run_dir)
        (run_dir / "logs").mkdir(parents=True, exist_ok=True)
        (run_dir / "logs" / "launcher.log").write_text(result["output"])
        return point_row(point, run_dir, result["exit_code"], wall_time_s=result.get("wall_time_s")) | {
            "worker": result["worker"]}

    def stop(self, signum: int, frame=None) -> None:
        """SIGINT or SIGTERM: the tasks stop their runs as on Ctrl-C; nothing more runs."""
        if self.stopped_by is None:
            self.stopped_by = signum
            self.event.set()

    def enforce_stop(self) -> None:
        """The tasks themselves kill a run that does not stop within STOP_WAIT_S."""

    def close(self) -> None:
        self.client.close()
