"""A sweep never reports a row it did not run (issue 16, case 5): an existing --out is refused
before anything runs; --resume keeps exactly the points whose finished runs match."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import time
import tomllib

import pytest

from tests.helpers import SFF, assert_all_gone, sff, wait_for

SHORT = ["--set", "sim.duration_s=0.3", "--no-figures", "--quiet", "--jobs", "2"]


def rows(out):
    return list(csv.DictReader((out / "sweep.csv").open()))


def mass_of(run_dir) -> float:
    return tomllib.loads((run_dir / "scenario.toml").read_text())["follower"][0]["mass_kg"]


def test_a_sweep_into_an_existing_out_is_refused_and_resume_reruns_exactly_what_differs(tmp_path):
    out = tmp_path / "sweep"
    first = sff("sweep", "paper", "--grid", "follower.1.mass_kg=1.0,2.0", "--out", str(out), *SHORT)
    assert first.returncode == 0, first.stderr
    before = {r["run_dir"]: r for r in rows(out)}
    # Another grid into the same directory: refused up front (it read the earlier runs' numbers
    # and reported them under the new values, exit 0).
    again = sff("sweep", "paper", "--grid", "follower.1.mass_kg=5.0,7.0", "--out", str(out), *SHORT)
    assert again.returncode == 2 and "already holds a sweep" in again.stderr and "--resume" in again.stderr
    assert "Traceback" not in again.stderr and {r["run_dir"]: r for r in rows(out)} == before
    # Resumed with one point changed: the matching point is kept, the other runs again.
    resumed = sff("sweep", "paper", "--grid", "follower.1.mass_kg=1.0,7.0", "--out", str(out), "--resume", *SHORT)
    assert resumed.returncode == 0, resumed.stderr
    kept, rerun = rows(out)
    assert (kept["follower.1.mass_kg"], kept["reused"]) == ("1.0", "True")
    assert (rerun["follower.1.mass_kg"], rerun["reused"]) == ("7.0", "False")
    assert mass_of(out / "run-000") == 1.0 and mass_of(out / "run-001") == 7.0
    assert kept["final_position_error_m"] == before[kept["run_dir"]]["final_position_error_m"]
    assert rerun["final_position_error_m"] != before[rerun["run_dir"]]["final_position_error_m"]
    assert mass_of(out / "run-001.replaced-1") == 2.0  # the earlier run of that point, moved aside, not lost


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "Ctrl-C"])
def test_a_stopped_sweep_stops_every_run_and_writes_the_table_of_what_ran(tmp_path, sig, code):
    """Issue 17: SIGTERM killed `sff sweep` at once (rc 143) and orphaned its runs, which ran to the
    end; Ctrl-C printed a KeyboardInterrupt traceback and wrote no sweep.csv."""
    out = tmp_path / "sweep"
    sweep = subprocess.Popen([*SFF, "sweep", "paper", "--grid", "controller.kappa1=2,10,20", "--set", "sim.duration_s=600",
                              "--set", "sim.real_time_factor=1", "--jobs", "2", "--no-figures", "--quiet", "--out",
                              str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    pids = {}
    try:
        def two_stepping():
            tables = [out / f"run-{i:03d}" / "processes.json" for i in range(2)]
            return all(t.exists() and (t.parent / "results.h5").exists() for t in tables)

        wait_for(two_stepping, 120, "two runs stepping")
        for i in range(2):
            table = json.loads((out / f"run-{i:03d}" / "processes.json").read_text())
            pids.update({f"{i}-{role}": pid for role, pid in table["processes"].items()})
            pids[f"{i}-launcher"] = table["launcher"]
        start = time.monotonic()
        os.killpg(sweep.pid, sig)  # as a terminal's Ctrl-C reaches the foreground group
        _, stderr = sweep.communicate(timeout=60)
        assert time.monotonic() - start < 10.0 + 5.0
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait(timeout=10)
    assert sweep.returncode == code, stderr
    assert "Traceback" not in stderr and "sweep stopped by" in stderr
    assert_all_gone(pids, timeout_s=10)
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [r["status"] for r in rows] == ["interrupted", "interrupted", "not run"], rows


def test_a_monte_carlo_runs_every_grid_point_at_the_same_drawn_samples_and_writes_their_statistics(tmp_path):
    out = tmp_path / "mc"
    result = subprocess.run([*SFF, "sweep", "paper", "--out", str(out), *SHORT, "--grid", "follower.1.mass_kg=1.0,1.2",
                             "--samples", "2", "--seed", "5", "--random", "follower.2.mass_kg=uniform:0.9,1.1"],
                            capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr
    table = rows(out)
    assert [(r["follower.1.mass_kg"], r["sample"]) for r in table] == [("1.0", "0"), ("1.0", "1"), ("1.2", "0"),
                                                                      ("1.2", "1")]
    drawn = [float(r["follower.2.mass_kg"]) for r in table]
    assert drawn[:2] == drawn[2:] and drawn[0] != drawn[1] and all(0.9 <= m < 1.1 for m in drawn)  # common samples
    for r in table:  # each run is of its drawn value
        ran = tomllib.loads((out / os.path.basename(r["run_dir"]) / "scenario.toml").read_text())
        assert ran["follower"][1]["mass_kg"] == float(r["follower.2.mass_kg"]) and r["status"] == "completed"
    stats = list(csv.DictReader((out / "sweep_stats.csv").open()))
    assert [(s["follower.1.mass_kg"], s["runs"]) for s in stats] == [("1.0", "2"), ("1.2", "2")]
    errors = [float(r["final_position_error_m"]) for r in table[:2]]
    assert float(stats[0]["final_position_error_m_p50"]) == pytest.approx(sum(errors) / 2)
    assert (out / "sweep_stats.png").exists() and "statistics:" in result.stdout


def test_a_monte_carlo_without_its_keys_or_with_a_draw_the_scenario_refuses_is_bad_input(tmp_path):
    alone = sff("sweep", "paper", "--out", str(tmp_path / "a"), "--samples", "3")
    assert alone.returncode == 2 and "--random" in alone.stderr
    negative = sff("sweep", "paper", "--out", str(tmp_path / "b"), "--samples", "50", "--seed", "1",
                   "--random", "follower.1.mass_kg=normal:0.1,1.0")
    assert negative.returncode == 2
    assert "sample " in negative.stderr and "follower.1.mass_kg" in negative.stderr and "greater than 0" in negative.stderr
    assert not (tmp_path / "b").exists() or not any((tmp_path / "b").iterdir())  # nothing ran
