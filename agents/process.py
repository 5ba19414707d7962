"""The follower agent process: one follower's NFTSM-CNN controller on the bus.

Step k as agent i sees it:
1. wait for its state (k, t_k, q_i, v_i, the step's membership) from the plant;
2. compute s_i(k) (13) and publish it to each graph neighbour (sender, k, t_k, sequence
   number = k, Zenoh HLC timestamp), then the rest of (14)/(43) but the consensus term;
3. wait for s_j(k) from every neighbour taking part in step k and still alive, take each through
   its link's emulation (bus.network), add the consensus term, publish u_i(k);
4. integrate the weight law (16) over the step, prepare the next step, now and then send W_i to
   the plant as a checkpoint.
The agent fetches its scenario (and, after a restart, its checkpoint) from the plant, so the same
command works on another machine. A state newer than the one awaited (after a freeze) makes it
resynchronise. It exits when the plant says the run is over, and with an error when the plant has
been gone for degraded.plant_grace_s.
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import zenoh

from bus.inbox import Event, Inbox, Rejections, Senders
from bus.keys import Keys, last_int, sliding_link
from bus.messages import Checkpoint, Control, LinkReport, MessageRejected, Sliding, State, Stop
from bus.network import LinkReceiver
from bus.process import RunFailed, Terminated
from bus.session import open_session
from scenarios.loader import ScenarioError, load_scenario_text
from scenarios.model import build_controller, build_link_model
from scenarios.schema import Scenario

log = logging.getLogger(__name__)

SCENARIO_QUERY_TIMEOUT_S = 1.0
REJOIN_WAIT_S = 0.5
MAX_STEPS_AHEAD = 10**6  # after a restart, how long the first step waits for its neighbours' messages


class PlantGone(Exception):
    pass


class Agent:
    def __init__(
        self,
        follower_id: int,
        run_id: str,
        connect: list[str],
        listen: list[str] | None = None,
        lease_s: float = 0.5,
        startup_timeout_s: float = 60.0,
        bare: bool = False,
    ) -> None:
        self.id = follower_id
        self.keys = Keys(run_id)
        self.connect = connect
        self.listen = listen if listen is not None else ["tcp/127.0.0.1:0"]
        self.lease_s = lease_s
        self.startup_timeout_s = startup_timeout_s
        self.bare = bare
        self.rejections = Rejections()
        self.senders = Senders()
        self.plant_grace_s = 2.0
        self.messages_sent = 0
        self.step: int | None = None  # the step whose state is awaited next (None: any, at start)
        self.state: State | None = None
        self.resync = False  # a newer state arrived while a step was in progress (after a freeze)
        self.live = False  # the liveliness token is declared: the agent takes part from its next state
        self.plant_gone_at: float | None = None
        self.neighbour_present: dict[int, bool] = {}
        self.events: list[dict] = []  # what this agent saw of its neighbours coming and going
        self.matched: set[str] = set()
        self.stopped: Stop | None = None
        self.neighbour_sliding: dict[int, dict[int, tuple[float, float, float]]] = {}
        self.last_sequence: dict[int, int] = {}

    # -- events -------------------------------------------------------------------------
    def _handle(self, event: Event) -> None:
        kind = event.kind
        if kind == "state":
            self._on_state(event)
        elif kind == "sliding":
            self._on_sliding(event)
        elif kind == "stop":
            try:
                stop = Stop.decode(event.payload)
                self.senders.check("plant", event.source, "stop")
            except MessageRejected as error:
                self.rejections.add(error, event.key)
                return
            self.stopped = stop
        elif kind in ("alive", "gone"):
            self._on_liveliness(kind, event.key)
        elif kind == "matched":
            self.matched.add(event.key)

    def _on_liveliness(self, kind: str, key: str) -> None:
        if key == self.keys.alive_plant:
            self.plant_gone_at = time.monotonic() if kind == "gone" else None
            return
        j = last_int(key)
        if j not in self.neighbour_present:
            return
        present = kind == "alive"
        if present != self.neighbour_present[j]:
            self.events.append({"neighbour": j, "event": "back" if present else "gone", "step": self.step,
                                "wall_time": time.time()})
        self.neighbour_present[j] = present
        if present:
            self.senders.forget(j)  # a restarted neighbour is a new Zenoh session

    def _on_state(self, event: Event) -> None:
        if not self.live:
            return  # the plant publishes every step to every follower; a (re)starting agent joins later
        try:
            msg = State.decode(event.payload)
            self.senders.check("plant", event.source, "state")
            in_step = self.state is not None
            if self.step is not None and (msg.step < self.step or (in_step and msg.step == self.step)):
                raise MessageRejected("state", f"step {msg.step} is not the awaited step {self.step}")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        if self.step is not None and msg.step > self.step:
            log.warning("follower %d: resynchronised from step %d to step %d", self.id, self.step, msg.step)
            self.resync = True
        self.state = msg
        self.step = msg.step

    def _on_sliding(self, event: Event) -> None:
        try:
            msg = Sliding.decode(event.payload)
            link = sliding_link(event.key)
            if link is None or link != (msg.sender, self.id) or msg.sender not in self.neighbour_sliding:
                raise MessageRejected("sliding", f"sender {msg.sender} is not a neighbour sending on {event.key}")
            if event.timestamp is None:
                raise MessageRejected("sliding", "no Zenoh timestamp")
            if msg.sequence <= self.last_sequence.get(msg.sender, -1):
                raise MessageRejected("sliding", f"sequence {msg.sequence} from {msg.sender} already seen")
            # Neighbours are at most one step ahead, unless this agent lags (it was frozen): keep what
            # is ahead, reject what is stale.
            if self.step is not None and not self.step - 1 <= msg.step <= self.step + MAX_STEPS_AHEAD:
                raise MessageRejected("sliding", f"step {msg.step} implausible at step {self.step}")
            self.senders.check(msg.sender, event.source, "sliding")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        self.senders.learn(msg.sender, event.source)
        self.last_sequence[msg.sender] = msg.sequence
        latency_s = (event.received_ns - event.timestamp.get_time_as_ntp64().as_nanos()) * 1e-9
        self.neighbour_sliding[msg.sender][msg.step] = (msg.sequence, msg.time_s, msg.sliding_m, latency_s)

    def _wait(self, done, timeout_s: float, missing, on_timeout=None) -> None:
        """Handle events until done(); bounded by timeout_s (then on_timeout() or RunFailed) and
        by the plant's grace period once its token has vanished."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.stopped is not None or self.resync:
                return
            until = deadline
            if self.plant_gone_at is not None:
                until = min(until, self.plant_gone_at + self.plant_grace_s)
                if time.monotonic() >= self.plant_gone_at + self.plant_grace_s:
                    raise PlantGone(f"follower {self.id}: the plant left the run (liveliness token vanished) "
                                    f"at step {self.step}")
            event = self.inbox.get(until)
            if event is None and time.monotonic() >= deadline:
                if on_timeout is not None:
                    return on_timeout()
                raise RunFailed(missing())
            if event is not None:
                self._handle(event)

    # -- the run --------------------------------------------------------------------------
    def run(self) -> int:
        session = open_session(listen=self.listen, connect=self.connect, lease_s=self.lease_s)
        try:
            scenario = self._fetch_scenario(session)
            controller = build_controller(scenario, self.id)
            if not self.bare:
                controller.warm_up()  # before the token: the plant starts step 0 when all are live
            self._restore_checkpoint(session, controller)
            self._declare(session, scenario)
            self._loop(scenario, controller)
            return 0
        except (RunFailed, PlantGone) as failure:
            log.error("%s", failure)
            return 1
        except ScenarioError as error:
            log.error("scenario from the plant is invalid: %s", error)
            return 2
        except (KeyboardInterrupt, Terminated):
            log.warning("follower %d interrupted at step %s", self.id, self.step)
            return 130
        finally:
            session.close()

    def _reply_report(self, query) -> None:
        """The plant asks at the end of the run what this agent measured on its links."""
        report = LinkReport(self.id, tuple(link.report() for link in self.links.values()), json.dumps(self.events))
        query.reply(self.keys.report(self.id), report.encode())

    def _restore_checkpoint(self, session: zenoh.Session, controller) -> int | None:
        """A restarted follower takes its network weights W_i from the plant's last checkpoint."""
        for reply in session.get(self.keys.checkpoint(self.id), timeout=SCENARIO_QUERY_TIMEOUT_S):
            if reply.ok is None or str(reply.replier_id.zid) != self.senders.known.get("plant"):
                continue
            try:
                checkpoint = Checkpoint.decode(reply.ok.payload.to_bytes())
            except MessageRejected as error:
                self.rejections.add(error, self.keys.checkpoint(self.id))
                continue
            if checkpoint.sender == self.id and len(checkpoint.weights) == controller.weights.size:
                controller.weights[:] = np.reshape(checkpoint.weights, controller.weights.shape)
                log.info("follower %d: restored W from the checkpoint of step %d", self.id, checkpoint.step)
                self.events.append({"event": "restored", "checkpoint_step": checkpoint.step, "wall_time": time.time()})
                return checkpoint.step
        return None

    def _fetch_scenario(self, session: zenoh.Session) -> Scenario:
        """Ask the plant's queryable for the run's scenario, retrying until the startup timeout."""
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            for reply in session.get(self.keys.scenario, timeout=SCENARIO_QUERY_TIMEOUT_S):
                if reply.ok is not None:
                    self.senders.learn("plant", str(reply.replier_id.zid))
                    text = reply.ok.payload.to_string()
                    scenario = load_scenario_text(text, f"scenario of run {self.keys.run_id}")
                    if self.id not in scenario.follower_ids:
                        raise ScenarioError(f"follower id {self.id} is not in the scenario (ids {scenario.follower_ids})")
                    return scenario
        raise RunFailed(
            f"follower {self.id}: no plant answered on {self.keys.scenario} within {self.startup_timeout_s:g} s"
        )

    def _declare(self, session: zenoh.Session, scenario: Scenario) -> None:
        keys = self.keys
        self.session = session
        self.inbox = Inbox(session)
        self.neighbours = scenario.neighbours(self.id)
        self.neighbour_sliding = {j: {} for j, _ in self.neighbours}
        self.links = {j: LinkReceiver(build_link_model(scenario, j, self.id), scenario.sim.dt_s)
                      for j, _ in self.neighbours}
        self._entities = [
            session.declare_subscriber(keys.state(self.id), self.inbox.messages("state")),
            session.declare_subscriber(keys.sliding_to(self.id), self.inbox.messages("sliding", stamp_arrival=True)),
            session.declare_queryable(keys.report(self.id), self._reply_report),
            session.declare_subscriber(keys.stop, self.inbox.messages("stop")),
            session.liveliness().declare_subscriber(keys.alive_plant, self.inbox.liveliness(), history=True),
            session.liveliness().declare_subscriber(keys.alive_agents, self.inbox.liveliness(), history=True),
        ]
        self.neighbour_present = {j: True for j, _ in self.neighbours}
        self.plant_grace_s = scenario.degraded.plant_grace_s
        self.checkpoint_pub = session.declare_publisher(keys.checkpoint(self.id))
        self.sliding_pub = {j: session.declare_publisher(keys.sliding(self.id, j)) for j, _ in self.neighbours}
        self.control_pub = session.declare_publisher(keys.control(self.id))
        publishers = {f"sliding:{j}": p for j, p in self.sliding_pub.items()} | {"control": self.control_pub}
        for name, pub in publishers.items():
            self._entities.append(pub.declare_matching_listener(self.inbox.matching(name)))
            if pub.matching_status.matching:
                self.matched.add(name)
        # Live only once every publisher reaches its subscriber: then step 0 loses nothing.
        self._wait(
            lambda: set(publishers) <= self.matched,
            self.startup_timeout_s,
            lambda: f"follower {self.id}: startup: no subscriber for {sorted(set(publishers) - self.matched)} "
            f"within {self.startup_timeout_s:g} s; are the neighbours and the plant running?",
        )
        self.token = session.liveliness().declare_token(keys.alive_agent(self.id))
        self.live = True

    def _loop(self, scenario: Scenario, controller) -> None:
        dt = scenario.sim.dt_s
        timeout = scenario.sim.step_timeout_s
        closed_loop = scenario.controller.law != "none" and not self.bare
        hold_gone = scenario.degraded.neighbours == "hold"
        checkpoint_every = max(1, round(scenario.degraded.checkpoint_every_s / dt))
        index = {fid: n for n, fid in enumerate(scenario.follower_ids)}
        neighbour_ids = [j for j, _ in self.neighbours]
        bits = [1 << index[j] for j in neighbour_ids]
        buffers = [self.neighbour_sliding[j] for j in neighbour_ids]
        receivers = [self.links[j] for j in neighbour_ids]
        weights = controller.neighbour_weights.copy()
        publishers = list(self.sliding_pub.values())
        zero = (0.0, 0.0, 0.0)
        first = True
        while True:
            self.resync = False
            self._wait(
                lambda: self.state is not None,
                timeout,
                lambda: f"follower {self.id}: no state from the plant for step {self.step} within {timeout:g} s",
            )
            if self.stopped is not None:
                return
            state = self.state
            k, t = state.step, state.time_s
            self.resync = False
            sliding = zero if self.bare else controller.sliding(t, state.position_m + state.velocity_m_s)
            payload = Sliding(self.id, k, t, k, sliding).encode()  # the sequence number is the step
            for pub in publishers:
                pub.put(payload, timestamp=self.session.new_timestamp())
            self.messages_sent += len(publishers)
            mask = state.present
            expected = [n for n, j in enumerate(neighbour_ids) if not mask or mask & bits[n]]

            def arrived() -> bool:
                return all(k in buffers[n] or not self.neighbour_present[neighbour_ids[n]] for n in expected)

            # After a (re)start the neighbours may not know our subscriber yet: do not stall on them.
            self._wait(
                arrived, REJOIN_WAIT_S if first and k > 0 else timeout,
                lambda: f"follower {self.id}: step {k}: no sliding variable from neighbour(s) "
                f"{[neighbour_ids[n] for n in expected if k not in buffers[n]]} within {timeout:g} s",
                on_timeout=(lambda: None) if first and k > 0 else None,
            )
            if self.stopped is not None:
                return
            if self.resync:
                continue
            first = False
            values = []
            for n, (link, buffer) in enumerate(zip(receivers, buffers)):
                received = buffer.pop(k, None)
                if received is not None:
                    sequence, time_s, value, latency_s = received
                    link.receive(sequence, k, time_s, value, latency_s)
                values.append(link.advance_to(k))
                present = n in expected and self.neighbour_present[neighbour_ids[n]]
                weights[n] = controller.neighbour_weights[n] if present or hold_gone else 0.0  # degraded: drop
                for stale in [step for step in buffer if step < k]:
                    del buffer[stale]
            thrust = controller.finish(tuple(values), weights) if closed_loop else zero
            self.messages_sent += 1
            self.control_pub.put(
                Control(self.id, k, thrust, sliding, controller.weights_norm, controller.nn_active,
                        self.messages_sent, self.rejections.total).encode(),
                timestamp=self.session.new_timestamp(),
            )
            if not self.bare:
                controller.advance(dt, (k + 1) * dt, adapt=closed_loop)
                if k % checkpoint_every == 0:
                    self.checkpoint_pub.put(
                        Checkpoint(self.id, k + 1, tuple(controller.weights.ravel().tolist())).encode(),
                        timestamp=self.session.new_timestamp(),
                    )
            self.state = None
            self.step = k + 1
