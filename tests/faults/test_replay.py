"""Issue 25: a faulted run replays exactly, and no stranger can swallow a query of a run.

Zenoh's default query target handed every query of a key to a queryable declared *complete*; a
keyless peer that declared one on sff/** and never answered kept the scheduled faults from being
carried out (the clean no-fault digest, exit 0), the link reports from arriving and restarted
followers out of the run. And a faulted run's result depended on wall-clock luck: two runs of one
freeze substituted 205 and 202 steps. Now the same scenario with a freeze, a kill and a restart
gives one digest, with or without a stranger swallowing every query it can reach."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from sff.scenarios.launch.launcher import free_port
from tests.helpers import LiveRun, process_table, stop_children, summary_of, wait_for

STRANGER = Path(__file__).resolve().parents[1] / "stranger.py"
SETS = ["sim.duration_s=7", "sim.real_time_factor=2", "plant.link_report_steps=100"]
FAULTS = ["freeze:2@2-3", "kill:3@4", "restart:3@5"]


def faulted_run(out: Path, swallow: bool) -> tuple[int, str, dict]:
    """The faulted scenario; with ``swallow``, a stranger's complete queryables on sff/** that never
    answer, on the plant's endpoint and every agent's from the moment the processes are known."""
    args = [a for s in SETS for a in ("--set", s)] + [a for f in FAULTS for a in ("--fault", f)]
    stranger = None
    with LiveRun(out, *args, "--listen", f"tcp/127.0.0.1:{free_port()}") as run:
        try:
            if swallow:
                wait_for(lambda: run.process.poll() is not None or process_table(out).get("endpoints"), 60,
                         "the process table")
                table = process_table(out)
                stranger = subprocess.Popen([sys.executable, str(STRANGER), "swallow", "sff/**", "30", table["endpoint"],
                                             *table["endpoints"].values()], stdout=subprocess.PIPE,
                                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                                            env={**os.environ, "STRANGER_MODE": "peer"})
                assert stranger.stdout.readline().strip() == "swallowing"
            code, _, stderr = run.communicate(timeout_s=180)
            taken = {}
            if stranger is not None:
                os.killpg(stranger.pid, signal.SIGTERM)
                taken = json.loads(stranger.communicate(timeout=20)[0].strip().splitlines()[-1])
        finally:
            if stranger is not None:
                stop_children([stranger])
    return code, stderr, {"summary": summary_of(out), "stranger": taken}


def test_a_faulted_run_replays_exactly_and_a_strangers_complete_queryables_swallow_nothing(tmp_path):
    code_a, err_a, a = faulted_run(tmp_path / "undisturbed", swallow=False)
    code_b, err_b, b = faulted_run(tmp_path / "swallowed", swallow=True)
    print("stepping time (s): undisturbed", a["summary"]["stepping_time_s"], "swallowed", b["summary"]["stepping_time_s"])
    assert code_a == 0, err_a
    assert code_b == 0, err_b
    first, second = a["summary"], b["summary"]
    assert first["status"] == second["status"] == "completed"
    assert first["digest"] == second["digest"]
    for summary in (first, second):
        faults = summary["faults"]
        assert [(f["kind"], f["phase"], f["step"]) for f in faults] == [
            ("freeze", "start", 200), ("freeze", "end", 300), ("kill", "start", 400), ("restart", "start", 500)]
        assert all(f["executed_wall_time"] is not None for f in faults)
        assert [f.get("rejoined_at_step") for f in faults if f["phase"] == "end" or f["kind"] == "restart"] == [300, 500]
        assert summary["absence"]["2"]["substituted_steps"] == {"fault": 100}
        assert summary["absence"]["3"]["substituted_steps"] == {"fault": 100}
        links = {(link["from"], link["to"]): link["sent"] for link in summary["links"]}
        assert set(links) == {(1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)} and links[(1, 2)] == 600
    # The restarted follower restored its weights from the same checkpoint in both runs.
    restored = [json.loads(line.split("restored W from the checkpoint of step ")[1].split()[0]) for run in
                ("undisturbed", "swallowed") for line in (tmp_path / run / "logs" / "agent-3.restart-1.log").read_text()
                .splitlines() if "restored W" in line]
    assert restored == [301, 301]  # W_i of step 301 (sent after u_i(300)): the newest before the kill at step 400
    assert b["stranger"]["queries"] > 0  # it was there, and took its share of the queries


def test_a_scheduled_fault_that_nobody_carries_out_fails_the_run_naming_it(tmp_path):
    """Belt and braces: a plant started by hand has no launcher to carry out its scheduled freeze;
    the run does not go on as if the fault had happened (before: a log warning, the clean no-fault
    digest, exit 0)."""
    from tests.faults.test_trust import HandRun

    run = HandRun(tmp_path, "nobody", "nobody", ["sim.duration_s=3",
                                                 'faults=[{kind="freeze", follower=2, at_s=1.0, until_s=2.0}]'])
    try:
        plant = run.plant()
        run.agents()
        assert wait_for(lambda: plant.poll() is not None, 120, "the plant") and plant.returncode == 1, run.plant_log()
    finally:
        run.close()
    summary = summary_of(run.out)
    assert summary["status"] == "failed" and summary["steps"] == 100
    assert summary["error"].startswith("fault 0 (freeze of follower 2 at 1 s, start) was not carried out"), summary["error"]
