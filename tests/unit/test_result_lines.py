"""The run's result on the terminal (scenarios.cli.print_result): its faults, compact, whoever ran it."""

from __future__ import annotations

from sff.scenarios.cli import MAX_FAULT_LINES, fault_lines


def _kill(index: int, step: int, **record) -> dict:
    return {"index": index, "kind": "kill", "phase": "start", "follower": 2, "step": step, "sim_time_s": step / 100,
            "executed_wall_time": 1.0, "carried_out": True, **record}


def test_each_fault_is_one_line_in_step_order_with_what_the_plant_saw_and_what_was_not_reached():
    summary = {"faults": [_kill(1, 300, detected_at_step=300, detected_after_s=0.004,
                                detected_how="its liveliness token vanished"),
                          {"index": 0, "kind": "freeze", "phase": "end", "follower": 3, "step": 200, "sim_time_s": 2.0,
                           "executed_wall_time": 1.0, "carried_out": True, "rejoined_at_step": 200,
                           "rejoined_after_s": 0.02, "reconverged_after_sim_s": 1.5},
                          _kill(2, 400, executed_wall_time=None, carried_out=False)],
               "faults_not_reached": [{"index": 3, "kind": "kill_plant", "phase": "start", "follower": None,
                                       "step": 5000, "sim_time_s": 50.0}],
               "events": [{"event": "gone"}, {"event": "back"}, {"event": "fault"}]}
    head, thaw, kill, lost, plant, events = fault_lines(summary)
    assert head == "faults: 4 scheduled (2 carried out, 1 NOT carried out, 1 not reached)"
    assert thaw == "  thaw follower 3 at 2 s (step 200): carried out; back at step 200 after 0.02 s; re-converged " \
                   "1.5 s (sim) later"
    assert kill == "  kill follower 2 at 3 s (step 300): carried out; out from step 300; detected after 0.004 s (its " \
                   "liveliness token vanished)"
    assert lost.startswith("  kill follower 2 at 4 s (step 400): NOT carried out")
    assert plant == "  kill_plant at 50 s (step 5000): not reached"
    assert events == "events: gone 1, back 1 (summary.json events)"
    assert fault_lines(summary, quiet=True) == [head]  # --quiet: the count only


def test_beyond_ten_faults_the_rest_is_a_count_and_a_run_without_faults_prints_none():
    summary = {"faults": [_kill(n, 100 * n) for n in range(47)]}
    lines = fault_lines(summary)
    assert lines[0] == "faults: 47 scheduled (47 carried out)"
    assert len(lines) == 1 + MAX_FAULT_LINES + 1 and lines[-1] == "  and 37 more, see summary.json (faults)"
    assert fault_lines({"faults": [], "faults_not_reached": [], "events": []}) == []


def test_a_dead_plants_faults_say_they_are_the_launchers_records():
    lines = fault_lines({"faults": [_kill(0, 300, recorded_by="launcher")]})
    assert lines[1] == "  kill follower 2 at 3 s (step 300): carried out"
    assert lines[2] == "  (the launcher's records: the plant died, and what it saw of the faults with it)"
