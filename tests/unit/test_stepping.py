"""An agent process's step protocol (agents.stepping) driven by hand-made events: what it puts,
and when. (The integration tests run it over real Zenoh sessions.)"""

from __future__ import annotations

import pytest

from sff.agents.config import follower_config, run_settings
from sff.agents.core import AgentCore
from sff.agents.stepping import NEIGHBOURS, STATES, PlantGone, Stepping
from sff.bus.messages import Control, MessageRejected, Sliding, State, Stop
from sff.bus.rejections import Rejections, Senders
from sff.scenarios.spec.loader import load_scenario
from sff.scenarios.spec.model import resolved_data

PLANT = "plant-session"


class Clock:
    def __init__(self) -> None:
        self.t = 50.0
        self.stepping: Stepping | None = None

    def __call__(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        """Time passes with the watcher looking every 50 ms (a longer gap is a stall of our own)."""
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = min(end, self.t + 0.05)
            self.stepping.tick()


class Port:
    def __init__(self) -> None:
        self.sliding: list[bytes] = []
        self.controls: list[bytes] = []
        self.checkpoints: list[bytes] = []
        self.plant_pings = 0

    def put_sliding(self, fid, payload):
        self.sliding.append(payload)

    def put_slidings(self, slidings):
        self.sliding += [payload for _, payload in slidings]

    def put_control(self, fid, payload):
        self.controls.append(payload)

    def put_controls(self, controls):
        self.controls += [payload for _, payload in controls]

    def put_checkpoint(self, fid, payload):
        self.checkpoints.append(payload)

    def ping_plant(self):
        self.plant_pings += 1

    def wake(self):
        pass


@pytest.fixture
def agent():
    """Follower 1 of the paper's example (neighbours 2 and 3), live, its neighbours' tokens seen."""
    data = resolved_data(load_scenario("paper", []))
    settings = run_settings(data)
    cores = {1: AgentCore(follower_config(data, 1), settings)}
    senders = Senders()
    senders.learn("plant", PLANT)
    clock, port = Clock(), Port()
    stepping = Stepping(cores, settings, port, "follower 1", senders, Rejections(), clock=clock)
    clock.stepping = stepping
    stepping.live = True
    return stepping, port, clock


def state(k: int, present: bytes = b"") -> tuple[State, bytes]:
    msg = State(k, k * 0.01, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), present)
    return msg, msg.encode()


def give_state(stepping: Stepping, k: int, present: bytes = b"") -> None:
    msg, payload = state(k, present)
    stepping.on_state(1, msg, payload, PLANT)
    stepping.progress()


def give_sliding(stepping: Stepping, j: int, k: int) -> None:
    stepping.on_sliding(j, Sliding(j, k, k * 0.01, k, (0.1, 0.0, 0.0)), f"agent-{j}", True, 0.0)
    stepping.progress()


def tokens(stepping: Stepping) -> None:
    for j in (2, 3):
        stepping.on_token(j, True)


def through_step_0(stepping: Stepping) -> None:
    """Neighbours 2 and 3 seen, the state of step 0 and both neighbours' s_j of step 0 in hand."""
    tokens(stepping)
    give_state(stepping, 0)
    give_sliding(stepping, 2, 0)
    give_sliding(stepping, 3, 0)


def test_the_first_sliding_put_waits_until_every_neighbour_has_been_seen_live(agent):
    stepping, port, _ = agent
    give_state(stepping, 0)
    assert port.sliding == []  # 2 and 3 might not have told us of their subscriptions yet
    stepping.on_token(2, True)
    stepping.progress()
    assert port.sliding == []
    stepping.on_token(3, True)  # the last neighbour's token: its subscription to sliding/1 came before it
    stepping.progress()
    (payload,) = port.sliding
    assert Sliding.decode(payload).step == 0


def test_a_step_completes_on_the_last_neighbour_message(agent):
    stepping, port, _ = agent
    tokens(stepping)
    give_state(stepping, 0)
    give_sliding(stepping, 2, 0)
    assert port.controls == []  # neighbour 3 still missing
    give_sliding(stepping, 3, 0)
    assert len(port.controls) == 1 and stepping.step == 1 and stepping.phase is STATES
    give_state(stepping, 1)  # later steps do not wait for tokens again
    assert len(port.sliding) == 2


def test_a_neighbour_that_reappears_gets_the_latest_sliding_again_and_a_repeat_is_not_a_rejection(agent):
    stepping, port, _ = agent
    tokens(stepping)
    give_state(stepping, 0)
    give_sliding(stepping, 2, 0)
    (first,) = port.sliding
    stepping.on_token(3, False)  # follower 3's link reset: our s_1(0) may not have reached it
    stepping.on_token(3, True)
    assert port.sliding == [first, first]  # put again, same sequence number
    give_sliding(stepping, 2, 0)  # follower 2 did the same for someone else: we have it already
    assert stepping.rejections.total == 0
    give_sliding(stepping, 3, 0)
    assert len(port.controls) == 1


def test_a_vanished_neighbour_token_does_not_take_it_out_of_the_step_only_the_plant_does(agent):
    stepping, port, clock = agent
    tokens(stepping)
    give_state(stepping, 0)
    give_sliding(stepping, 2, 0)
    stepping.on_token(3, False)  # a hint only: every agent must use the same neighbours in a step
    stepping.progress()
    clock.advance(2.0)
    assert port.controls == [] and stepping.phase is NEIGHBOURS  # still waiting for s_3(0)
    msg, payload = state(0, present=bytes([0b011]))  # the plant: follower 3 left step 0
    stepping.on_state(1, msg, payload, PLANT)
    stepping.progress()
    assert len(port.controls) == 1 and stepping.rejections.total == 0


def test_an_identical_state_is_ignored_and_a_different_one_for_the_same_step_is_rejected(agent):
    stepping, port, _ = agent
    tokens(stepping)
    give_state(stepping, 0)
    give_state(stepping, 0)  # the plant healed a link
    assert stepping.rejections.total == 0 and len(port.sliding) == 1
    other = State(0, 0.0, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0))
    with pytest.raises(MessageRejected, match="a second, different state"):
        stepping.on_state(1, other, other.encode(), PLANT)
    with pytest.raises(MessageRejected, match="sent by session"):
        stepping.on_state(1, *state(0), "a stranger")


def test_a_ping_puts_again_what_was_sent_for_the_plants_step(agent):
    stepping, port, _ = agent
    through_step_0(stepping)
    assert stepping.on_ping(1, 0) == 0  # it holds the states up to step 0
    assert port.sliding[-1] == port.sliding[0] and port.controls[-1] == port.controls[0]
    assert Control.decode(port.controls[-1]).step == 0
    assert stepping.on_ping(1, 1) == 0 and len(port.controls) == 2  # nothing of step 1 was sent yet


def test_a_slow_plant_is_waited_for_and_a_vanished_one_ends_the_process_after_its_grace(agent):
    stepping, port, clock = agent
    through_step_0(stepping)
    for _ in range(8):  # 9.6 s without State(1): the plant waits for a frozen follower; it answers our pings
        clock.advance(1.2)
        stepping.on_plant_answer(PLANT)
    assert port.plant_pings >= 5
    stepping.on_plant_answer("a stranger")  # a stranger's answer says nothing of the plant
    stepping.on_token(None, False)  # the plant's token vanished ...
    stepping.on_plant_unanswered(reachable=False)  # ... and its queryable is nowhere
    with pytest.raises(PlantGone, match="the plant left the run"):
        clock.advance(2.5)  # degraded.plant_grace_s = 2


def test_a_silent_plant_ends_the_process_after_its_lease_and_grace(agent):
    stepping, port, clock = agent
    tokens(stepping)
    give_state(stepping, 0)
    with pytest.raises(PlantGone, match="answered nothing for 12"):
        clock.advance(12.5)  # frozen for longer than its lease (10 s) plus the grace (2 s)


def test_our_own_stall_counts_against_nobody(agent):
    stepping, port, clock = agent
    tokens(stepping)
    give_state(stepping, 0)
    clock.t += 30.0  # this process did not run for 30 s
    assert stepping.tick() is False
    clock.advance(0.5)


def test_the_plants_departure_after_the_last_step_ends_the_run_as_completed(agent):
    stepping, port, clock = agent
    stepping.step = stepping.settings.steps
    stepping.on_token(None, False)
    assert stepping.tick() is True and stepping.stopped == Stop(stepping.settings.steps, "completed")


def test_a_replayed_ping_or_state_does_not_keep_a_dead_plant_alive(agent):
    """Review of issue 16: a recorded signed Ping replayed to report/I reset the agent's plant timers."""
    stepping, port, clock = agent
    through_step_0(stepping)
    msg, payload = state(0)
    with pytest.raises(PlantGone, match="answered nothing"):
        for _ in range(130):  # 13 s: past the lease (10 s) and the grace (2 s)
            stepping.on_ping(1, 0)  # a stranger's replay of a recorded Ping
            stepping.on_state(1, msg, payload, PLANT)  # and of the last State (a repeat: ignored)
            clock.advance(0.1)


def test_a_state_again_may_narrow_the_steps_membership_but_never_widen_it(agent):
    stepping, port, _ = agent
    tokens(stepping)
    give_state(stepping, 0, present=bytes([0b011]))  # follower 3 is out of step 0
    give_sliding(stepping, 2, 0)
    assert len(port.controls) == 1  # nobody else to wait for
    give_state(stepping, 1, present=bytes([0b011]))
    wider, payload = state(1)  # a replay of a State(1) with everyone in it
    with pytest.raises(MessageRejected, match="not within the one held"):
        stepping.on_state(1, wider, payload, PLANT)


def test_an_s_j_this_process_has_no_use_for_is_ignored_and_only_a_strangers_id_is_a_rejection(agent):
    """Issue 17: ten followers per process counted 9,000 rejections each in a clean ring30 run - the
    s_j of followers that share a link with the process but are nobody's neighbour here."""
    stepping, port, _ = agent
    stepping._followers.add(7)  # a follower of the run that is not follower 1's neighbour
    stepping.on_sliding(7, Sliding(7, 0, 0.0, 0, (0.1, 0.0, 0.0)), "agent-7", True, 0.0)
    assert stepping.rejections.total == 0
    with pytest.raises(MessageRejected, match="sender 8 is no follower of this run"):
        stepping.on_sliding(8, Sliding(8, 0, 0.0, 0, (0.1, 0.0, 0.0)), "stranger", True, 0.0)
    with pytest.raises(MessageRejected, match="sender 2 on sliding/3"):
        stepping.on_sliding(3, Sliding(2, 0, 0.0, 0, (0.1, 0.0, 0.0)), "agent-3", True, 0.0)


def test_before_step_0_a_quiet_plant_is_waited_for_until_the_start_up_timeout(agent):
    """A 1,000-follower run on a busy machine failed at start-up: its first agents gave up on a
    plant still waiting for the rest of the swarm ("answered nothing for 12 s at step None")."""
    stepping, port, clock = agent
    tokens(stepping)
    limit_s = max(stepping.plant_silence_s, stepping.settings.startup_timeout_s)
    assert limit_s > stepping.plant_silence_s  # the start-up timeout is the longer wait
    clock.advance(stepping.plant_silence_s + 1.0)
    assert stepping.tick() is False  # past a lease and a grace: still waiting for step 0
    with pytest.raises(PlantGone, match="before step 0"):
        clock.advance(limit_s)
