"""The follower agent process: one follower's NFTSM-CNN controller on the bus.

Step k as agent i sees it:
1. wait for its state (k, t_k, q_i, v_i) from the plant;
2. compute s_i(k) (13) and publish it to each graph neighbour (sender, k, t_k, sequence
   number, Zenoh HLC timestamp), then the rest of (14)/(43) but the consensus term;
3. wait for s_j(k) from every neighbour j, add the consensus term, publish u_i(k);
4. integrate the weight law (16) over the step.
The agent fetches its scenario from the plant, so the same command works on another machine.
It exits when the plant says the run is over, and with an error when the plant vanishes.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import zenoh

from bus.inbox import Event, Inbox, Rejections, Senders
from bus.keys import Keys, sliding_link
from bus.messages import Control, LinkReport, MessageRejected, Sliding, State, Stop
from bus.network import LinkReceiver
from bus.process import RunFailed, Terminated
from bus.session import open_session
from scenarios.loader import ScenarioError, load_scenario_text
from scenarios.model import build_controller, build_link_model
from scenarios.schema import Scenario

log = logging.getLogger(__name__)

SCENARIO_QUERY_TIMEOUT_S = 1.0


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
        self.messages_sent = 0
        self.step = 0  # the step whose state is awaited next
        self.state: State | None = None
        self.matched: set[str] = set()
        self.stopped: Stop | None = None
        self.plant_seen = False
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
        elif kind == "alive":
            self.plant_seen = True
        elif kind == "gone":
            raise PlantGone(f"follower {self.id}: the plant left the run (liveliness token vanished) at step {self.step}")
        elif kind == "matched":
            self.matched.add(event.key)

    def _on_state(self, event: Event) -> None:
        try:
            msg = State.decode(event.payload)
            if msg.step != self.step or self.state is not None:
                raise MessageRejected("state", f"step {msg.step} is not the awaited step {self.step}")
            self.senders.check("plant", event.source, "state")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        self.state = msg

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
            if not self.step - 1 <= msg.step <= self.step + 1:
                raise MessageRejected("sliding", f"step {msg.step} implausible at step {self.step}")
            self.senders.check(msg.sender, event.source, "sliding")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        self.senders.learn(msg.sender, event.source)
        self.last_sequence[msg.sender] = msg.sequence
        latency_s = (event.received_ns - event.timestamp.get_time_as_ntp64().as_nanos()) * 1e-9
        self.neighbour_sliding[msg.sender][msg.step] = (msg.sequence, msg.time_s, msg.sliding_m, latency_s)

    @staticmethod
    def _deliver(link: LinkReceiver, received: tuple, step: int) -> tuple:
        """Take the message of this step through the link's emulation; the value to use now."""
        sequence, time_s, value, latency_s = received
        link.receive(sequence, step, time_s, value, latency_s)
        return link.advance_to(step)

    def _wait(self, done, timeout_s: float, missing) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.stopped is not None:
                return
            event = self.inbox.get(deadline)
            if event is None:
                raise RunFailed(missing())
            self._handle(event)

    # -- the run --------------------------------------------------------------------------
    def run(self) -> int:
        session = open_session(listen=self.listen, connect=self.connect, lease_s=self.lease_s)
        try:
            scenario = self._fetch_scenario(session)
            controller = build_controller(scenario, self.id)
            if not self.bare:
                controller.warm_up()  # before the token: the plant starts step 0 when all are live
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
            log.warning("follower %d interrupted at step %d", self.id, self.step)
            return 130
        finally:
            session.close()

    def _reply_report(self, query) -> None:
        """The plant asks at the end of the run what this agent measured on its links."""
        report = LinkReport(self.id, tuple(link.report() for link in self.links.values()))
        query.reply(self.keys.report(self.id), report.encode())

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
        ]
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

    def _loop(self, scenario: Scenario, controller) -> None:
        dt = scenario.sim.dt_s
        timeout = scenario.sim.step_timeout_s
        closed_loop = scenario.controller.law != "none" and not self.bare
        neighbour_ids = [j for j, _ in self.neighbours]
        buffers = [self.neighbour_sliding[j] for j in neighbour_ids]
        receivers = [self.links[j] for j in neighbour_ids]
        publishers = list(self.sliding_pub.values())
        zero = (0.0, 0.0, 0.0)
        sequence = 0
        if not self.bare:
            controller.prepare(0.0)
        while True:
            self._wait(
                lambda: self.state is not None,
                timeout,
                lambda: f"follower {self.id}: no state from the plant for step {self.step} within {timeout:g} s",
            )
            if self.stopped is not None:
                return
            state = self.state
            k, t = state.step, state.time_s
            sliding = zero if self.bare else controller.sliding(t, state.position_m + state.velocity_m_s)
            stamp = self.session.new_timestamp()
            payload = Sliding(self.id, k, t, sequence, sliding).encode()
            for pub in publishers:
                pub.put(payload, timestamp=stamp)
            sequence += 1
            self.messages_sent += len(publishers)
            self._wait(
                lambda: all(k in b for b in buffers),
                timeout,
                lambda: f"follower {self.id}: step {k}: no sliding variable from neighbour(s) "
                f"{[j for j, b in zip(neighbour_ids, buffers) if k not in b]} within {timeout:g} s",
            )
            if self.stopped is not None:
                return
            neighbour_s = tuple(self._deliver(link, b.pop(k), k) for link, b in zip(receivers, buffers))
            thrust = controller.finish(neighbour_s) if closed_loop else zero
            self.messages_sent += 1
            self.control_pub.put(
                Control(self.id, k, thrust, sliding, controller.weights_norm, controller.nn_active,
                        self.messages_sent, self.rejections.total).encode(),
                timestamp=self.session.new_timestamp(),
            )
            if not self.bare:
                controller.advance(dt, (k + 1) * dt, adapt=closed_loop)
            self.state = None
            self.step = k + 1
