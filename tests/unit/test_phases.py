"""Two phases or three (bus.phases.step_phases, docs/PROTOCOL.md "The step cycle"): the decision
from the scenario, and three agents' step protocols (agents.stepping) on an in-memory bus, two- and
three-phase agents mixed, against the all-three-phase exchange: the same controls, bit for bit."""

from __future__ import annotations

import dataclasses
from collections import deque

import pytest

from sff.agents.config import follower_config, run_settings
from sff.agents.core import AgentCore
from sff.agents.stepping import Stepping
from sff.bus.messages import HELD_PREFIX, Batch, Control, Sliding, State
from sff.bus.network import delay_floor_s
from sff.bus.phases import MAX_HOLD_STEPS, sliding_hold_steps, step_phases
from sff.bus.rejections import Rejections, Senders
from sff.scenarios.spec.loader import load_scenario
from sff.scenarios.spec.model import resolved_data


def phases(name: str, *sets: str) -> tuple[int, str]:
    return step_phases(resolved_data(load_scenario(name, list(sets))))


def default_delay(delay: str) -> str:
    return f"network.default.delay={delay}"


@pytest.mark.parametrize("name, sets, expected, why", [
    ("paper-delay", [], 2, "at least 0.7 s"),  # (51): 1 - 0.3 sin(0.1 t) the least, on links 2 <-> 3
    ("paper-delay", ["sim.phases=three"], 3, 'sim.phases = "three"'),
    ("paper-delay", ["network.delay_scale=0.0"], 3, "as short as 0 s"),
    ("paper-delay", ["network.delay_scale=0.5"], 2, "at least 0.35 s"),
    ("paper-delay", ['network.link.4.delay={kind="uniform",low_s=0.0,high_s=2.0}'], 3, "link 2 -> 3"),
    ("paper-delay", ["sim.realtime=true", "sim.real_time_factor=1.0"], 3, "real time"),
    ("paper-delay", ['faults=[{kind="kill",at_s=1.0,follower=2}]'], 3, "faults"),
    ("paper", [], 3, "as short as 0 s"),
    ("paper", [default_delay('{kind="constant",value_s=0.05}')], 2, "at least 0.05 s"),
    ("paper", [default_delay('{kind="constant",value_s=0.004}')], 2, "at least 0.004 s"),  # rounded up to a step
    ("paper", [default_delay('{kind="constant",value_s=0.0}')], 3, "as short as 0 s"),
    ("paper", [default_delay('{kind="uniform",low_s=0.01,high_s=0.05}')], 2, "at least 0.01 s"),
    ("paper", [default_delay('{kind="uniform",low_s=0.0,high_s=0.05}')], 3, "as short as 0 s"),
    ("paper", [default_delay('{kind="normal",mean_s=1.0,std_s=0.1}')], 3, "as short as 0 s"),
    ("paper", [default_delay('{kind="lognormal",mu=0.0,sigma=0.1}')], 3, "as short as 0 s"),
    ("paper", [default_delay('{kind="trace",times_s=[0.0,5.0],delays_s=[0.3,0.02]}')], 2, "at least 0.02 s"),
    ("paper", [default_delay('{kind="trace",times_s=[0.0,5.0],delays_s=[0.3,0.0]}')], 3, "as short as 0 s"),
    ("paper", [default_delay('{kind="constant",value_s=0.05}'),
               'network.default.loss={kind="bernoulli",p=0.5}', "network.default.duplicate_p=0.5"], 2, "0.05 s"),
    ("paper", [default_delay('{kind="constant",value_s=0.05}'), "sim.control_period_s=0.1"], 2, "period is 0.1 s"),
    ("ring10", [default_delay('{kind="sinusoid",c_s=0.5,amplitude_s=0.5,omega_rad_s=1.0}')], 3, "as short as 0 s"),
    ("ring10", [default_delay('{kind="sinusoid",c_s=0.5,amplitude_s=0.4,omega_rad_s=1.0}')], 2, "at least 0.1 s"),
])
def test_two_phases_exactly_where_no_delay_can_fall_to_zero(name, sets, expected, why):
    count, reason = phases(name, *sets)
    assert count == expected and why in reason, reason


def test_delay_floors_of_every_kind():
    assert delay_floor_s({"kind": "none"}) == 0.0
    assert delay_floor_s({"kind": "constant", "value_s": 0.2}) == 0.2
    assert delay_floor_s({"kind": "sinusoid", "c_s": 1.5, "amplitude_s": -0.2, "omega_rad_s": 0.1}) == pytest.approx(1.3)
    assert delay_floor_s({"kind": "uniform", "low_s": 0.1, "high_s": 0.3}) == 0.1
    assert delay_floor_s({"kind": "trace", "times_s": [0.0, 1.0, 2.0], "delays_s": [0.5, 0.25, 0.75]}) == 0.25
    for unbounded in ({"kind": "normal", "mean_s": 5.0, "std_s": 0.1}, {"kind": "lognormal", "mu": 3.0, "sigma": 0.1},
                      {"kind": "some-future-kind"}):
        assert delay_floor_s(unbounded) == 0.0


# -- three agents on an in-memory bus ---------------------------------------------------------
class Bus:
    """The plant and the links between three agents: what each puts is queued and handed over in
    order; ``late_sliding``: every s_j comes after the plant's States of the next step if those are
    on their way, else once nothing else is (the graph topology allows it: s_j goes agent to
    agent, the State plant to agent). The plant integrates once the handler that put a step's
    last control has returned: what that handler put after it travels ahead of the States."""

    def __init__(self, data: dict, phases_of: dict[int, int], late_sliding: bool, holding: bool = False) -> None:
        base = run_settings(data)
        self.phases_of = phases_of
        self.holding = holding  # the two-phase agents hold their s_i where the run does, for two-phase neighbours
        self.ids = list(base.follower_ids)
        self.steps = base.steps
        self.late_sliding = late_sliding
        self.queue: deque = deque()
        self.held: list = []  # slidings held back behind the next States
        self.controls: dict[int, dict[int, bytes]] = {fid: {} for fid in self.ids}
        self.agents: dict[int, Stepping] = {}
        for fid in self.ids:
            settings = dataclasses.replace(base, phases=phases_of[fid])
            core = AgentCore(follower_config(data, fid), settings)
            senders = Senders()
            senders.learn("plant", "plant")
            stepping = Stepping({fid: core}, settings, Port(self, fid), f"follower {fid}", senders, Rejections())
            stepping.live = True
            self.agents[fid] = stepping
        for stepping in self.agents.values():
            for j in stepping.watchers:
                stepping.on_token(j, True)
        self.handling = ""  # the kind of the message being handed over
        self.integrated: int | None = None  # the step whose controls are all in, its States not yet out
        self.puts: dict[int, list[tuple[str, int]]] = {fid: [] for fid in self.ids}  # each agent's, in order
        self.triggers: dict[int, dict[int, str]] = {fid: {} for fid in self.ids}  # what each control came on

    def publish_states(self, k: int) -> None:
        for fid in self.ids:
            msg = State(k, k * 0.01, (1.0 + fid, 2.0, 3.0 - k * 1e-3), (0.1, 0.2 * fid, 0.3), b"")
            self.queue.append(("state", fid, msg, msg.encode()))
        self.queue.extend(self.held)
        self.held = []

    def run(self) -> None:
        self.publish_states(0)
        while self.queue or self.held:
            if not self.queue:
                self.queue.extend(self.held)
                self.held = []
            what, fid, msg, payload = self.queue.popleft()
            stepping = self.agents[fid]
            if what == "state":
                stepping.on_state(fid, msg, payload, "plant")
            else:
                stepping.on_sliding(msg.sender, msg, f"agent-{msg.sender}", True, 0.0)
            self.handling = what
            stepping.progress()
            if self.integrated is not None:
                self.publish_states(self.integrated + 1)
                self.integrated = None
        assert all(len(c) == self.steps for c in self.controls.values()), {f: len(c) for f, c in self.controls.items()}
        for stepping in self.agents.values():
            assert stepping.rejections.total == 0

    def control(self, fid: int, payload: bytes) -> None:
        k = Control.decode(payload).step
        self.puts[fid].append(("control", k))
        assert k not in self.controls[fid]
        self.controls[fid][k] = payload
        self.triggers[fid][k] = self.handling
        if all(k in c for c in self.controls.values()) and k + 1 < self.steps:
            self.integrated = k

    def sliding(self, fid: int, payload: bytes) -> None:
        if payload[:2] == HELD_PREFIX:  # held Slidings: several steps' in one put
            messages = [Sliding.decode(m) for m in Batch.decode(payload).messages]
            self.puts[fid].append(("held", tuple(m.step for m in messages)))
        else:
            messages = [Sliding.decode(payload)]
            self.puts[fid].append(("sliding", messages[0].step))
        for j, stepping in self.agents.items():
            if fid in stepping.watchers:
                for msg in messages:
                    (self.held if self.late_sliding else self.queue).append(("sliding", j, msg, msg.encode()))

    def holds(self, fid: int) -> bool:
        return self.holding and all(self.phases_of[j] == 2 for j in self.agents[fid].watchers)


class Port:
    def __init__(self, bus: Bus, fid: int) -> None:
        self.bus, self.fid = bus, fid

    def put_sliding(self, fid, payload):
        self.bus.sliding(fid, payload)

    def put_slidings(self, slidings):  # one follower per process here: each s_i on its own
        for fid, payload in slidings:
            self.put_sliding(fid, payload)

    def holds(self, fid):
        return self.bus.holds(fid)

    def put_control(self, fid, payload):
        self.bus.control(fid, payload)

    def put_controls(self, controls):
        for fid, payload in controls:
            self.bus.control(fid, payload)

    def put_checkpoint(self, fid, payload):
        pass

    def ping_plant(self):
        pass

    def wake(self):
        pass


@pytest.mark.parametrize("late_sliding", [False, True])
@pytest.mark.parametrize("phases_of", [{1: 2, 2: 2, 3: 2}, {1: 2, 2: 3, 3: 2}], ids=["two", "mixed"])
def test_two_phase_agents_send_the_three_phase_controls_beside_a_three_phase_one_too(phases_of, late_sliding):
    """Every agent in two phases, or followers 1 and 3 in two and follower 2 in three (a foreign
    agent's protocol): nobody waits for anything the others send only later, an s_j(k - 1) that
    comes after State(k) is waited for, and every control equals the one of the all-three-phase
    exchange (the links, the law and (16) saw the same messages)."""
    # A delay of one step: s_j(k - 1) is in use at step k, so an agent that did not await it would differ.
    data = resolved_data(load_scenario("paper", ["sim.duration_s=0.3", default_delay('{kind="constant",value_s=0.01}')]))
    assert step_phases(data)[0] == 2
    three = Bus(data, {1: 3, 2: 3, 3: 3}, late_sliding)
    three.run()
    mixed = Bus(data, phases_of, late_sliding)
    mixed.run()
    assert mixed.controls == three.controls
    two = [fid for fid, count in phases_of.items() if count == 2]
    for fid in two:  # the links took in every message, the last step's included
        for link in mixed.agents[fid].cores[fid].links.values():
            assert len(link.received_send_steps) == mixed.steps
    last = mixed.steps - 1  # which keeps three phases
    if not late_sliding:  # two phases: u_i(k) on State(k) (s_j(k - 1) came before it); three: on the last s_j(k)
        assert {mixed.triggers[fid][k] for fid in two for k in range(last)} == {"state"}
    elif 3 not in phases_of.values():  # s_j(k - 1) after State(k): awaited
        assert {mixed.triggers[fid][k] for fid in two for k in range(1, last)} == {"sliding"}
    assert {mixed.triggers[fid][last] for fid in two} == {"sliding"}
    for fid in two:  # u_i(k) first (the plant's next State waits for it), s_i(k) right after; the last step in three phases
        assert mixed.puts[fid] == [(kind, k) for k in range(last) for kind in ("control", "sliding")] + \
            [("sliding", last), ("control", last)]
    assert set(three.triggers[1].values()) == {"sliding"}


@pytest.mark.parametrize("name, sets, expected", [
    ("paper-delay", [], MAX_HOLD_STEPS),  # 0.7 s: 70 periods, held for ten
    ("paper-delay", ["bus.batch_sliding=false"], 1),
    ("paper-delay", ["sim.phases=three"], 1),
    ("paper-delay", ["network.delay_scale=0.05"], 3),  # 0.035 s: three whole periods
    ("paper", [default_delay('{kind="constant",value_s=0.03}')], 3),  # exactly three periods: s_j(k) used at k + 3
    ("paper", [default_delay('{kind="constant",value_s=0.029}')], 2),  # rounded up to three steps, held for two
    ("paper", [default_delay('{kind="constant",value_s=0.015}')], 1),
    ("paper", [default_delay('{kind="constant",value_s=0.05}'), "sim.control_period_s=0.02"], 2),
    ("paper", [], 1),
])
def test_slidings_are_held_for_as_many_whole_periods_as_every_link_delays_them(name, sets, expected):
    assert sliding_hold_steps(resolved_data(load_scenario(name, sets))) == expected


@pytest.mark.parametrize("late_sliding", [False, True])
def test_held_slidings_give_the_three_phase_controls_and_a_boundary_waits_for_its_batch(late_sliding):
    """Delays of five periods: each two-phase agent holds five steps' s_i and puts them in one Batch
    after u_i of the last; only the step after a Batch waits for the neighbours' (and the last, in
    three phases); every control is the all-three-phase exchange's."""
    data = resolved_data(load_scenario("paper", ["sim.duration_s=0.3", default_delay('{kind="constant",value_s=0.05}')]))
    hold = sliding_hold_steps(data)
    assert hold == 5
    three = Bus(data, {1: 3, 2: 3, 3: 3}, late_sliding)
    three.run()
    held = Bus(data, {1: 2, 2: 2, 3: 2}, late_sliding, holding=True)
    held.run()
    assert held.controls == three.controls
    last = held.steps - 1
    expected = [("control", 0), ("sliding", 0)]  # the first step holds nothing back
    for k in range(1, last):
        expected.append(("control", k))
        if (k + 1) % hold == 0:
            expected.append(("held", tuple(range(max(1, k + 1 - hold), k + 1))))
    expected += [("held", tuple(range(last - last % hold, last + 1))), ("control", last)]
    for fid in held.ids:
        assert held.puts[fid] == expected
        for link in held.agents[fid].cores[fid].links.values():  # every message through its link
            assert len(link.received_send_steps) == held.steps
    if late_sliding:  # the Batch comes after the State of the step after it: that step waits for it, no other
        for fid in held.ids:
            assert {k for k in range(1, last) if held.triggers[fid][k] == "sliding"} == set(range(hold, last, hold))
    # A three-phase neighbour (a foreign agent's protocol) takes no Batches: nobody holds for it.
    mixed = Bus(data, {1: 2, 2: 3, 3: 2}, late_sliding, holding=True)
    mixed.run()
    assert mixed.controls == three.controls and not any(kind == "held" for kind, _ in mixed.puts[1])


def test_an_agent_back_on_the_first_step_of_a_block_puts_its_s_i_there_and_nobody_waits_for_its_last():
    """Delays of five periods (s_i held for five steps). Follower 2 misses State(4), the last step of a
    block, and is back at step 5, where its neighbours - who saw it in step 4 - await its s_2(4) or a
    later one: it puts s_2(5) right after u_2(5), holding nothing, and every agent goes on to step 6."""
    data = resolved_data(load_scenario("paper", ["sim.duration_s=0.3", default_delay('{kind="constant",value_s=0.05}')]))
    hold = sliding_hold_steps(data)
    bus = Bus(data, {1: 2, 2: 2, 3: 2}, late_sliding=False, holding=True)

    def state(fid: int, k: int) -> None:
        msg = State(k, k * 0.01, (1.0 + fid, 2.0, 3.0), (0.1, 0.2, 0.3), b"")
        bus.agents[fid].on_state(fid, msg, msg.encode(), "plant")
        bus.agents[fid].progress()

    def deliver() -> None:
        while bus.queue:
            _, j, msg, _ = bus.queue.popleft()
            bus.agents[j].on_sliding(msg.sender, msg, f"agent-{msg.sender}", True, 0.0)
            bus.agents[j].progress()

    for k in range(hold - 1):
        for fid in bus.ids:
            state(fid, k)
        deliver()
    for fid in (1, 3):  # State(4) never reaches follower 2
        state(fid, hold - 1)
    deliver()
    for fid in bus.ids:
        state(fid, hold)
    deliver()
    assert bus.puts[2][-2:] == [("control", hold), ("sliding", hold)]
    assert [bus.agents[fid].step for fid in bus.ids] == [hold + 1] * 3
