"""``sff bench --startup``: what a run costs beside its steps, as a user's ``sff run`` pays it.

Each repeat is a cold ``sff run paper --set sim.duration_s=10 --no-figures --quiet`` in a process
of its own (so the interpreter's start and every import count) after one warm-up run that fills
numba's cache and Python's bytecode cache. The bytecode goes to a directory of the bench's own
(``PYTHONPYCACHEPREFIX``), with writing it allowed even where ``PYTHONDONTWRITEBYTECODE`` forbids
it: an installed sff has its bytecode (pip compiles it), and a checkout whose every process
compiled each module from source again reached step 0 0.37 s later on this machine (medians of 6
alternated pairs). From its summary.json: ``startup_s`` (the start of ``sff run`` to step 0, which
the launcher takes from the kernel's record of its own start), the stepping time and
``shutdown_s`` (the end of the last step until every process of the run had exited); and,
measured here, the wall time from the command to its exit. Medians over the repeats; the
machine's other load counts, so compare trees by alternating them (docs/performance.md,
"Start-up").
"""

from __future__ import annotations

import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from sff.scenarios.launch.children import child_environment, python_command

STARTUP_SCENARIO = ("paper", "sim.duration_s=10")
FIGURES = ("startup_s", "stepping_s", "shutdown_s", "command_s")


def bytecode_environment(pycache: Path) -> dict[str, str]:
    """The children's environment, with Python's bytecode cache kept (in ``pycache``)."""
    env = {**child_environment(), "PYTHONPYCACHEPREFIX": str(pycache)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def cold_run(out: Path, env: dict[str, str]) -> dict:
    """One ``sff run`` of the paper example in a fresh interpreter; its start-up figures (s)."""
    scenario, override = STARTUP_SCENARIO
    launched = time.time()
    subprocess.run(python_command("sff.scenarios.cli", "run", scenario, "--set", override, "--no-figures", "--quiet",
                                  "--out", str(out)),
                   env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    exited = time.time()
    summary = json.loads((out / "summary.json").read_text())
    return {"startup_s": summary["startup_s"], "stepping_s": summary["stepping_time_s"],
            "shutdown_s": summary["shutdown_s"], "command_s": exited - launched}


def run_startup(repeats: int, out: Path, log=print) -> dict:
    """``repeats`` cold runs after a warm-up; the report (also written to ``out``, JSON)."""
    with tempfile.TemporaryDirectory(prefix="sff-startup-") as tmp:
        env = bytecode_environment(Path(tmp) / "pycache")
        cold_run(Path(tmp) / "warm-up", env)
        rows = []
        for r in range(repeats):
            rows.append(cold_run(Path(tmp) / f"run-{r}", env))
            log(f"  run {r + 1}/{repeats}: " + ", ".join(f"{k} {rows[-1][k]:.3f}" for k in FIGURES))
    report = {"scenario": " ".join(STARTUP_SCENARIO), "repeats": repeats, "bytecode_cached": True, "runs": rows,
              "median": {k: statistics.median(row[k] for row in rows) for k in FIGURES}}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    return report


def print_report(report: dict) -> None:
    m = report["median"]
    print(f"start-up of `sff run {report['scenario']}` (medians of {report['repeats']} cold runs, caches warm):")
    print(f"  sff run -> step 0        {m['startup_s']:6.3f} s")
    print(f"  stepping (1,000 steps)   {m['stepping_s']:6.3f} s")
    print(f"  last step -> all exited  {m['shutdown_s']:6.3f} s")
    print(f"  the command, end to end  {m['command_s']:6.3f} s")
