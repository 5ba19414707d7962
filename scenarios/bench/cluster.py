"""``sff bench --cluster``: what running a Monte Carlo on a Dask cluster costs against a local sweep.

The same Monte Carlo (``samples`` paper runs of 10 s, the first follower's mass drawn from a normal)
runs twice: as a local sweep with ``--jobs 2``, and on a Dask scheduler with two one-swarm workers
that the bench starts on loopback (and ends). The report gives both wall times and their ratio (the
issue's target: the cluster within 1.3 x the local sweep on this machine).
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

from scenarios.launch.montecarlo import MonteCarlo, parse_random
from scenarios.launch.sweep import run_sweep


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def run_cluster_bench(samples: int = 40, duration_s: float = 10.0, out: Path | None = None, log=print) -> dict:
    from distributed import Client

    monte_carlo = MonteCarlo(samples, 1, (parse_random("follower.0.mass_kg=normal:1.0,0.05"),))
    sets = [f"sim.duration_s={duration_s!r}"]
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    processes = []
    with tempfile.TemporaryDirectory(prefix="sff-bench-cluster-") as tmp:
        work = Path(tmp)
        try:
            processes.append(_start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                                     "--no-dashboard"]))
            for n in range(2):
                processes.append(_start(["distributed.cli.dask_worker", address, "--host", "127.0.0.1", "--no-nanny",
                                         "--nthreads", "1", "--resources", "SWARM=1", "--no-dashboard",
                                         "--local-directory", str(work / f"w{n}")]))
            with Client(address, timeout=60) as client:
                client.wait_for_workers(2, timeout=60)
            timings = {}
            for name, scheduler in (("local", None), ("cluster", address)):
                started = time.perf_counter()
                code, table = run_sweep("paper", [], sets, work / name, jobs=2, show_progress=False, figures=False,
                                        monte_carlo=monte_carlo, scheduler=scheduler)
                timings[name] = time.perf_counter() - started
                if code != 0:
                    raise RuntimeError(f"the {name} Monte Carlo failed (exit {code}): {table}")
                log(f"  {name:7s}: {samples} runs in {timings[name]:.1f} s")
        finally:
            for process in processes:
                try:
                    os.killpg(process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                process.wait(timeout=20)
    report = {"when": time.strftime("%Y-%m-%d %H:%M:%S"), "samples": samples, "duration_s": duration_s,
              "local_jobs": 2, "workers": 2, "wall_s": timings, "ratio": timings["cluster"] / timings["local"],
              "target_ratio": 1.3}
    log(f"cluster / local: {report['ratio']:.3f} (target <= 1.3)")
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=2) + "\n")
    return report
