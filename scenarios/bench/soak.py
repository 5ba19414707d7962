"""``sff bench --soak``: does a long run keep its memory flat?

One run of a scenario (the paper example by default) paced at a real-time factor (1 by default:
an hour of wall time is an hour of flight, 360,000 steps of 10 ms), with the resident set size
(VmRSS) of every process of the run sampled every ``sample_s`` seconds from /proc. The figure of
merit is each process's growth per 100,000 steps: the slope of a least-squares line through its
samples after the first ``warmup_s`` (start-up, numba's caches and the recorder's fixed buffers
are in place by then). The target is at most 1 MB per 100,000 steps for every process.

The run is ``sff run`` in a subprocess of its own session; it is stopped (its process group) when
the soak ends, also when it fails.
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

from sff.scenarios.bench.speed import process_status

SFF = [sys.executable, "-m", "sff.scenarios.cli"]
TARGET_MB_PER_100K_STEPS = 1.0


def _rss_mb(pid: int) -> float | None:
    try:
        return process_status(pid)["VmRSS"] / 1024
    except (OSError, KeyError):
        return None


def _slope(xs: list[float], ys: list[float]) -> float | None:
    """Least-squares slope of ys against xs (None for fewer than two distinct xs)."""
    try:
        return statistics.linear_regression(xs, ys).slope
    except statistics.StatisticsError:
        return None


def growth(samples: list[dict], steps_per_s: float, warmup_s: float) -> dict[str, dict]:
    """Per process: RSS at the first sample after the warm-up, at the last sample, the peak, and the
    slope in MB per 100,000 steps (wall seconds converted at the run's steps per second)."""
    out: dict[str, dict] = {}
    roles = sorted({role for s in samples for role in s["rss_mb"]})
    for role in roles:
        points = [(s["elapsed_s"], s["rss_mb"][role]) for s in samples if role in s["rss_mb"]]
        settled = [(x, y) for x, y in points if x >= warmup_s]
        slope_per_s = _slope([x for x, _ in settled], [y for _, y in settled])
        out[role] = {
            "rss_first_mb": settled[0][1] if settled else None,
            "rss_last_mb": settled[-1][1] if settled else None,
            "rss_peak_mb": max(y for _, y in points) if points else None,
            "mb_per_100k_steps": None if slope_per_s is None or steps_per_s <= 0 else slope_per_s * 1e5 / steps_per_s,
        }
    return out


def run_soak(scenario: str = "paper", duration_s: float = 3600.0, real_time_factor: float = 1.0,
             sample_s: float = 60.0, warmup_s: float | None = None, out: Path | None = None, log=print,
             command: list[str] | None = None, cwd: Path | None = None) -> dict:
    """Run ``scenario`` for ``duration_s`` of wall time at ``real_time_factor`` and sample its
    processes' RSS; returns (and writes to ``out``) the report. ``command`` and ``cwd`` run another
    checkout's ``sff`` (to compare before and after a change)."""
    warmup_s = min(60.0, duration_s / 10) if warmup_s is None else warmup_s
    with tempfile.TemporaryDirectory(prefix="sff-soak-") as tmp:
        run_dir = Path(tmp) / "run"
        overrides = [f"sim.duration_s={duration_s * real_time_factor:g}", f"sim.real_time_factor={real_time_factor:g}"]
        argv = [*(command or SFF), "run", scenario, "--out", str(run_dir), "--no-figures", "--quiet",
                *[a for o in overrides for a in ("--set", o)]]
        process = subprocess.Popen(argv, cwd=cwd, start_new_session=True, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.PIPE, text=True)
        samples: list[dict] = []
        started = None
        try:
            while process.poll() is None:
                table = _processes(run_dir)
                if table and started is None:
                    started = time.monotonic()
                if started is not None:
                    rss = {role: mb for role, pid in table.items() if (mb := _rss_mb(pid)) is not None}
                    if rss:
                        samples.append({"elapsed_s": round(time.monotonic() - started, 1), "rss_mb": rss})
                        log(f"soak {samples[-1]['elapsed_s']:8.0f} s  " +
                            "  ".join(f"{role} {mb:6.1f} MB" for role, mb in sorted(rss.items())))
                _wait(process, sample_s if started is not None else 0.5)
        finally:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
                try:
                    process.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(process.pid, signal.SIGKILL)
                    process.wait()
        stderr = process.stderr.read() if process.stderr else ""
        try:
            summary = json.loads((run_dir / "summary.json").read_text())
        except (OSError, ValueError):
            raise RuntimeError(f"the soak run left no summary (exit {process.returncode}): {stderr.strip()[-500:]}") from None
    if process.returncode != 0:
        raise RuntimeError(f"the soak run exited {process.returncode}: {summary.get('error')}")
    steps = summary["steps"]
    steps_per_wall_s = steps / summary["stepping_time_s"] if summary.get("stepping_time_s") else 0.0
    report = {
        "scenario": scenario, "duration_s": duration_s, "real_time_factor": real_time_factor,
        "sample_s": sample_s, "warmup_s": warmup_s, "steps": steps, "steps_per_s": steps_per_wall_s,
        "digest": summary.get("digest"), "samples": samples,
        "growth": growth(samples, steps_per_wall_s, warmup_s),
        "target_mb_per_100k_steps": TARGET_MB_PER_100K_STEPS,
    }
    report["flat"] = all(g["mb_per_100k_steps"] is not None and g["mb_per_100k_steps"] <= TARGET_MB_PER_100K_STEPS
                         for g in report["growth"].values())
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=2))
    return report


def print_report(report: dict) -> None:
    print(f"\nsoak: {report['scenario']}, {report['steps']} steps in {report['duration_s']:g} s at real-time factor "
          f"{report['real_time_factor']:g} (RSS every {report['sample_s']:g} s, after {report['warmup_s']:g} s)")
    print(f"{'process':<12}{'first MB':>10}{'last MB':>10}{'peak MB':>10}{'MB/100k steps':>16}")
    for role, g in report["growth"].items():
        slope = g["mb_per_100k_steps"]
        print(f"{role:<12}{g['rss_first_mb'] or 0:>10.1f}{g['rss_last_mb'] or 0:>10.1f}{g['rss_peak_mb'] or 0:>10.1f}"
              f"{'-' if slope is None else f'{slope:+.2f}':>16}")
    print(f"flat (every process within {report['target_mb_per_100k_steps']:g} MB per 100,000 steps): "
          f"{'yes' if report['flat'] else 'NO'}")


def _processes(run_dir: Path) -> dict[str, int]:
    try:
        table = json.loads((run_dir / "processes.json").read_text())
        return {"launcher": int(table["launcher"]), **{role: int(pid) for role, pid in table["processes"].items()}}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _wait(process: subprocess.Popen, seconds: float) -> None:
    try:
        process.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        pass
