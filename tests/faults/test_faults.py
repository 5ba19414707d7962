"""Scheduled faults on real processes: kill, freeze, restart, plant loss; degraded operation."""

from __future__ import annotations

import json
import os
import signal

import h5py
import numpy as np

from sff.scenarios.report.rundir import read_links
from tests.helpers import LiveRun, assert_all_gone, process_table, sff, steps_written, wait_for


def run_with_faults(tmp_path, name: str, duration_s: float, *faults: str, extra: tuple = (),
                    quiet: bool = True) -> tuple[dict, object]:
    out = tmp_path / name
    args = ["run", "--out", str(out), "--no-figures", "--set", f"sim.duration_s={duration_s}", *extra]
    args += ["--quiet"] if quiet else []
    for fault in faults:
        args += ["--fault", fault]
    result = sff(*args, timeout=400)
    summary = json.loads((out / "summary.json").read_text())
    assert_all_gone({k: v for k, v in enumerate(process_table(out).get("all", []))})
    return summary, result


def final_errors(summary) -> dict[int, float]:
    return {f["id"]: f["final_position_error_m"] for f in summary["followers"]}


def test_a_killed_follower_is_out_from_its_step_and_the_others_keep_converging(tmp_path):
    summary, result = run_with_faults(tmp_path, "kill", 20, "kill:2@3", extra=("--set", "plant.link_report_steps=100"))
    assert result.returncode == 0, result.stderr
    assert summary["status"] == "completed"  # the absence is the scheduled fault's
    # --quiet: the result, and of the faults a count (each one's line is the unquiet terminal's)
    assert "faults: 1 scheduled (1 carried out)\n" in result.stdout and "kill follower 2" not in result.stdout
    (fault,) = summary["faults"]
    assert fault["kind"] == "kill" and fault["follower"] == 2 and fault["step"] == 300
    assert fault["detected_at_step"] == 300  # out from the step of its schedule, by the schedule
    # What the plant itself saw, and when (a wall-clock fact): its token vanished, or a ping found nobody.
    assert fault["detected_how"] in ("its liveliness token vanished", "a ping found no queryable of it"), fault
    assert fault["detected_after_s"] < 5.0, fault
    assert summary["absence"]["2"] == {"substituted_steps": {"fault": 1700}, "unexplained_steps": 0,
                                       "unexplained_from_step": None, "unexplained_to_step": None}
    assert fault["policy"] == "zero"
    for neighbour in ("1", "3"):
        assert any(e["neighbour"] == 2 and e["event"] == "gone" for e in summary["neighbour_events"][neighbour])
    errors = final_errors(summary)
    assert errors[1] < 0.01 and errors[3] < 0.01
    with h5py.File(tmp_path / "kill" / "results.h5", "r") as f:
        u = f["u"][()]
        s = f["s"][()]
    assert np.all(u[300:, 1] == 0.0)  # the policy: zero thrust for the gone follower, from the fault's step
    assert np.all(np.isnan(s[300:, 1])) and not np.any(np.isnan(s[:300, 1]))
    # What follower 2 measured on its links went to results.h5 as the run went (every 100 steps):
    # its records up to its last answer outlive it (before, a dead agent's links were not recorded).
    links = {(link["from"], link["to"]): link for link in summary["links"]}
    recorded = read_links(tmp_path / "kill" / "results.h5")
    for sender in (1, 3):
        sent = recorded[(sender, 2)]["send_step"]
        assert 200 <= len(sent) <= 301 and np.array_equal(sent, np.arange(len(sent)))
        assert links[(sender, 2)]["sent"] == len(sent)
    assert np.array_equal(recorded[(1, 3)]["send_step"], np.arange(2000))  # a live one's: the whole run


def test_a_frozen_follower_is_out_for_its_freeze_and_rejoins_at_the_thaw(tmp_path):
    # A follower its own scheduled freeze stopped is out from the freeze's step and back at the thaw's
    # (the plant holds that step until it answers); an unscheduled one is gone only after
    # degraded.freeze_limit_s (10 s: slowness is waited for).
    summary, result = run_with_faults(tmp_path, "freeze", 30, "freeze:3@3-6")
    assert result.returncode == 0, result.stderr
    start, end = summary["faults"]
    assert start["phase"] == "start" and end["phase"] == "end"
    # What the plant noticed itself, if the thaw did not come first (300 steps unpaced take less than
    # the ping's 1 s): the ping sent with the fault went unanswered.
    assert start.get("detected_how", "a ping went unanswered") == "a ping went unanswered", start
    gone = next(e for e in summary["events"] if e["event"] == "gone")
    assert gone["cause"] == "fault" and gone["step"] == 300
    assert summary["absence"]["3"]["substituted_steps"] == {"fault": 300}
    assert summary["absence"]["3"]["unexplained_steps"] == 0
    assert end["rejoined_at_step"] == 600
    assert end["reconverged_after_sim_s"] is not None
    assert all(e < 0.01 for e in final_errors(summary).values())


def test_a_restarted_follower_recovers_its_weights_rejoins_and_reconverges(tmp_path):
    # Killed after the formation settled (about 9 s), restarted 1 s later, at which step the plant
    # waits for the new process; 25 s leave it 14 s of simulated time to reconverge.
    summary, result = run_with_faults(tmp_path, "restart", 25, "kill:2@10", "restart:2@11",
                                      extra=("--set", "plant.link_report_steps=500"))
    assert result.returncode == 0, result.stderr
    kill, restart = summary["faults"]
    assert restart["kind"] == "restart" and restart["rejoined_at_step"] == 1100  # held for it: the schedule's step
    # Its links' series is the whole run's: the killed process's records up to its last answer (step
    # 500 or 1000), then the restarted one's, from the step it rejoined to the end.
    sent = read_links(tmp_path / "restart" / "results.h5")[(1, 2)]["send_step"]
    (cut,) = np.flatnonzero(np.diff(sent) != 1)
    assert sent[0] == 0 and np.array_equal(sent[: cut + 1], np.arange(cut + 1)) and 499 <= sent[cut] <= 1000
    assert sent[cut + 1] == 1100 and sent[-1] == 2499
    assert next(link for link in summary["links"] if (link["from"], link["to"]) == (1, 2))["sent"] == len(sent)
    assert restart["rejoined_after_s"] < 30.0
    assert restart["reconverged_after_sim_s"] is not None and restart["reconverged_after_sim_s"] < 14.0, restart
    assert all(e < 0.01 for e in final_errors(summary).values())
    log = (tmp_path / "restart" / "logs" / "agent-2.restart-1.log").read_text()
    assert "restored W from the checkpoint" in log


def test_a_scheduled_plant_kill_ends_the_run_and_keeps_the_completed_steps_and_the_faults_before_it(tmp_path):
    summary, result = run_with_faults(tmp_path, "plant", 100, "freeze:3@1-2", "kill:2@3", "kill_plant@4",
                                      "restart:2@50", quiet=False)
    assert result.returncode == 1 and "plant" in result.stderr
    assert summary["status"] == "failed"
    with h5py.File(tmp_path / "plant" / "results.h5", "r") as f:
        steps = f["t"].shape[0]
    assert steps == summary["steps"] and 390 <= steps <= 401
    # The faults before the plant's death keep their records (the launcher's: the plant's died with it),
    # and the one after it is listed as not reached.
    done = [(f["kind"], f["phase"], f["step"], f["carried_out"], f["recorded_by"]) for f in summary["faults"]]
    assert done == [("freeze", "start", 100, True, "launcher"), ("freeze", "end", 200, True, "launcher"),
                    ("kill", "start", 300, True, "launcher"), ("kill_plant", "start", 400, True, "launcher")], done
    assert [(f["kind"], f["step"]) for f in summary["faults_not_reached"]] == [("restart", 5000)]
    # What was stepped, timed: the stepping time up to the plant's death, not 0 s (0 steps/s).
    assert 0.05 < summary["stepping_time_s"] < summary["wall_time_s"] and summary["steps_per_s"] > 20, summary
    assert f"{steps} steps, {steps / 100:.2f} s simulated in {summary['stepping_time_s']:.2f} s" in result.stdout
    terminal = result.stdout.split("faults: ", 1)[1].splitlines()
    assert terminal[:6] == ["5 scheduled (4 carried out, 1 not reached)",
                            "  freeze follower 3 at 1 s (step 100): carried out",
                            "  thaw follower 3 at 2 s (step 200): carried out",
                            "  kill follower 2 at 3 s (step 300): carried out",
                            "  kill_plant at 4 s (step 400): carried out",
                            "  restart follower 2 at 50 s (step 5000): not reached"], result.stdout
    assert sff("plot", str(tmp_path / "plant")).returncode == 0


def test_an_unscheduled_death_degrades_the_run_and_is_reported(tmp_path):
    out = tmp_path / "crash"
    with LiveRun(out, "--set", "sim.duration_s=60") as run:
        run.wait_until_stepping()
        wait_for(lambda: steps_written(out) >= 250, 60, "a first block of results")
        os.kill(run.pids()["agent-3"], signal.SIGKILL)
        code, _, stderr = run.communicate(timeout_s=120)
        pids = run.pids()
    assert_all_gone(pids)
    assert code == 1 and "agent-3" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "degraded" and "agent-3" in summary["error"]  # completed, with a follower lost
    assert any(e["event"] == "gone" and e["follower"] == 3 for e in summary["events"])
    errors = final_errors(summary)
    assert errors[1] < 0.01 and errors[2] < 0.01
