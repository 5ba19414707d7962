"""``sff bench --trust``: whether this machine gives the clean lockstep result under stress.

A lockstep run's digest must not depend on how the machine schedules its processes. Each trial
below runs a whole swarm under one stress and compares the run's digest with the in-process
reference (``scenarios.launch.reference.simulate``) of the same scenario; a trial is *clean* when the
run exits 0 with that digest, *loud* when it exits non-zero saying why, and *silent* - the one
outcome sff must never give - when it exits 0 with another digest.

- ``loaded``: the paper example and ring10 next to eight CPU-bound processes and a second run
  of the same scenario;
- ``stopped``: the same, paced, with agent 2 stopped (SIGSTOP) for 1.5 s mid-run;
- ``startup``: ring30, one process per follower, at a load of about 7 (seven CPU-bound
  processes): does it reach step 0;
- ``flood``: paper-learning next to a stranger putting 15 MiB forged messages on
  ``control/1`` 40 times a second, against the same run without it: the plant's peak RSS.

Every process it starts is stopped when a trial ends, also when it fails.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SFF = [sys.executable, "-m", "sff.scenarios.cli"]
BUSY = [sys.executable, "-c", "while True: pass"]


class Busy:
    """``count`` CPU-bound processes for the length of a ``with`` block."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.processes: list[subprocess.Popen] = []

    def __enter__(self) -> Busy:
        self.processes = [subprocess.Popen(BUSY, start_new_session=True) for _ in range(self.count)]
        return self

    def __exit__(self, *exc) -> None:
        stop(self.processes)


def stop(processes: list[subprocess.Popen]) -> None:
    for p in processes:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    for p in processes:
        p.wait(timeout=30)


def launch(scenario: str, sets: list[str], out: Path) -> subprocess.Popen:
    args = [*SFF, "run", scenario, "--out", str(out), "--quiet", "--no-figures"]
    for s in sets:
        args += ["--set", s]
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            start_new_session=True)


def reference_digest(scenario: str, sets: list[str]) -> str:
    from sff.plant.results import digest_of
    from sff.scenarios.launch.reference import simulate
    from sff.scenarios.spec.loader import load_scenario

    return digest_of(simulate(load_scenario(scenario, sets)))


def outcome(code: int, out: Path, digest: str) -> dict:
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        summary = {}
    clean = code == 0 and summary.get("digest") == digest
    verdict = "clean" if clean else "silent" if code == 0 else "loud"
    return {"verdict": verdict, "exit": code, "status": summary.get("status"), "error": summary.get("error"),
            "steps_per_s": summary.get("steps_per_s"), "startup_time_s": summary.get("startup_time_s")}


def trial_loaded(scenario: str, sets: list[str], digest: str, workdir: Path, n: int) -> dict:
    with Busy(8):
        runs = [launch(scenario, sets, workdir / f"loaded-{scenario}-{n}-{side}") for side in ("a", "b")]
        try:
            codes = [p.wait(timeout=900) for p in runs]
        finally:
            stop(runs)
    return outcome(codes[0], workdir / f"loaded-{scenario}-{n}-a", digest) | {
        "beside": outcome(codes[1], workdir / f"loaded-{scenario}-{n}-b", digest)["verdict"]}


def wait_for_file(path: Path, timeout_s: float, process: subprocess.Popen) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and process.poll() is None:
        if path.exists():
            return True
        time.sleep(0.05)
    return False


def trial_stopped(scenario: str, sets: list[str], digest: str, workdir: Path, n: int) -> dict:
    out = workdir / f"stopped-{scenario}-{n}"
    run = launch(scenario, sets, out)
    try:
        if wait_for_file(out / "results.h5", 120, run):
            time.sleep(1.0)
            agent = json.loads((out / "processes.json").read_text())["processes"]["agent-2"]
            os.kill(agent, signal.SIGSTOP)
            time.sleep(1.5)
            os.kill(agent, signal.SIGCONT)
        code = run.wait(timeout=600)
    finally:
        stop([run])
    return outcome(code, out, digest)


def trial_startup(workdir: Path, n: int) -> dict:
    out = workdir / f"startup-ring30-{n}"
    with Busy(7):
        run = launch("ring30", ["sim.duration_s=0.2", "processes.followers_per_process=1"], out)
        try:
            code = run.wait(timeout=600)
        finally:
            stop([run])
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        summary = {}
    reached = bool(summary.get("steps")) and summary.get("startup_time_s") is not None
    return {"reached_step_0": reached, "exit": code, "startup_time_s": summary.get("startup_time_s"),
            "error": summary.get("error")}


def peak_rss_mb(pid: int, process: subprocess.Popen) -> float:
    peak = 0.0
    while process.poll() is None:
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    peak = max(peak, int(line.split()[1]) / 1024)
        except OSError:
            break
        time.sleep(0.2)
    return peak


FLOODER = """
import json, os, sys, time, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps(sys.argv[4:]))
session = zenoh.open(conf)
publisher = session.declare_publisher(sys.argv[1])
payload, rate, seconds = os.urandom(15 * 2**20), float(sys.argv[2]), float(sys.argv[3])
start, sent = time.monotonic(), 0
while time.monotonic() - start < seconds:
    publisher.put(payload, attachment=b"\\0" * 16)  # a fake signature
    sent += 1
    time.sleep(max(0.0, start + sent / rate - time.monotonic()))
print(sent)
session.close()
"""


def trial_flood(duration_s: float, workdir: Path, flooded: bool) -> dict:
    sets = [f"sim.duration_s={duration_s:g}", "sim.real_time_factor=1"]
    out = workdir / f"flood-{'on' if flooded else 'off'}"
    digest = reference_digest("paper-learning", sets)
    run = launch("paper-learning", sets, out)
    flooder = None
    try:
        if not wait_for_file(out / "results.h5", 120, run):
            return {"error": "the run did not start"}
        table = json.loads((out / "processes.json").read_text())
        if flooded:
            endpoints = [table["endpoint"], *table.get("endpoints", {}).values()]
            flooder = subprocess.Popen([sys.executable, "-c", FLOODER, f"sff/{table['run_id']}/control/1", "40",
                                        str(duration_s), *endpoints], stdout=subprocess.PIPE, text=True,
                                       start_new_session=True)
        peak = peak_rss_mb(table["processes"]["plant"], run)
        code = run.wait(timeout=60)
        sent = int((flooder.communicate(timeout=60)[0] or "0").strip() or 0) if flooder else 0
    finally:
        stop([p for p in (run, flooder) if p is not None])
    return outcome(code, out, digest) | {"plant_peak_rss_mb": peak, "forged_puts": sent}


def run_trust(trials: int = 10, flood_s: float = 300.0, out: Path | None = None, log=print) -> dict:
    """Every trial (see the module's docstring); returns the report (also written as JSON)."""
    workdir = Path(tempfile.mkdtemp(prefix="sff-trust-"))
    cases = {"paper": ["sim.duration_s=10"], "ring10": ["sim.duration_s=10"]}
    paced = {"paper": ["sim.duration_s=20", "sim.real_time_factor=4"],
             "ring10": ["sim.duration_s=10", "sim.real_time_factor=2"]}
    report: dict = {"trials": trials, "machine": {"cpus": os.cpu_count()}, "loaded": {}, "stopped": {}}
    for scenario, sets in cases.items():
        digest = reference_digest(scenario, sets)
        rows = [trial_loaded(scenario, sets, digest, workdir, n) for n in range(trials)]
        report["loaded"][scenario] = rows
        log(f"loaded {scenario}: {tally(rows)}")
    for scenario, sets in paced.items():
        digest = reference_digest(scenario, sets)
        rows = [trial_stopped(scenario, sets, digest, workdir, n) for n in range(trials)]
        report["stopped"][scenario] = rows
        log(f"agent 2 stopped 1.5 s, {scenario}: {tally(rows)}")
    rows = [trial_startup(workdir, n) for n in range(trials)]
    report["startup"] = rows
    times = [r["startup_time_s"] for r in rows if r["startup_time_s"] is not None]
    log(f"ring30 start-up at load 7: {sum(r['reached_step_0'] for r in rows)}/{trials} reached step 0"
        + (f" (median {statistics.median(times):.1f} s)" if times else ""))
    if flood_s > 0:
        clean, forged = trial_flood(flood_s, workdir, False), trial_flood(flood_s, workdir, True)
        report["flood"] = {"clean": clean, "forged": forged,
                           "rss_difference_mb": forged.get("plant_peak_rss_mb", 0) - clean.get("plant_peak_rss_mb", 0)}
        log(f"flood, paper-learning {flood_s:g} s: plant peak RSS {clean.get('plant_peak_rss_mb', 0):.0f} MB clean, "
            f"{forged.get('plant_peak_rss_mb', 0):.0f} MB with {forged.get('forged_puts')} forged 15 MiB puts "
            f"({forged.get('verdict')})")
    if out is not None:
        Path(out).write_text(json.dumps(report, indent=2))
        log(f"report: {out}")
    return report


def silent_trials(report: dict) -> list[str]:
    """Every trial (the side-by-side runs and the flood's included) that exited 0 with another digest."""
    found = [f"{case} {scenario} {n}{side}" for case in ("loaded", "stopped")
             for scenario, rows in report.get(case, {}).items() for n, row in enumerate(rows)
             for side, verdict in (("", row["verdict"]), (" (beside)", row.get("beside"))) if verdict == "silent"]
    flood = report.get("flood", {})
    found += [f"flood {name}" for name in ("clean", "forged") if flood.get(name, {}).get("verdict") == "silent"]
    return found


def tally(rows: list[dict]) -> str:
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("clean", "loud", "silent")}
    rates = [r["steps_per_s"] for r in rows if r.get("steps_per_s")]
    return (f"{counts['clean']}/{len(rows)} clean, {counts['loud']} loud, {counts['silent']} silent"
            + (f"; median {statistics.median(rates):.0f} steps/s" if rates else ""))
