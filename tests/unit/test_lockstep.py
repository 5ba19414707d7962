"""The plant's lockstep policy (plant.lockstep) driven by event sequences, with a hand-turned clock:
who takes part, who is gone and why, what is sent again, and when the result is not the clean one.
Each of issue 16's silent result changes is a sequence here; the integration tests run the same
cases over real processes."""

from __future__ import annotations

import pytest

from sff.bus.messages import MessageRejected
from sff.bus.process import RunFailed
from sff.plant.lockstep import ACCEPTED, FAULT, LEFT, REPEATED, SILENT, STALE, Limits, Lockstep, ScheduledFault

IDS = [1, 2, 3]
S = {1: "session-1", 2: "session-2", 3: "session-3"}


class Clock:
    def __init__(self) -> None:
        self.t = 100.0
        self.lockstep: Lockstep | None = None

    def __call__(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        """Let time pass with the watcher looking every 50 ms, as the plant's does (a longer gap
        between two looks is a stall of the plant's own)."""
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = min(end, self.t + 0.05)
            if self.lockstep is not None and self.t < end - 1e-9:
                (self.lockstep.tick if self.lockstep.step >= 0 else self.lockstep.startup_tick)()

    def jump(self, seconds: float) -> None:
        """Time passes with nobody looking: the plant did not run."""
        self.t += seconds


class Port:
    """Records what the policy asks for."""

    def __init__(self) -> None:
        self.states: list[tuple[int, bytes, list[int]]] = []
        self.integrated: list[tuple[int, list[bool]]] = []
        self.pings: list[tuple[list[int], int]] = []
        self.faults: list[tuple[int, str]] = []
        self.woken = 0

    def publish_states(self, step, membership, indices):
        self.states.append((step, membership, list(indices)))

    def integrate(self, step, received):
        self.integrated.append((step, received.tolist()))

    def ping(self, follower_ids, step):
        self.pings.append((list(follower_ids), step))

    def execute_fault(self, number, phase):
        self.faults.append((number, phase))
        return 1.0

    def wake(self):
        self.woken += 1

    def pinged(self) -> set[int]:
        return {fid for ids, _ in self.pings for fid in ids}


def make(steps: int = 100, faults=(), **limits) -> tuple[Lockstep, Port, Clock]:
    clock, port = Clock(), Port()
    lockstep = Lockstep(IDS, Limits(dt_s=0.01, steps=steps, **limits), port, faults, clock=clock, wall=clock)
    clock.lockstep = lockstep
    return lockstep, port, clock


def started(steps: int = 100, faults=(), **limits) -> tuple[Lockstep, Port, Clock]:
    """Every follower's token seen and its ping answered; step 0's states out."""
    lockstep, port, clock = make(steps, faults, **limits)
    for fid in IDS:
        lockstep.on_token(fid, True)
        assert lockstep.on_pong(fid, S[fid], -1) is None
    assert lockstep.ready()
    lockstep.start()
    lockstep.tick()
    return lockstep, port, clock


def control(lockstep: Lockstep, fid: int, step: int, payload: bytes | None = None) -> str:
    payload = payload if payload is not None else f"u{fid}@{step}".encode()
    verdict = lockstep.check_control(fid, step, S[fid], payload)
    if verdict == ACCEPTED:
        lockstep.control_received(lockstep.members[fid].index)
    return verdict


def step(lockstep: Lockstep, k: int, fids=IDS) -> None:
    for fid in fids:
        assert control(lockstep, fid, k) == ACCEPTED


def test_a_step_begins_when_every_follower_answered_and_ends_with_the_last_control():
    lockstep, port, clock = make()
    lockstep.on_token(1, True)
    assert port.pings == [([1], 0)]  # a token is a hint: the plant asks who holds it
    assert not lockstep.ready() and lockstep.not_ready() == [1, 2, 3]
    for fid in IDS:
        lockstep.on_pong(fid, S[fid], -1)
    lockstep.start()
    lockstep.tick()
    assert port.states == [(0, b"", [0, 1, 2])]
    step(lockstep, 0, [1, 2])
    assert port.integrated == []
    assert control(lockstep, 3, 0) == ACCEPTED
    assert port.integrated == [(0, [True, True, True])] and port.states[-1] == (1, b"", [0, 1, 2])


def test_a_stranger_token_and_a_vanishing_token_of_an_answering_follower_change_nothing():
    lockstep, port, clock = started()
    lockstep.on_token(2, False)  # a stranger undeclared its copy, or follower 2's link reset
    assert 2 in port.pinged()
    clock.advance(0.1)
    lockstep.on_pong(2, S[2], 0)  # follower 2 answers from its own session: it is there
    clock.advance(5.0)
    lockstep.tick()
    assert lockstep.members[2].status == "live" and not [e for e in lockstep.events if e["event"] == "gone"]
    step(lockstep, 0)
    assert port.integrated[-1] == (0, [True, True, True])
    assert lockstep.degraded_reason() is None


def test_an_answer_from_another_session_is_refused():
    lockstep, port, clock = started()
    assert "not by its own" in lockstep.on_pong(2, "stranger", 0)
    with pytest.raises(MessageRejected, match="sent by session stran"):
        lockstep.check_control(2, 0, "stranger", b"u")


def test_a_killed_follower_is_gone_after_reconnect_s_and_the_others_learn_it_mid_step():
    lockstep, port, clock = started(reconnect_s=0.5)
    step(lockstep, 0, [1, 3])  # 1 and 3 are in; 2 dies before its control
    lockstep.on_token(2, False)
    lockstep.on_unanswered(2, reachable=False)
    clock.advance(0.4)
    lockstep.tick()
    assert lockstep.members[2].status == "live"  # a reset link would be back by now: not yet
    clock.advance(0.2)
    lockstep.tick()
    assert lockstep.members[2].status == "gone" and lockstep.members[2].gone_cause == LEFT
    assert port.integrated[-1] == (0, [True, False, True])  # the step no longer waits for it
    assert port.states[-1] == (1, b"\x05", [0, 2])  # the next step's membership: followers 1 and 3
    assert "follower 2: 1 step(s) between 0 and 0 (left 1)" in lockstep.degraded_reason()


def test_followers_still_working_on_a_step_are_told_its_new_membership():
    lockstep, port, clock = started(reconnect_s=0.5)
    assert control(lockstep, 3, 0) == ACCEPTED  # 1 waits for s_2, which never comes
    lockstep.on_token(2, False)
    clock.advance(0.6)
    lockstep.tick()
    assert port.states[-1] == (0, b"\x05", [0])  # State(0) again, to follower 1 only, without follower 2
    assert port.integrated == []
    step(lockstep, 0, [1])
    assert port.integrated[-1] == (0, [True, False, True])


def test_a_frozen_follower_is_waited_for_until_the_freeze_limit_and_slowness_is_not_punished():
    lockstep, port, clock = started(freeze_limit_s=10.0)
    step(lockstep, 0, [1, 3])
    for _ in range(15):  # 1.5 s of SIGSTOP: pings go unanswered (the queryable is there)
        clock.advance(0.1)
        lockstep.tick()
        lockstep.on_unanswered(2, reachable=True)
    assert lockstep.members[2].status == "live" and port.integrated == []
    assert 2 in port.pinged()
    assert control(lockstep, 2, 0) == ACCEPTED  # thawed
    assert port.integrated == [(0, [True, True, True])] and lockstep.degraded_reason() is None
    (slow,) = [e for e in lockstep.events if e["event"] == "slow_step"]  # the pause, recorded
    assert slow["waited_for"] == [2] and 1.4 < slow["waited_s"] < 1.6 and lockstep.slow_steps["count"] == 1


def test_followers_waiting_on_a_frozen_neighbour_are_not_blamed_for_its_silence():
    lockstep, port, clock = started(freeze_limit_s=2.0, step_timeout_s=2.0)
    for _ in range(25):  # follower 3 is frozen; 1 and 2 wait for its s_3 and answer every ping
        lockstep.on_pong(1, S[1], 0)
        lockstep.on_pong(2, S[2], 0)
        clock.advance(0.1)
    assert lockstep.members[3].gone_cause == SILENT
    assert port.states[-1] == (0, b"\x03", [0, 1])  # 1 and 2 learn that 3 left step 0
    step(lockstep, 0, [1, 2])
    assert port.integrated[-1] == (0, [True, True, False])


def test_a_follower_silent_past_the_freeze_limit_is_gone_and_back_when_it_answers():
    lockstep, port, clock = started(freeze_limit_s=0.5)
    step(lockstep, 0, [1, 3])
    clock.advance(0.6)
    lockstep.tick()
    assert lockstep.members[2].gone_cause == SILENT and port.integrated[-1] == (0, [True, False, True])
    step(lockstep, 1, [1, 3])
    assert control(lockstep, 2, 0) == STALE  # its old control: not used; the plant asks whether it is back
    assert 2 in port.pings[-1][0]
    lockstep.on_pong(2, S[2], 0)
    assert lockstep.members[2].status == "live"
    step(lockstep, 2, [1, 3])  # it takes part from the next step
    assert port.states[-1] == (3, b"", [0, 1, 2])
    assert [e["event"] for e in lockstep.events if e.get("follower") == 2] == ["gone", "back"]
    assert lockstep.absence()["2"]["substituted_steps"] == {SILENT: 3}


def test_the_plants_own_stall_counts_against_nobody():
    lockstep, port, clock = started(freeze_limit_s=0.5, reconnect_s=0.5)
    step(lockstep, 0, [1, 3])
    lockstep.on_token(2, False)  # the lease of a link ran out while the plant did not run
    clock.jump(3.0)  # SIGSTOP of the plant: its watcher did not look for 3 s
    lockstep.tick()
    assert lockstep.members[2].status == "live"
    assert lockstep.clock.stalls and lockstep.events[-1]["event"] == "plant_stalled"
    lockstep.on_token(2, True)
    lockstep.on_pong(2, S[2], 0)
    assert control(lockstep, 2, 0) == ACCEPTED and lockstep.degraded_reason() is None


def test_what_a_reset_link_lost_is_sent_again():
    lockstep, port, clock = started()
    published = len(port.states)
    lockstep.on_token(2, False)  # a TCP reset of follower 2's link: State(0) may be lost on it
    lockstep.on_token(2, True)  # Zenoh re-opened it
    assert port.states[published:] == [(0, b"", [1])]  # State(0) again, to follower 2
    lockstep.on_pong(2, S[2], -1)  # ... which says it still lacks it
    assert port.states[-1] == (0, b"", [1])
    step(lockstep, 0, [1, 3])
    assert control(lockstep, 2, 0) == ACCEPTED
    assert control(lockstep, 2, 0) == REPEATED  # its own repeat after the link came back: ignored, not rejected
    assert lockstep.degraded_reason() is None


def test_an_overdue_step_pings_its_followers_and_a_stuck_one_fails_the_run_naming_it():
    lockstep, port, clock = started(step_timeout_s=2.0, freeze_limit_s=10.0)
    step(lockstep, 0, [1, 3])
    clock.advance(0.3)
    lockstep.tick()
    assert port.pings == [([1], 0), ([2], 0), ([3], 0)]  # only the start-up's: not overdue yet
    clock.advance(0.3)
    lockstep.tick()
    assert port.pings[-1] == ([1, 2, 3], 0)  # everyone of the step: their answers heal lost messages
    with pytest.raises(RunFailed, match=r"step 0: follower\(s\) 2 answer the plant's pings but sent no control"):
        for _ in range(10):
            lockstep.on_pong(2, S[2], 0)  # it answers, but its control never comes: stuck, not slow
            clock.advance(0.2)
    assert 1.9 < clock.t - 100.0 < 2.2


def test_a_replayed_control_is_rejected_and_a_late_one_in_real_time_is_late():
    lockstep, port, clock = started()
    step(lockstep, 0)
    step(lockstep, 1)
    with pytest.raises(MessageRejected, match="replay"):
        control(lockstep, 2, 0, b"another payload for step 0")
    lockstep, port, clock = started(realtime=True, real_time_factor=1.0)
    step(lockstep, 0, [1, 3])
    clock.advance(0.02)
    lockstep.tick()  # step 0's deadline passed: integrated without follower 2
    assert port.integrated[-1] == (0, [True, False, True])
    assert control(lockstep, 2, 0) == STALE and lockstep.realtime.late.tolist() == [0, 1, 0]
    with pytest.raises(MessageRejected, match="replay"):
        control(lockstep, 2, 0, b"the same control replayed with another payload")
    assert lockstep.realtime.late.tolist() == [0, 1, 0]


def test_a_scheduled_kill_and_restart_take_the_follower_out_and_back_at_the_steps_of_the_schedule():
    kill = ScheduledFault(0, "kill", 2, step=1)
    restart = ScheduledFault(1, "restart", 2, step=3)
    lockstep, port, clock = started(faults=[kill, restart], reconnect_s=0.5)
    step(lockstep, 0)
    lockstep.tick()  # step 1: the launcher kills follower 2, which is out of step 1 at once
    assert port.faults == [(0, "start")] and port.states[-1] == (1, b"\x05", [0, 2])
    assert lockstep.members[2].gone_cause == FAULT
    assert lockstep.on_pong(2, S[2], 0) is None and lockstep.members[2].status == "gone"  # an answer on its way
    lockstep.on_token(2, False)  # what the plant itself notices, as a wall-clock fact
    assert [e["how"] for e in lockstep.events if e["event"] == "detected"] == ["its liveliness token vanished"]
    step(lockstep, 1, [1, 3])
    lockstep.tick()
    step(lockstep, 2, [1, 3])
    lockstep.tick()  # step 3: the restart; the step waits for the new process
    assert port.faults[-1] == (1, "start") and port.states[-1][0] == 2
    clock.advance(2.0)  # however long it takes to start
    assert port.states[-1][0] == 2 and 2 in port.pinged()
    lockstep.on_token(2, True)
    assert lockstep.on_pong(2, "session-2-restarted", -1) is None  # a new process: a new session is welcome now
    lockstep.tick()
    assert port.states[-1] == (3, b"", [0, 1, 2])  # back at the step of its schedule
    S[2] = "session-2-restarted"
    try:
        step(lockstep, 3)
    finally:
        S[2] = "session-2"
    assert lockstep.degraded_reason() is None
    assert lockstep.absence()["2"] == {"substituted_steps": {FAULT: 2}, "unexplained_steps": 0,
                                       "unexplained_from_step": None, "unexplained_to_step": None}
    back = next(e for e in lockstep.events if e["event"] == "back")
    assert back["step"] == 3


def test_a_scheduled_freeze_takes_the_follower_out_at_its_step_and_the_thaw_waits_for_it():
    freeze = ScheduledFault(0, "freeze", 2, step=1, end_step=3)
    lockstep, port, clock = started(faults=[freeze], freeze_limit_s=10.0, reconnect_s=0.5)
    step(lockstep, 0)
    lockstep.tick()  # step 1: SIGSTOP of follower 2, out of the step without waiting
    step(lockstep, 1, [1, 3])
    assert lockstep.members[2].gone_cause == FAULT and port.integrated[-1] == (1, [True, False, True])
    lockstep.on_unanswered(2, reachable=True)  # the ping sent with the fault found it silent
    assert [e["how"] for e in lockstep.events if e["event"] == "detected"] == ["a ping went unanswered"]
    lockstep.tick()
    step(lockstep, 2, [1, 3])
    lockstep.tick()  # step 3: SIGCONT; the step waits until it answers
    assert port.faults == [(0, "start"), (0, "end")] and port.states[-1][0] == 2
    clock.advance(0.3)
    assert lockstep.on_pong(2, S[2], 0) is None
    lockstep.tick()
    assert port.states[-1] == (3, b"", [0, 1, 2])
    step(lockstep, 3)
    assert lockstep.degraded_reason() is None and lockstep.absence()["2"]["substituted_steps"] == {FAULT: 2}


def test_a_follower_not_back_within_the_rejoin_timeout_is_waited_for_no_longer_and_degrades_the_run():
    freeze = ScheduledFault(0, "freeze", 2, step=1, end_step=2)
    lockstep, port, clock = started(faults=[freeze], rejoin_timeout_s=1.0)
    step(lockstep, 0)
    lockstep.tick()
    step(lockstep, 1, [1, 3])
    lockstep.tick()  # step 2: SIGCONT, and no answer
    clock.advance(1.1)
    assert port.states[-1] == (2, b"\x05", [0, 2])
    assert [e["follower"] for e in lockstep.events if e["event"] == "not_back"] == [2]
    step(lockstep, 2, [1, 3])
    assert "follower 2: 1 step(s) between 2 and 2" in lockstep.degraded_reason()


def test_an_absence_after_the_fault_is_over_is_not_explained_by_it():
    freeze = ScheduledFault(0, "freeze", 2, step=1, end_step=2)
    lockstep, port, clock = started(faults=[freeze], freeze_limit_s=0.5)
    step(lockstep, 0)
    lockstep.tick()  # frozen: out
    step(lockstep, 1, [1, 3])
    lockstep.tick()  # step 2: SIGCONT
    assert port.faults == [(0, "start"), (0, "end")]
    lockstep.on_pong(2, S[2], 1)
    lockstep.tick()
    step(lockstep, 2)  # its first control since the thaw: the fault is over
    step(lockstep, 3, [1, 3])
    clock.advance(0.6)
    lockstep.tick()  # frozen again, by nobody's schedule
    assert "follower 2: 1 step(s) between 3 and 3" in lockstep.degraded_reason()


def test_on_loss_fail_ends_the_run_at_the_first_unexplained_substitution():
    lockstep, port, clock = started(on_loss="fail", reconnect_s=0.5)
    lockstep.on_token(3, False)
    step(lockstep, 0, [1, 2])
    with pytest.raises(RunFailed, match="follower 3 is gone"):
        clock.advance(0.6)


def test_a_step_nobody_takes_part_in_integrates_at_once_without_recursion():
    lockstep, port, clock = started(steps=5000, reconnect_s=0.5)
    for fid in IDS:
        lockstep.on_token(fid, False)
    clock.advance(0.6)
    lockstep.tick()
    assert lockstep.finished and lockstep.steps_done == 5000
    assert lockstep.absence()["1"]["substituted_steps"] == {LEFT: 5000}


def test_start_up_waits_for_a_follower_whose_token_blinked():
    lockstep, port, clock = make(reconnect_s=0.5)
    for fid in IDS:
        lockstep.on_token(fid, True)
        lockstep.on_pong(fid, S[fid], -1)
    lockstep.on_token(2, False)  # under load, a lease ran out before step 0
    clock.advance(0.6)
    lockstep.startup_tick()
    assert not lockstep.ready() and lockstep.not_ready() == [2]  # joining again, not a failure
    lockstep.on_token(2, True)
    lockstep.on_pong(2, S[2], -1)
    assert lockstep.ready()


def test_a_follower_gone_between_steps_misses_the_next_one_so_its_replacement_is_never_silent():
    """Review of issue 16: a follower whose control was in, then died and was replaced by a new
    process before the next step began, came back with no step substituted: "completed", exit 0,
    with a controller started afresh. Now it always misses a step, counted, in which its
    neighbours see it absent (and so take its new session)."""
    paced = Limits(dt_s=0.01, steps=100, reconnect_s=0.5, real_time_factor=0.01)  # a step a second
    clock, port = Clock(), Port()
    lockstep = Lockstep(IDS, paced, port, clock=clock, wall=clock)
    clock.lockstep = lockstep
    for fid in IDS:
        lockstep.on_token(fid, True)
        lockstep.on_pong(fid, S[fid], -1)
    lockstep.start()
    lockstep.tick()
    step(lockstep, 0)  # step 1 waits for its pacing
    lockstep.on_token(2, False)  # follower 2 dies between the steps ...
    clock.advance(0.6)
    assert lockstep.members[2].status == "gone" and not lockstep.awaiting
    lockstep.on_token(2, True)
    assert lockstep.on_pong(2, "a new process", -1) is None  # ... and is replaced at once
    clock.advance(0.5)
    assert port.states[-1] == (1, b"\x05", [0, 2])  # but it is out of the step that had not begun
    step(lockstep, 1, [1, 3])
    clock.advance(1.05)
    assert port.states[-1] == (2, b"", [0, 1, 2])  # and back from the step after
    assert "follower 2: 1 step(s) between 1 and 1 (left 1)" in lockstep.degraded_reason()


def test_a_gone_follower_is_asked_whether_it_is_back_every_second_whatever_the_steps_do():
    lockstep, port, clock = started(reconnect_s=0.5)
    lockstep.on_token(2, False)
    step(lockstep, 0, [1, 3])
    clock.advance(0.6)
    assert lockstep.members[2].status == "gone"
    lockstep.on_token(2, True)  # its process came back; its first answer is lost
    pinged = len([ids for ids, _ in port.pings if 2 in ids])
    for k in range(1, 40):  # steps go fast, none is overdue
        step(lockstep, k, [1, 3])
        clock.advance(0.05)
        lockstep.tick()
    assert len([ids for ids, _ in port.pings if 2 in ids]) >= pinged + 1
    lockstep.on_pong(2, S[2], 0)
    assert lockstep.members[2].status == "live"


def test_an_overdue_step_pings_one_follower_per_process_and_its_answer_speaks_for_all_it_flies():
    """Issue 19: 1,000 followers in ten processes - an overdue step pinged all 1,000 every 125 ms
    (a storm that kept the step from ending). Followers 1 and 2 share a process (a session) here."""
    clock, port = Clock(), Port()
    lockstep = Lockstep(IDS, Limits(dt_s=0.01, steps=100, step_timeout_s=60.0), port, clock=clock, wall=clock)
    clock.lockstep = lockstep
    sessions = {1: "process-a", 2: "process-a", 3: "process-b"}
    for fid in IDS:
        lockstep.on_token(fid, True)
        lockstep.on_pong(fid, sessions[fid], -1)
    lockstep.start()
    lockstep.tick()
    port.pings.clear()
    for _ in range(8):  # eight seconds of silence, answered by one follower of each process each round
        clock.advance(1.0)
        for ids, _ in port.pings:
            assert len([fid for fid in ids if sessions[fid] == "process-a"]) <= 1, port.pings
            for fid in ids:
                lockstep.on_pong(fid, sessions[fid], 0)
        assert port.pings, "an overdue step asks"
        port.pings.clear()
    clock.advance(3.0)  # beyond the freeze limit (10 s) since step 0: answered, so nobody is gone
    assert all(m.status == "live" for m in lockstep.by_index), [(m.id, m.status) for m in lockstep.by_index]
    assert lockstep.check_control(2, 0, "process-a", b"u2@0") == ACCEPTED  # the step goes on


def test_in_real_time_a_scheduled_freeze_shows_as_missed_deadlines_not_as_a_take_out():
    freeze = ScheduledFault(0, "freeze", 2, step=1, end_step=3)
    lockstep, port, clock = started(faults=[freeze], realtime=True, real_time_factor=1.0)
    step(lockstep, 0)
    clock.advance(0.011)
    lockstep.tick()  # step 1 begins at its pace, with the fault carried out first
    assert port.faults == [(0, "start")] and lockstep.members[2].status == "live"
    assert port.states[-1] == (1, b"", [0, 1, 2])  # still in the step: no barrier, its deadline decides


def test_a_fault_nobody_carried_out_is_recorded_so_and_fails_the_run():
    lockstep, port, clock = started(faults=[ScheduledFault(0, "kill", 2, step=1)])

    def nobody(number, phase):
        raise RunFailed(f"fault {number} ({phase}) was not carried out")

    port.execute_fault = nobody
    step(lockstep, 0)
    with pytest.raises(RunFailed, match="not carried out"):
        lockstep.tick()
    (fault,) = [e for e in lockstep.events if e["event"] == "fault"]
    assert fault["step"] == 1 and fault["executed_wall_time"] is None  # the summary's record says so
