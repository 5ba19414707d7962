"""An agent process's side of the step protocol, with no transport: the phases of a step, what is
sent again and when, and whether the plant is still there.

The agent process (``agents.process``) decodes what arrives and hands it here - states, the
neighbours' sliding variables, liveliness hints, the plant's pings and Stop - with the watcher's
looks (``tick``); this module computes with the followers' cores (``agents.core``) and has the
process put what they produce through a ``Port``. Unit tests drive it with event sequences
(tests/unit/test_stepping.py). Step k as the process sees it:

1. STATES: the state (k, t_k, q_i, v_i, the step's membership) of each hosted follower; before
   step 0 also every neighbour's liveliness token (its subscriptions came before it on the same
   link, so s_i(0) reaches it);
2. each s_i(k) (13), put once for all neighbours (the sequence number is the step);
3. NEIGHBOURS: s_j(k) from every neighbour that takes part in step k - the plant's word, from the
   state's membership, which the plant sends again mid-step when a follower leaves the step;
4. each u_i(k), the weight law (16) over the step, now and then W_i as a checkpoint.

In a two-phase run (``RunSettings.phases == 2``: every link delays s_j by at least a step,
``agents.config.step_phases``) the step is STATES, then NEIGHBOURS for the s_j(k - 1) of every
neighbour that took part in step k - 1 and takes part in step k - which came with their controls
of step k - 1, before the plant put State(k), so nearly always before this process wakes - then
each s_i(k) computed before its u_i(k) and put right after it: one wake a step (the s_j wait in
Zenoh's channel for the State: ``agents.process``). The run's last step keeps three phases
(s_i(K - 1) out first, then every s_j(K - 1) awaited), so that every message of the run goes
through its link's emulation as in three phases. Where every link delays s_j by H periods or more
(``RunSettings.sliding_hold_steps``), a follower whose neighbours all read held Slidings holds its
s_i and puts H steps' in one Batch after u_i of the last of them, and only the step after such a
Batch awaits the neighbours' (docs/PROTOCOL.md, "Held Slidings"). A neighbour speaking three phases (a foreign
agent) is served all the same: it waits for our s_i(k), which we send without waiting for anything
of step k.

Nothing here gives up on a slow plant or neighbour: the plant decides who takes part and when a
run fails (and says so in its Stop). The process leaves only when the plant is gone: its token
vanished or its queryable is nowhere for degraded.plant_grace_s, or it answered nothing for the
lease plus that grace. When a link comes back (a peer's token reappears) or the plant pings for a
step, what this process sent for that step is put again; receivers ignore an identical repeat.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Protocol

from sff.agents.config import RunSettings
from sff.agents.core import AgentCore
from sff.bus.clock import StallClock
from sff.bus.messages import Batch, Checkpoint, Control, MessageRejected, Sliding, State, Stop
from sff.bus.process import RunFailed, RunStatus
from sff.bus.rejections import Rejections, Senders

log = logging.getLogger(__name__)

STATES, NEIGHBOURS = "states", "neighbours"  # the two waits of a step
REJOIN_WAIT_S = 0.5  # after a restart or a resynchronisation, how long the first step waits for its neighbours
PLANT_QUIET_S = 1.0  # no word from the plant for this long: ask whether it is there
PLANT_PING_PERIOD_S = 1.0  # ... this often (a quarter of plant_grace_s when its departure is in doubt)
UNSEEN_NOTICE_S = 5.0  # before step 0, say once which neighbours' tokens have not come after this long
PLANT = "plant"


class PlantGone(Exception):
    pass


class Port(Protocol):
    """What the stepping has the agent process do."""

    def put_sliding(self, fid: int, payload: bytes) -> None: ...
    def put_slidings(self, slidings: list[tuple[int, bytes]]) -> None: ...
    def holds(self, fid: int) -> bool: ...
    def put_control(self, fid: int, payload: bytes) -> None: ...
    def put_controls(self, controls: list[tuple[int, bytes]]) -> None: ...
    def put_checkpoint(self, fid: int, payload: bytes) -> None: ...
    def ping_plant(self) -> None: ...
    def wake(self) -> None: ...


def narrower(membership: bytes, held: bytes, n: int) -> bool:
    """Whether ``membership`` names no follower that ``held`` does not (b"": every follower)."""
    if not held:
        return True
    if not membership:
        return False
    return all(not (new & ~old) for new, old in zip(membership, held)) and len(membership) <= len(held)


def require_finite(fid: int, step: int, what: str, values, state: State) -> None:
    """A law that yields inf or NaN has met a state it cannot handle: the run fails, naming it
    (sending the value would only have it rejected by its receivers as malformed)."""
    isfinite = math.isfinite
    if not (isfinite(values[0]) and isfinite(values[1]) and isfinite(values[2])):
        raise RunFailed(f"follower {fid}: the {what} is not finite at step {step} (state q = {state.position_m}, "
                        f"q' = {state.velocity_m_s}): the state is beyond what the law can handle")


class Stepping:
    """The step protocol of one agent process (its followers' cores). Every method is called under
    the process's one lock."""

    def __init__(self, cores: dict[int, AgentCore], settings: RunSettings, port: Port, name: str,
                 senders: Senders, rejections: Rejections, lease_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.cores = cores
        self.ids = list(cores)
        self.settings = settings
        self.port = port
        self.name = name
        self.senders = senders  # the plant's session is known (from its scenario answer) before this starts
        self.rejections = rejections
        self.clock = StallClock(clock)
        self.wall = time.time
        self.plant_silence_s = lease_s + settings.plant_grace_s  # a frozen plant's links are closed by then
        self.step: int | None = None  # the step whose states are awaited (None: any, at start)
        self.states: dict[int, State] = {}
        self.state_payloads: dict[int, bytes] = {}  # as received, to know an identical repeat
        self.previous_payloads: dict[int, bytes] = {}  # the states of the step before
        self.phase, self.phase_since = STATES, self.clock.now()
        self.first = True  # the first step this process takes part in
        self.resync = False  # a newer state arrived while a step was in progress (back from being out)
        self.rejoin_step: int | None = None  # the step a resynchronisation jumped to
        self.expected: dict[int, list[int]] = {}
        self.two_phase = settings.phases == 2 and not settings.realtime
        self.previous: dict[int, set[int]] | None = None  # two phases: the neighbours each core awaited at the step before
        self.sliding_out = False  # s_i of the step in hand has been put
        # Two phases, where every link delays s_j by H steps or more: a follower whose neighbours all
        # take Batches holds its s_i and puts H steps' in one (docs/PROTOCOL.md, "Held Slidings").
        self.hold_steps = settings.sliding_hold_steps if self.two_phase else 1
        self.held: dict[int, list[bytes]] = {}  # follower -> its s_i held since its last put, in step order
        self.held_puts = {"batches": 0, "in_batches": 0}  # what went in held Batches (logged at the end)
        self.live = False  # the tokens are declared: the process takes part from its next state
        self.stopped: Stop | None = None
        self.watchers: dict[int, list[AgentCore]] = {}  # neighbour id -> the cores that have it as neighbour
        for j in sorted({j for core in cores.values() for j in core.neighbour_ids}):
            self.watchers[j] = [core for core in cores.values() if j in core.neighbour_ids]
        self._neighbours = set(self.watchers)
        self._followers = set(settings.follower_ids)  # the wildcard subscription hears every s_j on our links
        order = {fid: n for n, fid in enumerate(settings.follower_ids)}
        self._neighbour_bits = [(j, order[j]) for j in sorted(self._neighbours)]  # (id, scenario index)
        self.seen: set[int] = set()  # neighbours whose liveliness token this process has seen
        self.events: dict[int, list[dict]] = {fid: [] for fid in self.ids}  # what each saw of its neighbours
        self.last_sliding: dict[int, tuple[int, bytes]] = {}  # each hosted follower's latest, as put
        self.last_control: dict[int, tuple[int, bytes]] = {}
        self.plant_token = True  # as last heard (a hint)
        self.plant_doubt_since: float | None = None  # its token vanished or its queryable was nowhere
        self.plant_heard_at = self.clock.now()
        self.plant_spoke = False  # a state came since the watcher's last look
        self._next_plant_ping = 0.0
        self._unseen_noticed = False

    # -- what arrives -----------------------------------------------------------------------------
    def on_state(self, fid: int, msg: State, payload: bytes, source: str | None) -> None:
        if not self.live:
            return  # the plant publishes every step; a (re)starting process joins from its next state
        if fid not in self.cores:
            raise MessageRejected("state", f"for follower {fid}, not hosted here")
        self.senders.check(PLANT, source, "state")
        step = self.step
        if step is not None:
            if msg.step < step:
                if msg.step == step - 1 and payload == self.previous_payloads.get(fid):
                    return  # the plant put the last step's state again (a ping crossed our control)
                raise MessageRejected("state", f"step {msg.step} is not the awaited step {step}")
            if msg.step == step and fid in self.states:
                self._state_again(fid, msg, payload)
                return
            if msg.step > step:
                log.warning("%s: resynchronised from step %d to step %d", self.name, step, msg.step)
                self.resync = True
                self.rejoin_step = msg.step  # back from being out: the neighbours may not know our subscriptions yet
                self.states.clear()
                self.state_payloads.clear()
                self.previous = None  # two phases: nothing of the steps it missed is awaited
                if self.held:  # what it held from before goes now
                    self.port.put_slidings([self._held_batch(other, step - 1) for other in list(self.held)])
        if msg.present:
            self._forget_absent(msg.present)
        self.states[fid] = msg
        self.state_payloads[fid] = payload
        self.step = msg.step
        self.plant_spoke = True  # a new state: the plant is there (the watcher notes it; a repeat, anyone's, is not)

    def _state_again(self, fid: int, msg: State, payload: bytes) -> None:
        """State(k) for a step in hand: an identical repeat (the plant healing a link) is ignored;
        one that differs only in its membership tells that a follower left the step."""
        if payload == self.state_payloads[fid]:
            return
        held = self.states[fid]
        if (held.time_s, held.position_m, held.velocity_m_s) != (msg.time_s, msg.position_m, msg.velocity_m_s):
            raise MessageRejected("state", f"a second, different state for step {msg.step}")
        if not narrower(msg.present, held.present, len(self.settings.follower_ids)):
            raise MessageRejected("state", f"a state for step {msg.step} whose membership is not within the one held "
                                  "(within a step followers only leave)")
        self.states[fid] = msg
        self.plant_spoke = True
        self.state_payloads[fid] = payload
        self._forget_absent(msg.present)
        if self.phase is NEIGHBOURS and fid in self.expected:
            self.expected[fid] = self.cores[fid].expected(msg.present)

    def _forget_absent(self, membership: bytes) -> None:
        """A neighbour out of a step may come back as a new process (a new Zenoh session)."""
        for j, n in self._neighbour_bits:
            if not membership[n >> 3] >> (n & 7) & 1:
                self.senders.forget(j)

    def on_sliding(self, key_sender: int | None, msg: Sliding, source: str | None, has_timestamp: bool,
                   latency_s: float) -> None:
        watchers = self.watchers.get(msg.sender)
        if key_sender != msg.sender:
            raise MessageRejected("sliding", f"sender {msg.sender} on sliding/{key_sender}")
        if watchers is None:
            if msg.sender in self._followers:
                return  # a follower of the run this process has no use for: its neighbour processes host it
            raise MessageRejected("sliding", f"sender {msg.sender} is no follower of this run")
        if not has_timestamp:
            raise MessageRejected("sliding", "no Zenoh timestamp")
        if all(core.last_sequence.get(msg.sender) == msg.sequence for core in watchers):
            self.senders.check(msg.sender, source, "sliding")
            return  # the sender put its latest again (a link came back, or the plant asked)
        for core in watchers:
            reason = core.rejects(msg.sender, msg.step, msg.sequence, self.step)
            if reason is not None:
                raise MessageRejected("sliding", reason)
        self.senders.check(msg.sender, source, "sliding")
        self.senders.learn(msg.sender, source)
        for core in watchers:
            core.deliver(msg.sender, msg.step, msg.sequence, msg.time_s, msg.sliding_m, latency_s)

    def on_stop(self, stop: Stop, source: str | None) -> None:
        self.senders.check(PLANT, source, "stop")
        self.stopped = stop
        self.port.wake()

    def on_token(self, j: int | None, alive: bool) -> None:
        """A liveliness token (exact key) appeared or vanished: j a neighbour's id, None the plant's.
        A hint only: it says a link (re)opened or closed, not who takes part."""
        if j is None:
            self.plant_token = alive
            if not alive:
                if self.plant_doubt_since is None:
                    self.plant_doubt_since = self.clock.now()
                self.port.ping_plant()
            else:  # the link to the plant is back: what we put on it may be lost
                for fid in self.ids:
                    self._put_again(fid, None)
            return
        if alive:
            self.seen.add(j)
            self._resend_sliding(j)
        for core in self.watchers.get(j, ()):
            events = self.events[core.id]
            if not events or events[-1].get("neighbour") != j or events[-1]["event"] != ("back" if alive else "gone"):
                events.append({"neighbour": j, "event": "back" if alive else "gone", "step": self.step,
                               "wall_time": self.wall()})

    def _resend_sliding(self, j: int) -> None:
        """Neighbour j's token has (re)appeared: its subscriptions have reached us just now, so the
        s_i we put before it did may never have reached it. Put the latest again (same sequence
        number; a receiver that has it already ignores it)."""
        for core in self.watchers.get(j, ()):
            sent = self.last_sliding.get(core.id)
            if sent is not None:
                self.port.put_sliding(core.id, sent[1])

    def _put_again(self, fid: int, step: int | None) -> None:
        """Follower fid's latest sliding variable and control again (if for ``step``; None: whatever step)."""
        for sent, put in ((self.last_sliding.get(fid), self.port.put_sliding),
                          (self.last_control.get(fid), self.port.put_control)):
            if sent is not None and (step is None or sent[0] == step):
                put(fid, sent[1])

    def on_ping(self, fid: int, step: int) -> int:
        """The plant asks whether follower fid is there, at its step ``step``: what fid sent for that
        step goes again (it may have been lost). Returns the step of the newest state fid holds. (Not
        a sign of the plant's life: a Ping's MAC binds the plant's challenge, not ours, so a recorded
        Ping can be replayed.) The plant pings one follower of a process per round: what all of
        this process's followers sent for the step goes again, in one Batch of Controls if it batches."""
        for other in self.ids:
            sent = self.last_sliding.get(other)
            if sent is not None and sent[0] == step:
                self.port.put_sliding(other, sent[1])
        again = [(other, sent[1]) for other in self.ids if (sent := self.last_control.get(other)) and sent[0] == step]
        if again:
            self.port.put_controls(again)
        if fid in self.states:
            return self.states[fid].step
        return self.step - 1 if self.step is not None else -1

    def on_plant_answer(self, source: str | None) -> None:
        """A signed answer to our ping of the plant; from the plant's session, it is there."""
        if source is not None and source == self.senders.known.get(PLANT):
            self._heard_plant()

    def on_plant_unanswered(self, reachable: bool) -> None:
        if not reachable and self.plant_doubt_since is None:
            self.plant_doubt_since = self.clock.now()

    def _heard_plant(self) -> None:
        self.plant_heard_at = self.clock.now()
        self.plant_doubt_since = None

    # -- the step ---------------------------------------------------------------------------------
    def progress(self) -> None:
        """After every event: as far through the step as the messages in hand allow. A newer
        state in either phase (back after being out of some steps) starts over from it."""
        while self.stopped is None:
            if self.phase is STATES:
                if self.resync:
                    self.resync, self.phase_since = False, self.clock.now()
                if len(self.states) < len(self.ids) or self._unseen_neighbours():
                    return
                k = self.step
                if self.two_phase and k < self.settings.steps - 1:  # s_i(k) goes with u_i(k)
                    self.expected = self._expected()
                    self.sliding_out = False
                else:
                    self.expected = self._send_sliding(k)
                    self.sliding_out = True
                self.phase, self.phase_since = NEIGHBOURS, self.clock.now()
            elif self.resync:
                self.phase = STATES
            elif self._awaiting():
                return
            else:
                self._complete_step()

    def _awaiting(self) -> bool:
        """Whether some neighbour's message the step needs has not come: s_j(k) from those taking
        part (three phases, and a two-phase run's last step), s_j(k - 1) from those that took part
        in step k - 1 too (two phases)."""
        k, expected = self.step, self.expected
        if self.sliding_out and any(core.missing(k, expected[core.id]) for core in self.cores.values()):
            return True
        previous = self.previous  # (held Slidings: s_j(k - 1) comes in a Batch of H steps, put after u_j(k - 1))
        return previous is not None and k % self.hold_steps == 0 and \
            any(core.missing_before(k, previous[core.id], expected[core.id]) for core in self.cores.values())

    def awaiting_neighbours(self) -> bool:
        """Whether the step in hand waits for a neighbour's s_j (after ``progress``)."""
        return self.phase is NEIGHBOURS and self.stopped is None

    def _unseen_neighbours(self) -> list[int]:
        """Before the first put of the run, the neighbours whose liveliness token has not reached
        us. A sliding put has several subscribers, and Zenoh's matching status only says that one
        of them is known; a neighbour's token comes after its subscriptions on the same link, so
        once we have seen it, our s_i(0) reaches it (and if a stranger's token fooled us, the
        plant's pings of an overdue step 0 have it put again)."""
        if self.step != 0:
            return []
        return sorted(self._neighbours - self.seen)

    def _complete_step(self) -> None:
        k = self.step
        later = None
        if not self.sliding_out:  # two phases: s_i(k), for the neighbours' step k + 1, computed before u_i(k)
            later = self._slidings(k)
            self.sliding_out = True
        # A step this process did not come to from the one before (its first, or one it resynchronised
        # to) holds nothing back: a neighbour that awaits our s_i(k - 1) takes s_i(k) instead.
        rejoined = self.previous is None
        if self.two_phase:
            self.previous = {fid: set(expected) for fid, expected in self.expected.items()}
        self._send_controls(k)
        if later is not None:  # ... and put after it: the plant's next State, which the neighbours await first, waits for u_i(k)
            self._put_slidings(k, later, rejoined or (k + 1) % self.hold_steps == 0)
        self._advance(k)  # the weight law (16) and the next step's preparation, while the controls travel
        self.previous_payloads = self.state_payloads
        self.states, self.state_payloads = {}, {}
        self.step, self.first = k + 1, False
        self.phase, self.phase_since = STATES, self.clock.now()

    def _send_sliding(self, k: int) -> dict[int, list[int]]:
        """Phase 2: each s_i(k) (13), one put reaching every neighbour (or, from a process of several,
        in its Batch of the step); returns, per follower, the neighbours taking part in the step
        (from the state's membership)."""
        self._put_slidings(k, self._slidings(k), True)
        return self._expected()

    def _expected(self) -> dict[int, list[int]]:
        """Per follower, the neighbours taking part in the step in hand (its state's membership)."""
        return {fid: core.expected(self.states[fid].present) for fid, core in self.cores.items()}

    def _slidings(self, k: int) -> list[tuple[int, bytes]]:
        """Each s_i(k) (13), encoded: (follower, payload) for the followers that have neighbours."""
        slidings = []
        for core in self.cores.values():
            state = self.states[core.id]
            sliding = core.sliding(k, state.time_s, state.position_m + state.velocity_m_s)
            require_finite(core.id, k, "sliding variable s_i", sliding, state)
            if core.neighbour_ids:  # the sequence number is the step
                slidings.append((core.id, Sliding(core.id, k, state.time_s, k, sliding).encode()))
                core.messages_sent += 1
        return slidings

    def _put_slidings(self, k: int, slidings: list[tuple[int, bytes]], flush: bool) -> None:
        """Step k's s_i out: each put now, or - where the run holds Slidings, from a follower whose
        neighbours all take Batches (``Port.holds``) - held, and put with the others of its H steps
        in one Batch on its own key (docs/PROTOCOL.md, "Held Slidings"). ``flush``: what is held goes
        now (the last step of H, or of the run). What went last is what a resend puts again."""
        if self.hold_steps == 1:
            for fid, payload in slidings:
                self.last_sliding[fid] = (k, payload)
            self.port.put_slidings(slidings)
            return
        held, out = self.held, []
        for fid, payload in slidings:
            if self.port.holds(fid):
                held.setdefault(fid, []).append(payload)
                continue
            if fid in held:  # its neighbours no longer all take Batches: what it held goes first
                out.append(self._held_batch(fid, k - 1))
            self.last_sliding[fid] = (k, payload)
            out.append((fid, payload))
        if flush:
            out += [self._held_batch(fid, k) for fid in list(held)]
        if out or not held:  # (a process that holds nothing puts every step, as without holding)
            self.port.put_slidings(out)

    def _held_batch(self, fid: int, step: int) -> tuple[int, bytes]:
        """Follower fid's held s_i, up to step ``step``, as one Batch (no longer held; one alone goes as it is)."""
        payloads = self.held.pop(fid)
        payload = payloads[0]
        if len(payloads) > 1:
            payload = Batch((fid,) * len(payloads), tuple(payloads)).encode()
            self.held_puts["batches"] += 1
            self.held_puts["in_batches"] += len(payloads)
        self.last_sliding[fid] = (step, payload)
        return fid, payload

    def _send_controls(self, k: int) -> None:
        """Phase 4: each u_i(k) of (14)/(43), with what the plant records of the agent."""
        expected, controls = self.expected, []
        for core in self.cores.values():
            thrust = core.control(k, expected[core.id])
            require_finite(core.id, k, "thrust u_i", thrust, self.states[core.id])
            controller = core.controller
            core.messages_sent += 1
            payload = Control(core.id, k, thrust, core.sliding_m, controller.network_output_m_s2,
                              controller.weights_norm, controller.nn_active, core.messages_sent,
                              self.rejections.total, *(core.estimate() or ())).encode()
            self.last_control[core.id] = (k, payload)
            controls.append((core.id, payload))
        self.port.put_controls(controls)

    def _advance(self, k: int) -> None:
        """Phase 4, once the controls are out: the weight law (16) and the next step's preparation; W_i to the plant when due."""
        for core in self.cores.values():
            weights = core.advance(k)
            if weights is not None:
                self.port.put_checkpoint(core.id, Checkpoint(core.id, k + 1, weights).encode())

    # -- the watcher ------------------------------------------------------------------------------
    def tick(self) -> bool:
        """The watcher's look: True once the run is over; raises PlantGone when the plant has been
        gone for its grace period. After a (re)start or a resynchronisation the neighbours may not
        know our subscriptions yet, so that step does not wait for them longer than REJOIN_WAIT_S."""
        self.clock.look()
        if self.stopped is not None or self._plant_over():
            return True
        t = self.clock.now()
        if self.phase is NEIGHBOURS:
            k = self.step
            rejoining = (self.first and k > 0) or k == self.rejoin_step
            if rejoining and t - self.phase_since >= REJOIN_WAIT_S:
                self._complete_step()
                self.progress()
        elif len(self.states) == len(self.ids) and not self._unseen_noticed and \
                t - self.phase_since >= UNSEEN_NOTICE_S and self._unseen_neighbours():
            self._unseen_noticed = True
            log.warning("%s: step 0: the liveliness of neighbour(s) %s has not reached this process after %g s "
                        "(are they connected to it?); waiting", self.name, self._unseen_neighbours(), UNSEEN_NOTICE_S)
        return self.stopped is not None

    def _plant_over(self) -> bool:
        """True (and stopped) if the plant left after the last step; raises PlantGone once it has
        been gone for its grace period, or silent for its lease and that grace. While it is in
        doubt or quiet, it is asked whether it is there."""
        t = self.clock.now()
        if self.plant_spoke:
            self.plant_spoke = False
            self._heard_plant()
        doubt = self.plant_doubt_since
        if doubt is not None and self.step == self.settings.steps:
            log.info("%s: the plant left after the last step; the run is over", self.name)
            self.stopped = Stop(self.step, RunStatus.COMPLETED)  # its Stop was lost on the way: the run is over all the same
            return True
        grace = self.settings.plant_grace_s
        if doubt is not None and t - doubt >= grace:
            raise PlantGone(f"{self.name}: the plant left the run (its token vanished or its session is unreachable) "
                            f"at step {self.step}")
        # Before its first state the plant may still be waiting for the rest of the swarm to start (a
        # thousand followers on a busy machine take longer than a lease): its start-up timeout bounds that.
        starting = self.step is None
        silence_s = max(self.plant_silence_s, self.settings.startup_timeout_s) if starting else self.plant_silence_s
        if t - self.plant_heard_at >= silence_s:
            raise PlantGone(f"{self.name}: the plant has answered nothing for {t - self.plant_heard_at:.1f} s "
                            + ("before step 0 (sim.startup_timeout_s)" if starting else
                               f"(bus.lease_s + degraded.plant_grace_s) at step {self.step}"))
        quiet = t - self.plant_heard_at >= PLANT_QUIET_S
        if (doubt is not None or quiet) and t >= self._next_plant_ping:
            self._next_plant_ping = t + (min(PLANT_PING_PERIOD_S, grace / 4) if doubt is not None else PLANT_PING_PERIOD_S)
            self.port.ping_plant()
        return False
