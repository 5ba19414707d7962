"""A sweep never reports a row it did not run (issue 16, case 5): an existing --out is refused
before anything runs; --resume keeps exactly the points whose finished runs match."""

from __future__ import annotations

import csv
import tomllib

from tests.helpers import sff

SHORT = ["--set", "sim.duration_s=0.3", "--no-figures", "--quiet", "--jobs", "2"]


def rows(out):
    return list(csv.DictReader((out / "sweep.csv").open()))


def mass_of(run_dir) -> float:
    return tomllib.loads((run_dir / "scenario.toml").read_text())["follower"][0]["mass_kg"]


def test_a_sweep_into_an_existing_out_is_refused_and_resume_reruns_exactly_what_differs(tmp_path):
    out = tmp_path / "sweep"
    first = sff("sweep", "paper", "--grid", "follower.0.mass_kg=1.0,2.0", "--out", str(out), *SHORT)
    assert first.returncode == 0, first.stderr
    before = {r["run_dir"]: r for r in rows(out)}
    # Another grid into the same directory: refused up front (it read the earlier runs' numbers
    # and reported them under the new values, exit 0).
    again = sff("sweep", "paper", "--grid", "follower.0.mass_kg=5.0,7.0", "--out", str(out), *SHORT)
    assert again.returncode == 2 and "already holds a sweep" in again.stderr and "--resume" in again.stderr
    assert "Traceback" not in again.stderr and {r["run_dir"]: r for r in rows(out)} == before
    # Resumed with one point changed: the matching point is kept, the other runs again.
    resumed = sff("sweep", "paper", "--grid", "follower.0.mass_kg=1.0,7.0", "--out", str(out), "--resume", *SHORT)
    assert resumed.returncode == 0, resumed.stderr
    kept, rerun = rows(out)
    assert (kept["follower.0.mass_kg"], kept["reused"]) == ("1.0", "True")
    assert (rerun["follower.0.mass_kg"], rerun["reused"]) == ("7.0", "False")
    assert mass_of(out / "run-000") == 1.0 and mass_of(out / "run-001") == 7.0
    assert kept["final_position_error_m"] == before[kept["run_dir"]]["final_position_error_m"]
    assert rerun["final_position_error_m"] != before[rerun["run_dir"]]["final_position_error_m"]
    assert mass_of(out / "run-001.replaced-1") == 2.0  # the earlier run of that point, moved aside, not lost
