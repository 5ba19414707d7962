"""The paper's swarm as real OS processes over real Zenoh sessions on loopback."""

from __future__ import annotations

import os
import signal
import tomllib

import h5py
import numpy as np
import pytest
import tomli_w

from sff.plant.results import digest_of, read_datasets
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario, load_scenario_text, preset_names, resolve_path
from tests.helpers import LiveRun, assert_all_gone, process_table, sff, steps_written, summary_of, wait_for

DATASETS = ("t", "q", "v", "q_des", "v_des", "u", "s")


def test_paper_run_converges_within_thrust_limit_and_equals_the_in_process_reference(first_run):
    _, out, result = first_run  # `sff run`, as a newcomer types it (tests/conftest.py)
    assert result.returncode == 0 and out is not None, result.stderr
    summary = summary_of(out)
    assert summary["status"] == "completed" and summary["converged"] is True
    assert summary["steps"] == 6000 and summary["n_followers"] == 3
    for follower in summary["followers"]:
        assert follower["final_position_error_m"] < 0.01, follower
        assert follower["settle_time_s"] is not None and follower["settle_time_s"] < 30.0
        assert follower["max_thrust_n"] <= 2.0
        assert follower["messages_sent"] == 6000 * 2  # one sliding message (heard by both neighbours) and one control
        assert follower["messages_rejected"] == 0
    with h5py.File(out / "results.h5", "r") as f:
        for name in DATASETS:
            assert f[name].shape[0] == 6000
        assert f["q"].shape == (6000, 3, 3)
        assert np.max(np.abs(f["u"][()])) <= 2.0
        assert f["q"].attrs["units"] == "m"
    # The distributed run is exactly the in-process computation with the same numeric core.
    reference = simulate(load_scenario("paper"))
    recorded = read_datasets(out / "results.h5", tuple(reference))  # every series, the derived delta-v too
    for name in reference:
        np.testing.assert_array_equal(recorded[name], reference[name], err_msg=name)
    assert summary["digest"] == digest_of(reference)
    # The run directory holds the resolved scenario and the figures.
    resolved = load_scenario_text((out / "scenario.toml").read_text(), "scenario.toml")
    assert resolved == load_scenario("paper")
    for name in ("position_error", "velocity_error", "thrust", "formation_3d", "sliding"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 5000
    assert_all_gone(process_table(out)["processes"])


def test_two_runs_of_one_scenario_give_the_same_digest(tmp_path):
    digests = []
    for name in ("a", "b"):
        result = sff("run", "--out", str(tmp_path / name), "--set", "sim.duration_s=3", "--quiet", "--no-figures")
        assert result.returncode == 0, result.stderr
        digests.append(summary_of(tmp_path / name)["digest"])
        assert not (tmp_path / name / "figures").exists()  # --no-figures
    assert digests[0] == digests[1]
    a, b = read_datasets(tmp_path / "a" / "results.h5"), read_datasets(tmp_path / "b" / "results.h5")
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


@pytest.mark.parametrize("preset", preset_names())
def test_every_shipped_scenario_runs(tmp_path, preset):
    out = tmp_path / preset
    scenario = load_scenario(preset)
    # The large rings ten followers to a process (the same digest as one each: test_scale.py), so
    # that this test stays short; one process per follower at N = 30 is test_scale.py's, at N = 100
    # sff bench's.
    grouped = ["--followers-per-process", "10"] if len(scenario.follower) >= 30 else []
    result = sff("run", preset, "--out", str(out), "--set", "sim.duration_s=1", "--quiet", "--no-figures", *grouped)
    assert result.returncode == 0, result.stderr
    summary = summary_of(out)
    assert summary["status"] == "completed"
    assert summary["steps"] == round(1.0 / scenario.sim.dt_s)
    assert summary["n_followers"] == len(scenario.follower)
    # every directed link recorded (issue 10, defect 9: a ring of 30 recorded 58 of its 60)
    assert len(summary["links"]) == int((scenario.adjacency_matrix() > 0).sum())


def test_open_loop_law_none_applies_zero_thrust(tmp_path):
    out = tmp_path / "open"
    result = sff("run", "--out", str(out), "--set", "controller.law=none", "--set", "sim.duration_s=2", "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr
    with h5py.File(out / "results.h5", "r") as f:
        assert np.all(f["u"][()] == 0.0)
        assert np.all(f["weights_norm"][()] == 0.0)
        assert np.any(f["s"][()] != 0.0)


def test_a_killed_agent_fails_the_run_fast_with_a_clear_error_and_no_orphans(tmp_path):
    out = tmp_path / "killed"
    with LiveRun(out, "--set", "sim.duration_s=600", "--set", "degraded.on_loss=fail") as run:
        run.wait_until_stepping()
        pids = run.pids()
        os.kill(pids["agent-2"], signal.SIGKILL)
        code, _, stderr = run.communicate(timeout_s=30)
        assert code == 1
        assert "agent-2" in stderr and "SIGKILL" in stderr
        assert "follower 2" in stderr  # the plant's own diagnosis, naming the follower and the step
        summary = summary_of(out)
        assert summary["status"] == "failed" and "follower 2" in summary["error"]
        assert_all_gone(pids)
        assert_all_gone({"launcher": run.process.pid})


def test_ctrl_c_stops_everything_and_keeps_the_completed_steps(tmp_path):
    out = tmp_path / "interrupted"
    # alone on the machine by construction (its own register of runs), and pinned as asked
    (tmp_path / "runtime").mkdir()
    with LiveRun(out, "--set", "sim.duration_s=600", "--set", "processes.pin_cpus=true",
                 env={"XDG_RUNTIME_DIR": str(tmp_path / "runtime")}) as run:
        run.wait_until_stepping()
        wait_for(lambda: steps_written(out) >= 250, 60, "a first block of results")
        pids = run.pids()
        # processes.pin_cpus = true: the plant to the first CPU, the agent processes round robin, each
        # thread of a process to its process's CPU
        cpus = process_table(out)["cpus"]
        usable = sorted(os.sched_getaffinity(0))
        if len(usable) > 1:
            assert cpus == {"plant": usable[0], "agent-1": usable[1], "agent-2": usable[2 % len(usable)],
                            "agent-3": usable[3 % len(usable)]}, cpus
            for role, pid in pids.items():
                assert {os.sched_getaffinity(int(tid)) == {cpus[role]} for tid in os.listdir(f"/proc/{pid}/task")} \
                    == {True}, role
        else:
            assert cpus == {}
        os.kill(run.process.pid, signal.SIGINT)
        code, stdout, _ = run.communicate(timeout_s=30)
        assert code == 130
        assert_all_gone(pids)
    summary = summary_of(out)
    assert summary["status"] == "interrupted"
    with h5py.File(out / "results.h5", "r") as f:
        steps = f["t"].shape[0]
        assert steps == summary["steps"] >= 250
        np.testing.assert_allclose(f["t"][()], np.arange(steps) * 0.01, atol=1e-9)
    assert not (out / "results.h5.journal").exists()
    replot = sff("plot", str(out))
    assert replot.returncode == 0, replot.stderr
    assert (out / "figures" / "thrust.png").exists()


def test_a_killed_plant_ends_the_run_and_leaves_every_completed_step_readable(tmp_path):
    out = tmp_path / "plant-killed"
    with LiveRun(out, "--set", "sim.duration_s=600") as run:
        run.wait_until_stepping()
        wait_for(lambda: steps_written(out) >= 250, 60, "a first block of results")
        pids = run.pids()
        os.kill(pids["plant"], signal.SIGKILL)
        code, _, stderr = run.communicate(timeout_s=30)
        assert code == 1 and "plant" in stderr
        assert_all_gone(pids)
    summary = summary_of(out)
    assert summary["status"] == "failed"
    assert summary["steps_recovered_from_journal"] > 0 or summary["steps"] % 250 == 0
    with h5py.File(out / "results.h5", "r") as f:
        steps = f["t"].shape[0]
        assert steps == summary["steps"] > 250
        np.testing.assert_allclose(f["t"][()], np.arange(steps) * 0.01, atol=1e-9)
        # every recovered row is a real step: q(k+1) = q(k) + v(k) dt + O(dt^2 u_max) up to the end
        q, v = f["q"][()], f["v"][()]
        assert np.max(np.abs(q[1:] - q[:-1] - v[:-1] * 0.01)) < 0.5 * 2.0 * 0.01**2 * 1.01
    assert sff("plot", str(out)).returncode == 0


def test_bad_scenario_exits_2_before_any_process_starts(tmp_path):
    bad = tmp_path / "bad.toml"
    data = tomllib.loads(resolve_path("paper").read_text())
    data["sim"]["dt_s"] = -0.01
    bad.write_text(tomli_w.dumps(data))
    out = tmp_path / "never"
    result = sff("run", str(bad), "--out", str(out))
    assert result.returncode == 2
    assert str(bad) in result.stderr and "sim.dt_s" in result.stderr and "-0.01" in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


def test_real_time_factor_paces_the_run(tmp_path):
    out = tmp_path / "paced"
    result = sff("run", "--out", str(out), "--quiet", "--no-figures", "--set", "sim.duration_s=3",
                 "--set", "sim.real_time_factor=2.0")
    assert result.returncode == 0, result.stderr
    summary = summary_of(out)
    assert summary["stepping_time_s"] >= 1.45  # 3 s of sim at 2x wall
    assert summary["real_time_factor"] <= 2.05
