"""``sff bench``: steps/s of the full system against the bare messaging protocol, in one run.

For each scenario the benchmark alternates full runs (physics, control law, recording) and bare
runs (the same processes, keys, message types, sizes and lockstep pattern; no physics, no law,
no recording), so that both see the same machine load, and reports the median of each and the
ratio of the medians. steps/s is the plant's own count over its stepping loop (start-up and
shutdown excluded). A warm-up run first fills numba's on-disk cache.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
from pathlib import Path

from scenarios.launcher import run_scenario
from scenarios.loader import load_scenario

DEFAULT_SCENARIOS = ("paper", "ring10")


def _steps_per_s(summary: dict) -> float:
    return summary["steps"] / summary["stepping_time_s"]


def measure(scenario: str, steps: int, repeats: int, workdir: Path, log=print) -> dict:
    dt = load_scenario(scenario).sim.dt_s
    overrides = [f"sim.duration_s={steps * dt!r}"]
    samples: dict[str, list[float]] = {"full": [], "bare": []}

    def once(mode: str, tag: str) -> float:
        result = run_scenario(scenario, overrides, out=workdir / f"{scenario}-{tag}", bare=(mode == "bare"),
                              show_progress=False, figures=False)
        if result.exit_code != 0:
            raise RuntimeError(f"{scenario} ({mode}) failed: {result.message}")
        return _steps_per_s(result.summary)

    once("full", "warmup")
    for r in range(repeats):
        for mode in ("bare", "full") if r % 2 == 0 else ("full", "bare"):
            value = once(mode, f"{mode}-{r}")
            samples[mode].append(value)
            log(f"  {scenario:8s} {mode:4s} run {r + 1}/{repeats}: {value:7.0f} steps/s")
    full = statistics.median(samples["full"])
    bare = statistics.median(samples["bare"])
    return {
        "scenario": scenario,
        "steps": steps,
        "repeats": repeats,
        "full_steps_per_s": samples["full"],
        "bare_steps_per_s": samples["bare"],
        "full_median_steps_per_s": full,
        "bare_median_steps_per_s": bare,
        "ratio_full_to_bare": full / bare,
    }


def run_bench(steps: int = 3000, repeats: int = 5, scenarios: list[str] | None = None) -> dict:
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    results = []
    with tempfile.TemporaryDirectory(prefix="sff-bench-") as tmp:
        for name in scenarios or DEFAULT_SCENARIOS:
            results.append(measure(name, steps, repeats, Path(tmp), log))
    print(f"{'scenario':10s} {'full steps/s':>14s} {'bare steps/s':>14s} {'full/bare':>10s}   (medians of {repeats})")
    for r in results:
        print(f"{r['scenario']:10s} {r['full_median_steps_per_s']:14.0f} {r['bare_median_steps_per_s']:14.0f} "
              f"{r['ratio_full_to_bare']:10.2f}")
    return {"results": results}
