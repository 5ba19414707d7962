"""``sff bench --perturbed``: what the perturbed plant costs a run.

One orbit (5,700 s) of the paper's formation at ``sim.control_period_s = 0.1`` (57,000 control
steps of ten 10 ms RK4 substeps each), with J2 and drag on an inclined orbit, against the same
number of control steps of the two-body plant (the relative dynamics (1)). The runs alternate,
so that the machine's drift falls on both alike; the report gives each run's time per control
step and the ratio of the medians (the issue's target: at most 1.2).
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from sff.scenarios.bench.speed import one_run

ORBIT_S = 5700.0
COMMON = ["sim.control_period_s=0.1", "degraded.checkpoint_every_s=10"]
PERTURBED = ["plant.forces.j2=true", "plant.forces.drag=true", "orbit.inclination_deg=51.6"]


def run_perturbed(orbits: float = 1.0, repeats: int = 3, out: Path | None = None, log=print) -> dict:
    duration = [f"sim.duration_s={ORBIT_S * orbits!r}", *COMMON]
    cases = {"two_body": duration, "j2_drag": duration + PERTURBED}
    rows: dict[str, list[dict]] = {name: [] for name in cases}
    with tempfile.TemporaryDirectory(prefix="sff-bench-perturbed-") as tmp:
        workdir = Path(tmp)
        one_run("paper", ["sim.duration_s=10", *COMMON, *PERTURBED], workdir, "warmup")  # compiles the kernels
        for r in range(repeats):
            order = list(cases) if r % 2 == 0 else list(reversed(cases))
            for name in order:
                rows[name].append(one_run("paper", cases[name], workdir, f"{name}-{r}"))
                log(f"  {name:9s} {r + 1}/{repeats}: {rows[name][-1]['time_per_step_ms']:.3f} ms per control step")
    medians = {name: statistics.median(row["time_per_step_ms"] for row in rows[name]) for name in cases}
    report = {
        "when": time.strftime("%Y-%m-%d %H:%M:%S"),
        "scenario": "paper",
        "control_steps": int(round(ORBIT_S * orbits / 0.1)),
        "overrides": cases,
        "time_per_step_ms": {name: [row["time_per_step_ms"] for row in rows[name]] for name in cases},
        "median_time_per_step_ms": medians,
        "ratio": medians["j2_drag"] / medians["two_body"],
        "target_ratio": 1.2,
    }
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=2) + "\n")
    log(f"J2 + drag / two-body, {report['control_steps']} control steps: {medians['j2_drag']:.3f} / "
        f"{medians['two_body']:.3f} ms per step = {report['ratio']:.3f} (target <= 1.2)")
    return report
