"""The agent process: one or more followers' cores (``agents.core``) on the bus.

A process hosts K followers (``sff agent --id I [--id J ...]``; one by default). They share one
Zenoh session but talk to each other and to the plant only through the bus, as followers in
separate processes do. Step k as the process sees it:

1. wait for the state (k, t_k, q_i, v_i, the step's membership) of each of its followers;
2. compute each s_i(k) (13) and publish it to each graph neighbour (sender, k, t_k, sequence
   number = k, Zenoh HLC timestamp);
3. wait for s_j(k) from every neighbour taking part in step k and still alive, and publish each
   u_i(k) (the core takes every message through its link's emulation and adds the consensus term);
4. integrate each weight law (16) over the step, prepare the next step, now and then send W_i to
   the plant as a checkpoint.
The process fetches the scenario (and, after a restart, each checkpoint) from the plant, so the
same command works on another machine. A state newer than the one awaited (after a freeze)
makes it resynchronise. It exits when the plant says the run is over, and with an error when
the plant has been gone for degraded.plant_grace_s.

Imports stay light (no numpy unless a link model draws random numbers, no numba, no pydantic):
a 100-follower swarm is 100 of these processes.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import math
import time

import zenoh

from agents.config import ConfigError, follower_config, parse_scenario, run_settings
from agents.core import AgentCore
from bus.auth import REPLY, RunKey
from bus.inbox import UNSIGNED, Dispatcher, Event, Inbox, Rejections, Senders
from bus.keys import Keys, last_int
from bus.messages import (
    PROTOCOL_VERSION,
    Checkpoint,
    Control,
    LinkReport,
    MessageRejected,
    Sliding,
    State,
    Stop,
    protocol_attachment,
    protocol_mac,
    protocol_of,
)
from bus.process import RunFailed, Terminated
from bus.session import (
    AGENT_MAX_MESSAGE_BYTES,
    SessionError,
    declare_publisher,
    file_endpoints,
    file_setting,
    open_session,
    unmatched,
)
from bus.session import close as close_session

log = logging.getLogger(__name__)

SCENARIO_QUERY_TIMEOUT_S = 1.0
MATCHING_POLL_S = 0.05
REJOIN_WAIT_S = 0.5  # after a restart, how long the first step waits for its neighbours' messages
WATCH_POLL_S = 0.05  # how often the main thread looks at the deadlines while the callbacks step
STATES, NEIGHBOURS = "states", "neighbours"  # the two waits of a step (see AgentHost._progress)


class PlantGone(Exception):
    pass


def _require_finite(fid: int, step: int, what: str, values, state: State) -> None:
    """A law that yields inf or NaN has met a state it cannot handle: the run fails, naming it
    (sending the value would only have it rejected by its receivers as malformed)."""
    isfinite = math.isfinite
    if not (isfinite(values[0]) and isfinite(values[1]) and isfinite(values[2])):
        raise RunFailed(f"follower {fid}: the {what} is not finite at step {step} (state q = {state.position_m}, "
                        f"q' = {state.velocity_m_s}): the state is beyond what the law can handle")


class AgentHost:
    def __init__(
        self,
        follower_ids: list[int],
        run_id: str,
        connect: list[str],
        listen: list[str] | None = None,
        lease_s: float = 0.5,
        startup_timeout_s: float = 60.0,
        bare: bool = False,
        mode: str | None = None,
        zenoh_config: str | None = None,
        run_key: RunKey | None = None,
    ) -> None:
        # The mode: --mode, else the Zenoh config file's (a secured deployment's agents are
        # clients of the plant), else peer.
        mode = mode or file_setting(zenoh_config, "mode") or "peer"
        if mode not in ("peer", "client"):
            raise SessionError(f"--zenoh-config {zenoh_config} sets mode = {mode!r}; an agent is a peer or a client")
        self.ids = list(follower_ids)
        self.zenoh_config = zenoh_config
        self.run_key = run_key or RunKey(None)
        ids = self.ids
        self.name = "follower " + ",".join(map(str, ids)) if len(ids) < 4 else f"followers {ids[0]}..{ids[-1]}"
        self.keys = Keys(run_id)
        self.connect = connect
        self.listen = listen if listen is not None else ([] if mode == "client" else ["tcp/127.0.0.1:0"])
        self.lease_s = lease_s
        self.startup_timeout_s = startup_timeout_s
        self.bare = bare
        self.mode = mode
        self.rejections = Rejections()
        self.senders = Senders()
        self.cores: dict[int, AgentCore] = {}
        self.step: int | None = None  # the step whose states are awaited (None: any, at start)
        self.states: dict[int, State] = {}
        self.resync = False  # a newer state arrived while a step was in progress (after a freeze)
        self.live = False  # the liveliness tokens are declared: the process takes part from its next state
        self.plant_gone_at: float | None = None
        self.plant_grace_s = 2.0
        self.events: dict[int, list[dict]] = {fid: [] for fid in self.ids}  # what each saw of its neighbours
        self.stopped: Stop | None = None
        self.watchers: dict[int, list[AgentCore]] = {}  # neighbour id -> the cores that have it as neighbour
        self.dispatcher: Dispatcher | None = None  # set once the process steps
        self.seen: set[int] = set()  # followers whose liveliness token this process has seen
        self.rejoin_step: int | None = None  # the step a resynchronisation jumped to
        self.last_sliding: dict[int, bytes] = {}  # each hosted follower's latest Sliding message, as sent

    # -- events -------------------------------------------------------------------------
    def _handle(self, event: Event) -> None:
        kind = event.kind
        if not event.authentic:
            self.rejections.add(MessageRejected(kind, UNSIGNED), event.key)
            return
        if kind == "sliding":
            self._on_sliding(event)
        elif kind == "state":
            self._on_state(event)
        elif kind == "stop":
            try:
                stop = Stop.decode(event.payload)
                self.senders.check("plant", event.source, "stop")
            except MessageRejected as error:
                self.rejections.add(error, event.key)
                return
            self.stopped = stop
            if self.dispatcher is not None:
                self.dispatcher.wake()
        elif kind in ("alive", "gone"):
            self._on_liveliness(kind, event.key)

    def _on_liveliness(self, kind: str, key: str) -> None:
        if key == self.keys.alive_plant:
            self.plant_gone_at = time.monotonic() if kind == "gone" else None
            return
        j = last_int(key)
        present = kind == "alive"
        if present:
            self.seen.add(j)
            self._resend_sliding(j)
        for core in self.watchers.get(j, ()):
            if present != core.present[j]:
                self.events[core.id].append({"neighbour": j, "event": "back" if present else "gone",
                                             "step": self.step, "wall_time": time.time()})
            core.present[j] = present
        if present:
            self.senders.forget(j)  # a restarted neighbour is a new Zenoh session

    def _resend_sliding(self, j: int) -> None:
        """Neighbour j's token has (re)appeared: its subscriptions have reached us just now, so the
        s_i we put before it did may never have reached it. Put the latest again (same sequence
        number; a receiver that has it already ignores it)."""
        for core in self.watchers.get(j, ()):
            payload = self.last_sliding.get(core.id)
            if payload is not None:
                self.sliding_pubs[core.id].put(payload, timestamp=self.session.new_timestamp())

    def _on_state(self, event: Event) -> None:
        if not self.live:
            return  # the plant publishes every step to every follower; a (re)starting process joins later
        try:
            msg = State.decode(event.payload)
            fid = last_int(event.key)
            if fid not in self.cores:
                raise MessageRejected("state", f"for follower {fid}, not hosted here")
            self.senders.check("plant", event.source, "state")
            if self.step is not None and (msg.step < self.step or (msg.step == self.step and fid in self.states)):
                raise MessageRejected("state", f"step {msg.step} is not the awaited step {self.step}")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        if self.step is not None and msg.step > self.step:
            log.warning("%s: resynchronised from step %d to step %d", self.name, self.step, msg.step)
            self.resync = True
            self.rejoin_step = msg.step  # back from a freeze: the neighbours may not know our subscriptions yet
            self.states.clear()
        self.states[fid] = msg
        self.step = msg.step

    def _on_sliding(self, event: Event) -> None:
        try:
            msg = Sliding.decode(event.payload)
            watchers = self.watchers.get(msg.sender)
            if watchers is None and msg.sender in self.cores and event.source == self.zid:
                return  # our own put, heard by the wildcard subscription
            if last_int(event.key) != msg.sender or not watchers:
                raise MessageRejected("sliding", f"sender {msg.sender} on {event.key} is no neighbour's")
            if event.timestamp is None:
                raise MessageRejected("sliding", "no Zenoh timestamp")
            if all(core.last_sequence.get(msg.sender) == msg.sequence for core in watchers):
                self.senders.check(msg.sender, event.source, "sliding")
                return  # the sender put its latest again for a neighbour that had just (re)appeared
            for core in watchers:
                reason = core.rejects(msg.sender, msg.step, msg.sequence, self.step)
                if reason is not None:
                    raise MessageRejected("sliding", reason)
            self.senders.check(msg.sender, event.source, "sliding")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        self.senders.learn(msg.sender, event.source)
        latency_s = (event.received_ns - event.timestamp.get_time_as_ntp64().as_nanos()) * 1e-9
        for core in watchers:
            core.deliver(msg.sender, msg.step, msg.sequence, msg.time_s, msg.sliding_m, latency_s)

    def _plant_over(self) -> bool:
        """True (and stopped) if the plant left after the last step; raises PlantGone once the
        plant has been gone for its grace period."""
        if self.plant_gone_at is None:
            return False
        if self.step == self.settings.steps:
            log.info("%s: the plant left after the last step; the run is over", self.name)
            self.stopped = Stop(self.step, "completed")  # its Stop was lost on the way: the run is over all the same
            return True
        if time.monotonic() >= self.plant_gone_at + self.plant_grace_s:
            raise PlantGone(f"{self.name}: the plant left the run (liveliness token vanished) at step {self.step}")
        return False

    def _wait(self, done, timeout_s: float, missing, poll_s: float | None = None) -> None:
        """The start-up wait: handle events until done(), or until the run stops; bounded by
        timeout_s (then RunFailed) and by the plant's grace period once its token has vanished."""

        def finished() -> bool:
            return self.stopped is not None or self.resync or self._plant_over() or done()

        def timed_out():
            raise RunFailed(missing())

        def grace_end() -> float:
            wake = float("inf") if poll_s is None else time.monotonic() + poll_s
            return wake if self.plant_gone_at is None else min(wake, self.plant_gone_at + self.plant_grace_s)

        self.inbox.serve(self._handle, finished, timeout_s, timed_out, wake_at=grace_end)

    # -- the run --------------------------------------------------------------------------
    def run(self, on_declared=None) -> int:
        """The whole life of the process; returns its exit code. on_declared() is called once
        its subscriptions and publishers are declared (the launcher starts the next process then)."""
        self.on_declared = on_declared
        try:
            session = open_session(listen=self.listen, connect=self.connect, lease_s=self.lease_s, mode=self.mode,
                                   zenoh_config=self.zenoh_config, connect_timeout_s=self.startup_timeout_s,
                                   max_message_bytes=AGENT_MAX_MESSAGE_BYTES)
        except SessionError as error:
            hint = (f" within {self.startup_timeout_s:g} s (--startup-timeout-s): a client needs the plant's or a "
                    "router's endpoint; is it right and reachable, and - with TLS or passwords - were this "
                    "session's certificate and password accepted? the other side's log says") \
                if self.mode == "client" else ""
            log.error("%s: %s%s", self.name, error, hint)
            return 2
        try:
            data = self._fetch_scenario(session)
            settings = run_settings(data)
            # In a star the plant is a router and routes only for clients; in a graph a client
            # reaches its neighbours through the session it connects to (the plant or a router).
            if settings.topology == "star" and self.mode != "client":
                raise ConfigError("the run's bus.topology is 'star': start its agents with --mode client "
                                  f"(this one: --mode {self.mode})")
            for fid in self.ids:
                self.cores[fid] = AgentCore(follower_config(data, fid), settings, bare=self.bare)
            self.settings = settings
            self._refuse_live_ids(session)
            self._restore_checkpoints(session)
            self._declare(session)
            self._loop()
            return 0
        except (RunFailed, PlantGone) as failure:
            log.error("%s", failure)
            return 1
        except ConfigError as error:
            log.error("%s, run %s: %s", self.name, self.keys.run_id, error)
            return 2
        except (KeyboardInterrupt, Terminated):
            log.warning("%s interrupted at step %s", self.name, self.step)
            return 130
        finally:
            close_session(session)

    def _reply_report(self, query) -> None:
        """The plant asks at the end of the run what a follower measured on its links."""
        key = str(query.key_expr)
        if not self.run_key.allows(query):
            return  # the link records go to the run's own plant only
        fid = last_int(key)
        core = self.cores.get(fid)
        if core is not None:
            with self.dispatcher.lock if self.dispatcher is not None else contextlib.nullcontext():
                report = LinkReport(fid, tuple(link.packed_report() for link in core.links.values()),
                                    json.dumps(self.events[fid]))
            self.run_key.reply(query, self.keys.report(fid), report.encode())

    def _refuse_live_ids(self, session: zenoh.Session) -> None:
        """A follower runs once per run: if the plant (its ``live`` queryable) already sees the
        liveliness token of one of ours, refuse (ConfigError) before declaring anything, leaving
        the run undisturbed. (Peers do not route liveliness queries for each other, so the plant
        is asked.) A token of a process that was just killed lingers for up to a lease, so it is
        rechecked until three leases have passed."""
        deadline = time.monotonic() + 3 * self.lease_s
        while True:
            live: set[int] = set()
            for reply in session.get(self.keys.live, timeout=SCENARIO_QUERY_TIMEOUT_S):
                if reply.ok is not None and str(reply.replier_id.zid) == self.senders.known.get("plant") \
                        and self.run_key.signed(reply.ok):
                    try:
                        live = {int(i) for i in json.loads(reply.ok.payload.to_string())} & set(self.ids)
                    except (ValueError, TypeError):
                        pass
            if not live or time.monotonic() >= deadline:
                break
            time.sleep(self.lease_s / 2)
        if live:
            taken = ", ".join(str(fid) for fid in sorted(live))
            raise ConfigError(f"follower {taken} is already live in run {self.keys.run_id} (the plant sees its "
                              f"liveliness token); this process leaves the run alone")

    def _restore_checkpoints(self, session: zenoh.Session) -> None:
        """A restarted follower takes its network weights W_i from the plant's last checkpoint."""
        handlers = {fid: session.get(self.keys.checkpoint(fid), timeout=SCENARIO_QUERY_TIMEOUT_S,
                                     attachment=self.run_key.query_attachment(self.keys.checkpoint(fid)))
                    for fid in self.ids}
        for fid, handler in handlers.items():
            controller = self.cores[fid].controller
            for reply in handler:
                if reply.ok is None or str(reply.replier_id.zid) != self.senders.known.get("plant") \
                        or not self.run_key.signed(reply.ok):
                    continue
                try:
                    checkpoint = Checkpoint.decode(reply.ok.payload.to_bytes())
                except MessageRejected as error:
                    self.rejections.add(error, self.keys.checkpoint(fid))
                    continue
                if checkpoint.sender == fid and len(checkpoint.weights) == 3 * controller.basis.size:
                    controller.set_weights(checkpoint.weights)
                    log.info("follower %d: restored W from the checkpoint of step %d", fid, checkpoint.step)
                    self.events[fid].append({"event": "restored", "checkpoint_step": checkpoint.step,
                                             "wall_time": time.time()})

    def _fetch_scenario(self, session: zenoh.Session) -> dict:
        """Ask the plant's queryable for the run's scenario, retrying until the startup timeout."""
        deadline = time.monotonic() + self.startup_timeout_s
        unsigned: set[str] = set()  # sessions that answered without the run key's MAC
        while time.monotonic() < deadline:
            answers = {}  # replier session -> scenario text; every reply, not Zenoh's consolidated one
            for reply in session.get(self.keys.scenario, timeout=SCENARIO_QUERY_TIMEOUT_S,
                                     attachment=protocol_attachment(), consolidation=zenoh.ConsolidationMode.NONE):
                if reply.ok is None:
                    refusal = reply.err.payload.to_string() if reply.err is not None else ""
                    if refusal.startswith("this plant speaks sff protocol"):
                        raise ConfigError(f"{refusal} (this agent speaks sff protocol {PROTOCOL_VERSION})")
                    continue
                version = protocol_of(reply.ok.attachment)
                if version != str(PROTOCOL_VERSION):
                    raise ConfigError(f"the plant speaks sff protocol {version}, this agent sff protocol "
                                      f"{PROTOCOL_VERSION}: use an sff of the plant's version")
                text = reply.ok.payload.to_bytes()
                if not self.run_key.enabled and protocol_mac(reply.ok.attachment) is not None:
                    raise ConfigError("the plant signs this run's messages with a run key and this agent has none: "
                                      "give it the plant's --run-key-file")
                if not self.run_key.check(self.keys.scenario, text, protocol_mac(reply.ok.attachment), REPLY):
                    unsigned.add(str(reply.replier_id.zid))
                    continue  # not this run's plant (or a plant without the run key)
                answers[str(reply.replier_id.zid)] = text.decode()
            if len(answers) > 1:
                raise ConfigError(f"{len(answers)} sessions answer as the plant of this run ("
                                  f"{', '.join(sorted(z[:8] + '..' for z in answers))}): two plants share the run id, "
                                  f"or one is an impostor; this agent joins neither")
            if answers:
                (zid, text), = answers.items()
                self.senders.learn("plant", zid)
                return parse_scenario(text)
        connected = list(session.info.routers_zid()) + list(session.info.peers_zid())
        endpoints = self.connect + [e for e in file_endpoints(self.zenoh_config, "connect", self.mode)
                                    if e not in self.connect]
        if unsigned:
            raise ConfigError(f"{len(unsigned)} session(s) answered on {self.keys.scenario} without this run's key "
                              f"({', '.join(sorted(z[:8] + '..' for z in unsigned))}): give the plant and this agent "
                              "the same --run-key-file, or neither")
        why = ("is the run id right and its plant running?" if connected else
               "this session reached no other (is the endpoint right and reachable, and - with TLS or "
               "passwords - were its certificate and password accepted? the other side's log says)")
        raise ConfigError(f"no plant answered on {self.keys.scenario} within {self.startup_timeout_s:g} s "
                          f"(connect {endpoints}): {why}")

    def _declare(self, session: zenoh.Session) -> None:
        keys = self.keys
        self.session = session
        self.inbox = inbox = Inbox(session, self.run_key)
        self.zid = str(session.info.zid())
        self.inbox.take_signals()  # a signal now ends the run at its next wait, never inside a compiled call
        self.plant_grace_s = self.settings.plant_grace_s
        # zenoh-python runs each callback on a thread of its own: as few callbacks as will do.
        self._entities = [
            session.declare_subscriber(keys.stop, inbox.messages("stop")),
            session.liveliness().declare_subscriber(keys.alive_all, inbox.liveliness(), history=True),  # plant + agents
        ]
        on_sliding = inbox.messages("sliding", stamp_arrival=True)
        for j in sorted({j for core in self.cores.values() for j in core.neighbour_ids}):
            self.watchers[j] = [core for core in self.cores.values() if j in core.present]
        if self.settings.topology == "graph":
            # Only the graph neighbours are connected (peers do not route for each other), so one
            # subscription hears exactly them, and our own puts: one callback thread, not one per neighbour.
            self._entities.append(session.declare_subscriber(keys.sliding_all, on_sliding))
        else:  # behind a router, a wildcard would bring every follower's s_i
            self._entities += [session.declare_subscriber(keys.sliding(j), on_sliding) for j in self.watchers]
        self.sliding_pubs, self.control_pubs, self.checkpoint_pubs = {}, {}, {}
        publishers = {}
        for fid, core in self.cores.items():
            self._entities += [
                session.declare_subscriber(keys.state(fid), inbox.messages("state")),
                session.declare_queryable(keys.report(fid), self._reply_report),
            ]
            # One put reaches every neighbour; it stays off the bus inside this process unless a
            # follower hosted here is a neighbour.
            self.sliding_pubs[fid] = declare_publisher(session, keys.sliding(fid), remote_only=fid not in self.watchers,
                                                       run_key=self.run_key)
            self.control_pubs[fid] = declare_publisher(session, keys.control(fid), run_key=self.run_key)
            self.checkpoint_pubs[fid] = declare_publisher(session, keys.checkpoint(fid), run_key=self.run_key)
            if core.neighbour_ids:
                publishers[f"sliding:{fid}"] = self.sliding_pubs[fid]
            publishers[f"control:{fid}"] = self.control_pubs[fid]
        if self.on_declared is not None:
            self.on_declared()
        # Live only once every publisher reaches its subscriber: then step 0 loses nothing. (Polled:
        # a matching listener would hold a thread per publisher.)
        self._wait(
            lambda: not unmatched(publishers),
            self.startup_timeout_s,
            lambda: f"{self.name}: startup: no subscriber for {sorted(publishers)[:10]} "
            f"within {self.startup_timeout_s:g} s; are the neighbours and the plant running and connected?",
            poll_s=MATCHING_POLL_S,
        )
        self.tokens = [session.liveliness().declare_token(keys.alive_agent(fid)) for fid in self.ids]
        self.live = True

    def _loop(self) -> None:
        """Step after step until the plant's Stop. Each event is handled on the Zenoh thread that
        delivered it, and the step goes on from there (``_progress``); this thread watches the
        deadlines (``_check``)."""
        self.phase, self.phase_since, self.first = STATES, time.monotonic(), True
        self.expected: dict[int, list[int]] = {}
        gc.collect()
        gc.freeze()  # what start-up built is never collected: the collector looks at the step's objects only
        self.dispatcher = Dispatcher(self.inbox, self._handle, self._progress)
        self.dispatcher.watch(self._check, WATCH_POLL_S)

    def _progress(self) -> None:
        """After every event: as far through the step as the messages in hand allow.

        Phase STATES: the state of every hosted follower for the awaited step (step 0 comes
        once every follower of the run is live). Phase NEIGHBOURS: s_j(k) from every expected,
        live neighbour. A newer state in either (after a freeze) starts over from it."""
        while self.stopped is None:
            if self.phase is STATES:
                if self.resync:
                    self.resync, self.phase_since = False, time.monotonic()
                if len(self.states) < len(self.ids) or self._unseen_neighbours():
                    return
                self.expected = self._send_sliding(self.step)
                self.phase, self.phase_since = NEIGHBOURS, time.monotonic()
            elif self.resync:
                self.phase = STATES
            elif any(core.missing(self.step, self.expected[core.id]) for core in self.cores.values()):
                return
            else:
                self._complete_step()

    def _unseen_neighbours(self) -> list[int]:
        """Before the first put of the run, the neighbours whose liveliness token has not reached
        us. A sliding put has several subscribers, and Zenoh's matching status only says that one
        of them is known; a neighbour's token comes after its subscriptions on the same link, so
        once we have seen it, our s_i(0) reaches it."""
        if self.step != 0:
            return []
        return sorted({j for core in self.cores.values() for j in core.neighbour_ids} - self.seen)

    def _complete_step(self) -> None:
        k = self.step
        self._send_controls(k, self.expected)
        self._advance(k)
        self.states.clear()
        self.step, self.first = k + 1, False
        self.phase, self.phase_since = STATES, time.monotonic()

    def _check(self) -> bool:
        """The watcher's look (under the lock): True once the run is over; raises when the plant
        has been gone for its grace period or a phase has waited past its timeout. After a
        (re)start the neighbours may not know our subscribers yet: then the first step does not
        stall on them, nor does the first step after a resynchronisation (after a freeze the
        links come back with the neighbours' puts racing our re-declared subscriptions)."""
        if self.stopped is not None or self._plant_over():
            return True
        now = time.monotonic()
        waited_s = now - self.phase_since
        if self.phase is STATES:
            wait_s = self.startup_timeout_s if self.step is None else self.settings.step_timeout_s
            unseen = self._unseen_neighbours() if len(self.states) == len(self.ids) else []
            if waited_s >= wait_s and unseen:
                raise RunFailed(f"{self.name}: step 0: the liveliness of neighbour(s) {unseen} has not reached this "
                                f"process within {wait_s:g} s (are they connected to it?)")
            if waited_s >= wait_s:
                raise RunFailed(f"{self.name}: no state from the plant for step {self.step} within {wait_s:g} s "
                                f"(missing for {sorted(set(self.ids) - set(self.states))})")
            return False
        k, timeout = self.step, self.settings.step_timeout_s
        rejoining = (self.first and k > 0) or k == self.rejoin_step
        if rejoining and waited_s >= REJOIN_WAIT_S:
            self._complete_step()
            self._progress()
        elif waited_s >= timeout:
            missing = sorted({j for core in self.cores.values() for j in core.missing(k, self.expected[core.id])})
            raise RunFailed(f"{self.name}: step {k}: no sliding variable from neighbour(s) {missing} within {timeout:g} s")
        return False

    def _send_sliding(self, k: int) -> dict[int, list[int]]:
        """Phase 2: each s_i(k) (13), one put reaching every neighbour; returns, per follower, the
        neighbours taking part in the step (from the state's membership)."""
        expected = {}
        session = self.session
        for core in self.cores.values():
            state = self.states[core.id]
            sliding = core.sliding(k, state.time_s, state.position_m + state.velocity_m_s)
            _require_finite(core.id, k, "sliding variable s_i", sliding, state)
            if core.neighbour_ids:  # the sequence number is the step
                payload = self.last_sliding[core.id] = Sliding(core.id, k, state.time_s, k, sliding).encode()
                self.sliding_pubs[core.id].put(payload, timestamp=session.new_timestamp())
                core.messages_sent += 1
            expected[core.id] = core.expected(state.present)
        return expected

    def _send_controls(self, k: int, expected: dict[int, list[int]]) -> None:
        """Phase 4: each u_i(k) of (14)/(43), with what the plant records of the agent."""
        session = self.session
        for core in self.cores.values():
            thrust = core.control(k, expected[core.id])
            _require_finite(core.id, k, "thrust u_i", thrust, self.states[core.id])
            controller = core.controller
            core.messages_sent += 1
            self.control_pubs[core.id].put(
                Control(core.id, k, thrust, core.sliding_m, controller.network_output_m_s2, controller.weights_norm,
                        controller.nn_active,
                        core.messages_sent, self.rejections.total).encode(),
                timestamp=session.new_timestamp(),
            )

    def _advance(self, k: int) -> None:
        """Phase 5: the weight law (16) and the next step's preparation; W_i to the plant when due."""
        for core in self.cores.values():
            weights = core.advance(k)
            if weights is not None:
                self.checkpoint_pubs[core.id].put(Checkpoint(core.id, k + 1, weights).encode(),
                                                  timestamp=self.session.new_timestamp())
