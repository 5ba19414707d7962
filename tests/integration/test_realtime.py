"""Real-time mode: simulated time paced to the wall clock, no lockstep barrier, deadline misses
handled by degraded.thrust and counted per follower."""

from __future__ import annotations

import json

import h5py
import numpy as np

from sff.plant.realtime import DeadlineLog
from tests.helpers import assert_realtime_outcome, sff


def test_a_frozen_agent_misses_its_deadlines_while_the_others_and_the_plant_keep_the_pace(tmp_path):
    out = tmp_path / "run"
    result = sff("run", "paper", "--realtime", "--set", "sim.duration_s=3", "--fault", "freeze:2@1.0-1.3",
                 "--out", str(out), "--quiet", timeout=120)
    assert "real time x1 (not bit-reproducible)" in result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert_realtime_outcome(result.returncode, summary)
    absent = summary["absence"]["2"]
    assert absent["substituted_steps"]["late"] - absent["unexplained_steps"] >= 20  # the freeze's misses: its fault's
    realtime = summary["realtime"]
    assert summary["steps"] == 300
    assert realtime["factor"] == 1.0 and realtime["reproducible"] is False
    assert 2.95 <= summary["stepping_time_s"] <= 4.0  # 3 s simulated at the wall clock's pace
    misses = {int(fid): f["deadline_misses"] for fid, f in realtime["followers"].items()}
    # Frozen for 0.3 s of simulated time = 30 steps: each a missed deadline. The others do not
    # wait for its s_2 (no barrier), so they keep theirs - but for what a busy 2-core machine costs
    # any process at a 10 ms deadline (0-12 misses of 300 seen), far fewer than the frozen one.
    assert 20 <= misses[2] <= 60, misses
    assert misses[1] < misses[2] / 2 and misses[3] < misses[2] / 2, misses
    assert realtime["miss_bucket_s"] == 1.0 and realtime["misses_per_bucket"][1][1] >= 20  # in the second of the freeze
    assert realtime["followers"]["1"]["latency_median_s"] < realtime["deadline_s"]
    with h5py.File(out / "results.h5", "r") as f:
        thrust = f["u"][:, 1, :]
        sliding = f["s"][:, 1, :]
    # degraded.thrust = "zero" for the missed steps: no thrust and no sliding variable recorded
    missed = np.isnan(sliding).any(axis=1)
    assert missed.sum() == misses[2]
    assert np.all(thrust[missed] == 0.0)
    assert (out / "figures" / "realtime.png").stat().st_size > 10_000
    figure = json.loads((out / "figures" / "figures.json").read_text())["realtime.png"]
    latency, misses_axes = figure["axes"]
    assert latency["xscale"] == "log" and latency["xlabel"] == "control latency [ms]"
    assert sorted(latency["series"]) == ["deadline", "follower 1", "follower 2", "follower 3"]
    assert f"follower 2: {misses[2]}" in misses_axes["series"]


def test_realtime_needs_a_positive_factor():
    result = sff("run", "paper", "--set", "sim.realtime=true", "--quiet")
    assert result.returncode == 2 and "realtime = true needs real_time_factor > 0" in result.stderr


def test_the_deadline_log_reads_quantiles_off_its_histogram():
    log = DeadlineLog(2, 0.01, 1000, 1.0)
    rng = np.random.default_rng(3)
    latencies = rng.lognormal(np.log(2e-3), 0.5, 5000)
    for value in latencies:
        log.control(0, float(value))
    for step in (5, 6, 990):
        log.miss(1, step)
    summary = log.summary([7, 9], 1000)
    assert abs(summary["followers"]["7"]["latency_median_s"] / np.median(latencies) - 1) < 0.02
    assert abs(summary["followers"]["7"]["latency_p99_s"] / np.quantile(latencies, 0.99) - 1) < 0.02
    assert summary["followers"]["7"]["latency_max_s"] == latencies.max()
    assert summary["followers"]["9"]["deadline_misses"] == 3 and summary["followers"]["9"]["latency_median_s"] is None
    assert summary["misses_per_bucket"][1][0] == 2 and summary["misses_per_bucket"][1][9] == 1
    long = DeadlineLog(1, 0.01, 10**8, 1.0)  # 1e6 s: the miss counts stay at MISS_BUCKETS spans
    assert long.bucket_s == 1000.0 and long.misses_per_bucket.shape == (1, 1000)
    assert summary["deadline_misses"] == 3 and summary["miss_fraction"] == 3 / 2000
