"""The agent process: one or more followers' cores (``agents.core``) on the bus.

A process hosts K followers (``sff agent --id I [--id J ...]``; one by default). They share one
Zenoh session but talk to each other and to the plant only through the bus, as followers in
separate processes do. The step protocol - phases, what is sent again, whether the plant is
still there - is ``agents.stepping``, which this process feeds with what arrives and whose puts
it carries out. The process fetches the scenario and the run instance's nonce from the plant
(and, after a restart, each checkpoint), so the same command works on another machine; it
answers the plant's pings and its request for the link reports at the end. It exits when the
plant says the run is over, and with an error when the plant is gone.

Imports stay light (no numpy unless a link model draws random numbers, no numba, no pydantic):
a 100-follower swarm is 100 of these processes.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import time

import zenoh

from agents.config import ConfigError, follower_config, parse_scenario, run_settings
from agents.core import AgentCore
from agents.stepping import PLANT, PlantGone, Stepping
from bus.auth import NONCE_BYTES, REPLY, RunKey, new_nonce
from bus.inbox import Dispatcher, Event, Inbox, Rejections, Senders, reason_unusable
from bus.keys import Keys
from bus.messages import (
    LIVE_MAX_BYTES,
    PROTOCOL_VERSION,
    Batch,
    Checkpoint,
    LinkReport,
    MessageRejected,
    Ping,
    Pong,
    Sliding,
    State,
    Stop,
    decode_report_query,
    hex_field,
    protocol_attachment,
    protocol_fields,
)
from bus.ping import ANSWER, REACHABLE, UNANSWERED, ping
from bus.process import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, RunFailed, Terminated, id_list
from bus.protocol import Role, Row, dispatch_table, key_of, wildcard
from bus.query import first, query, replier_of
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
from bus.wiring import declare_receivers

log = logging.getLogger(__name__)

REFUSAL_GRACE_S = 3.0  # an unsigned refusal of our protocol version is believed if no signed answer comes meanwhile
MATCHING_POLL_S = 0.05
WATCH_POLL_S = 0.05  # how often the main thread looks at the plant while the callbacks step


class AgentHost:
    def __init__(
        self,
        follower_ids: list[int],
        run_id: str,
        connect: list[str],
        listen: list[str] | None = None,
        lease_s: float = 10.0,
        startup_timeout_s: float = 60.0,
        bare: bool = False,
        mode: str | None = None,
        zenoh_config: str | None = None,
        run_key: RunKey | None = None,
    ) -> None:
        # The mode: --mode, else the Zenoh config file's (a secured deployment's agents are
        # clients of the plant), else peer if it listens for its neighbours, else client: an agent
        # given only the plant's address is the plant's client, and the plant routes for it.
        listens = bool(listen) or bool(file_endpoints(zenoh_config, "listen", "peer"))
        mode = mode or file_setting(zenoh_config, "mode") or ("peer" if listens else "client")
        if mode not in ("peer", "client"):
            raise SessionError(f"--zenoh-config {zenoh_config} sets mode = {mode!r}; an agent is a peer or a client")
        self.ids = list(follower_ids)
        self.zenoh_config = zenoh_config
        self.run_key = run_key or RunKey(None)  # bound to the run instance once the plant has named it
        ids = self.ids
        self.name = ("follower " if len(ids) == 1 else "followers ") + id_list(ids, limit=3)
        self.keys = Keys(run_id)
        self.connect = connect
        self.listen = listen if listen is not None else []
        self.lease_s = lease_s
        self.startup_timeout_s = startup_timeout_s
        self.bare = bare
        self.mode = mode
        self.rejections = Rejections()
        self.senders = Senders()
        self.cores: dict[int, AgentCore] = {}
        self.dispatcher: Dispatcher | None = None  # set once the process steps
        self.stepping: Stepping | None = None
        # A process of several followers takes their States in one put per step and sends their
        # Controls in one (docs/PROTOCOL.md, "Batches"): the plant's messages per step scale with
        # the processes, not the followers.
        self.batched = len(self.ids) > 1
        self.restored: dict[int, int] = {}  # follower -> the step of the checkpoint its W_i was restored from
        self.role = Role.PROCESS if self.batched else Role.FOLLOWER
        self._handlers = dispatch_table(self, self.role, replies=(ANSWER, UNANSWERED))

    # -- events -------------------------------------------------------------------------
    def _handle(self, event: Event) -> None:
        """Every event, to its handler by name (``bus.protocol.dispatch_table``)."""
        unusable = reason_unusable(event)
        if unusable is not None:
            self.rejections.add(unusable, event.key)
            return
        try:
            self._handlers[event.kind](event)
        except MessageRejected as error:
            self.rejections.add(error, event.key)

    def on_sliding(self, event: Event) -> None:
        msg = Sliding.decode(event.payload)
        latency_s = (event.received_ns - event.timestamp.get_time_as_ntp64().as_nanos()) * 1e-9 \
            if event.timestamp is not None else 0.0
        self.stepping.on_sliding(self.keys.follower_in(event.key, "sliding"), msg, event.source,
                                 event.timestamp is not None, latency_s)

    def on_state(self, event: Event) -> None:
        self.stepping.on_state(self.keys.follower_in(event.key, "state"), State.decode(event.payload), event.payload,
                               event.source)

    def on_states(self, event: Event) -> None:
        """The plant's States of a step for our followers, in one put."""
        batch = Batch.decode(event.payload)
        for fid, payload in zip(batch.followers, batch.messages):
            self.stepping.on_state(fid, State.decode(payload), payload, event.source)

    def on_stop(self, event: Event) -> None:
        self.stepping.on_stop(Stop.decode(event.payload), event.source)

    def on_token(self, event: Event) -> None:
        alive = event.kind == "alive"
        if event.key == self.keys.alive_plant:
            self.stepping.on_token(None, alive)
            return
        j = self.keys.follower_in(event.key, "alive/agent")
        if j is None:
            raise MessageRejected("liveliness", f"a token on {event.key} names no follower exactly")
        self.stepping.on_token(j, alive)

    def on_answer(self, event: Event) -> None:
        """The plant's answer to our question on ``live`` (signed for it, or not: then it shows nothing)."""
        self.stepping.on_plant_answer(event.source if event.authentic else None)

    def on_unanswered(self, event: Event) -> None:
        self.stepping.on_plant_unanswered(event.payload == REACHABLE)

    # -- what this process puts (the stepping's port) ------------------------------------------
    def put_sliding(self, fid: int, payload: bytes) -> None:
        stamp = self.session.new_timestamp()
        self.sliding_pubs[fid].put(payload, timestamp=stamp)
        if fid in self.stepping.watchers:  # a neighbour hosted here: delivered here, as if it had come back
            now = stamp.get_time_as_ntp64().as_nanos()
            self._handle(Event("sliding", self.keys.sliding(fid), payload, stamp, now, self.zid))

    def put_control(self, fid: int, payload: bytes) -> None:
        self.control_pubs[fid].put(payload, timestamp=self.session.new_timestamp())

    def put_controls(self, controls: list[tuple[int, bytes]]) -> None:
        """A step's controls: one Batch for all when this process batches, else one put each."""
        if self.batched:
            self.controls_pub.put(Batch(*zip(*controls)).encode(), timestamp=self.session.new_timestamp())
        else:
            for fid, payload in controls:
                self.put_control(fid, payload)

    def put_checkpoint(self, fid: int, payload: bytes) -> None:
        self.checkpoint_pubs[fid].put(payload, timestamp=self.session.new_timestamp())

    def ping_plant(self) -> None:
        ping(self.session, self.inbox, self.run_key, "live", self.keys.live, b"", self.wake,
             max_bytes=LIVE_MAX_BYTES)

    def wake(self) -> None:
        if self.dispatcher is not None:
            self.dispatcher.wake()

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
            return EXIT_BAD_INPUT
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
            return EXIT_OK
        except (RunFailed, PlantGone) as failure:
            log.error("%s", failure)
            return EXIT_FAILED
        except ConfigError as error:
            log.error("%s, run %s: %s", self.name, self.keys.run_id, error)
            return EXIT_BAD_INPUT
        except (KeyboardInterrupt, Terminated):
            log.warning("%s interrupted at step %s", self.name, self.stepping.step if self.stepping else None)
            return EXIT_INTERRUPTED
        finally:
            close_session(session)

    def _locked(self):
        return self.dispatcher.lock if self.dispatcher is not None else contextlib.nullcontext()

    def answer_report(self, query) -> None:
        """The plant pings a follower (a Ping in the query's payload: it answers a Pong) or asks, at
        the end of the run, what it measured on its links. Only the run's own plant is answered."""
        challenge = self.run_key.allows(query)
        if challenge is None:
            return
        key = str(query.key_expr)
        fid = self.keys.follower_in(key, "report")
        core = self.cores.get(fid)
        stepping = self.stepping
        if core is None or stepping is None:
            return
        payload = query.payload.to_bytes() if query.payload is not None else b""
        with self._locked():
            try:
                request = decode_report_query(payload)
            except MessageRejected as error:
                self.rejections.add(error, key)
                return
            if isinstance(request, Ping):
                answer = Pong(fid, stepping.on_ping(fid, request.step), self.batched).encode()
            else:  # the plant wants what it does not hold of our links' records (all of it at the end)
                if request is not None:
                    for sender, received, delivered in request.held:
                        if sender in core.links:
                            core.links[sender].acknowledge(received, delivered)
                answer = LinkReport(fid, tuple(link.packed_report() for link in core.links.values()),
                                    json.dumps(stepping.events[fid])).encode()
        self.run_key.reply(query, self.keys.report(fid), answer, challenge)

    def _refuse_live_ids(self, session: zenoh.Session) -> None:
        """A follower runs once per run: if the plant (its ``live`` queryable) already counts one of
        ours as live - answered from a session of its own - refuse (ConfigError) before declaring
        anything, leaving the run undisturbed. (A stranger's token does not count: the plant counts
        only followers that answered it.) A follower whose process was just killed stays live for
        up to degraded.reconnect_s, so it is rechecked for a few seconds."""
        deadline = time.monotonic() + 3.0
        while True:
            challenge, attachment = self.run_key.query_attachment(self.keys.live)

            def ours_live(reply, challenge=challenge) -> set[int] | None:
                if reply.ok is None or not self._from_plant(reply, challenge):
                    return None
                try:
                    return {int(i) for i in json.loads(reply.ok.payload.to_string())} & set(self.ids)
                except (ValueError, TypeError):
                    return None

            live = first(query(session, "live", self.keys.live, attachment), ours_live) or set()
            if not live or time.monotonic() >= deadline:
                break
            time.sleep(0.25)
        if live:
            taken = ", ".join(str(fid) for fid in sorted(live))
            raise ConfigError(f"follower {taken} is already live in run {self.keys.run_id} (the plant counts it as "
                              f"live); this process leaves the run alone")

    def _restore_checkpoints(self, session: zenoh.Session) -> None:
        """A restarted follower takes its network weights W_i from the plant's last checkpoint."""
        handlers = {}
        for fid in self.ids:
            key = self.keys.checkpoint(fid)
            challenge, attachment = self.run_key.query_attachment(key)
            handlers[fid] = (challenge, query(session, "restore", key, attachment))
        for fid, (challenge, handler) in handlers.items():
            def checkpoint_of(reply, fid=fid, challenge=challenge) -> Checkpoint | None:
                if reply.ok is None or not self._from_plant(reply, challenge):
                    return None
                try:
                    checkpoint = Checkpoint.decode(reply.ok.payload.to_bytes())
                except MessageRejected as error:
                    self.rejections.add(error, self.keys.checkpoint(fid))
                    return None
                return checkpoint if checkpoint.sender == fid else None

            checkpoint = first(handler, checkpoint_of)
            if checkpoint is not None and self.cores[fid].controller.restore(checkpoint.weights):
                log.info("follower %d: restored W from the checkpoint of step %d", fid, checkpoint.step)
                self.restored[fid] = checkpoint.step

    def _from_plant(self, reply, challenge: bytes) -> bool:
        """Whether a reply comes from the run's plant (the session that sent the scenario) and is
        signed for our challenge."""
        return replier_of(reply) == self.senders.known.get(PLANT) and self.run_key.signed(reply.ok, challenge)

    def _fetch_scenario(self, session: zenoh.Session) -> dict:
        """Ask the plant's queryable for the run's scenario, retrying until the startup timeout.
        Each query carries a fresh challenge; a reply counts only if it is signed for it (in a keyed
        run) - checked before anything else of the reply is read. The reply names the run instance
        (its nonce), to which every later MAC of the run is bound."""
        deadline = time.monotonic() + self.startup_timeout_s
        unsigned: set[str] = set()  # sessions that answered without a valid MAC
        refusal, refused_at, versions = None, None, set()
        mismatch_at = None  # when a reply signed with another key came (a stranger's, or the plant's with another key)
        keyed = self.run_key.enabled
        while time.monotonic() < deadline:
            answers = {}  # replier session -> (nonce, scenario text); every reply, not Zenoh's consolidated one
            challenge = new_nonce()
            attachment = protocol_attachment(challenge=challenge)
            # Every reply is read (not the first valid one): two sessions answering as the plant are refused.
            for reply in query(session, "scenario", self.keys.scenario, attachment):
                if reply.ok is None:
                    text = reply.err.payload.to_string() if reply.err is not None else ""
                    if text.startswith("this plant speaks sff protocol") and refusal is None:
                        refusal, refused_at = text, time.monotonic()  # unsigned: believed only if nothing better comes
                    continue
                replier = str(reply.replier_id.zid)
                fields = protocol_fields(reply.ok.attachment)
                nonce = hex_field(fields, "nonce", NONCE_BYTES)
                text = reply.ok.payload.to_bytes()
                mac = hex_field(fields, "mac", 16)
                if keyed:
                    if nonce is None or not self.run_key.bound(nonce).check(self.keys.scenario, text, mac, REPLY,
                                                                            challenge):
                        unsigned.add(replier)
                        if mac is not None and mismatch_at is None:
                            mismatch_at = time.monotonic()
                        continue  # not this run's plant (or a plant without the run key): nothing else of it is read
                elif mac is not None:
                    raise ConfigError("the plant signs this run's messages with a run key and this agent has none: "
                                      "give it the plant's --run-key-file")
                if fields["version"] != str(PROTOCOL_VERSION):
                    if keyed:  # signed by this run's plant: it speaks another version
                        raise ConfigError(f"the plant speaks sff protocol {fields['version']}, this agent sff protocol "
                                          f"{PROTOCOL_VERSION}: use an sff of the plant's version")
                    versions.add(fields["version"])
                    continue
                if nonce is None:
                    unsigned.add(replier)
                    continue
                answers[replier] = (nonce, text.decode(errors="replace"))
            if len(answers) > 1:
                raise ConfigError(f"{len(answers)} sessions answer as the plant of this run ("
                                  f"{', '.join(sorted(z[:8] + '..' for z in answers))}): two plants share the run id, "
                                  f"or one is an impostor; this agent joins neither")
            if answers:
                (zid, (nonce, text)), = answers.items()
                self.senders.learn(PLANT, zid)
                self.run_key = self.run_key.bound(nonce)
                return parse_scenario(text)
            if refusal is not None and time.monotonic() - refused_at >= REFUSAL_GRACE_S:
                raise ConfigError(f"{refusal} (this agent speaks sff protocol {PROTOCOL_VERSION})")
            if mismatch_at is not None and time.monotonic() - mismatch_at >= REFUSAL_GRACE_S:
                raise ConfigError(f"the plant answering on {self.keys.scenario} signs with another run key than this "
                                  "agent's (--run-key-file, or SFF_RUN_KEY): give the plant and every agent the same key")
        connected = list(session.info.routers_zid()) + list(session.info.peers_zid())
        endpoints = self.connect + [e for e in file_endpoints(self.zenoh_config, "connect", self.mode)
                                    if e not in self.connect]
        if unsigned:
            raise ConfigError(f"{len(unsigned)} session(s) answered on {self.keys.scenario} without this run's key "
                              f"({', '.join(sorted(z[:8] + '..' for z in unsigned))}): give the plant and this agent "
                              "the same --run-key-file, or neither")
        if versions:
            raise ConfigError(f"the plant speaks sff protocol {', '.join(sorted(versions))}, this agent sff protocol "
                              f"{PROTOCOL_VERSION}: use an sff of the plant's version")
        why = ("is the run id right and its plant running?" if connected else
               "this session reached no other (is the endpoint right and reachable, and - with TLS or "
               "passwords - were its certificate and password accepted? the other side's log says)")
        raise ConfigError(f"no plant answered on {self.keys.scenario} within {self.startup_timeout_s:g} s "
                          f"(connect {endpoints}): {why}")

    def _declare(self, session: zenoh.Session) -> None:
        keys = self.keys
        self.session = session
        self.inbox = inbox = Inbox(session, self.run_key)
        self.stepping = stepping = Stepping(self.cores, self.settings, self, self.name, self.senders, self.rejections,
                                            lease_s=self.lease_s)
        for fid, step in self.restored.items():
            stepping.events[fid].append({"event": "restored", "checkpoint_step": step, "wall_time": time.time()})
        inbox.take_signals()  # a signal now ends the run at its next wait, never inside a compiled call
        # zenoh-python runs each callback on a thread of its own: as few callbacks as will do.
        self.zid = str(session.info.zid())
        self._entities = declare_receivers(session, inbox, self, self.role, keys.run_id, self._keys_of,
                                           stamp_arrival=("sliding",))
        self.sliding_pubs, self.control_pubs, self.checkpoint_pubs = {}, {}, {}
        publishers = {}
        if self.batched:  # one States put in and one Controls put out per step (the plant learns it from our Pongs)
            self.controls_pub = publishers["controls"] = declare_publisher(session, keys.controls(self.zid),
                                                                           run_key=self.run_key)
        for fid in self.cores:
            # One put reaches every neighbour in other processes; a neighbour hosted here has it
            # handed over in the process (put_sliding): nothing this process puts comes back into
            # its own callback channels, whose threads may be waiting for its lock.
            self.sliding_pubs[fid] = declare_publisher(session, keys.sliding(fid), remote_only=True, run_key=self.run_key)
            self.control_pubs[fid] = declare_publisher(session, keys.control(fid), run_key=self.run_key)
            self.checkpoint_pubs[fid] = declare_publisher(session, keys.checkpoint(fid), run_key=self.run_key)
            publishers[f"control:{fid}"] = self.control_pubs[fid]
        if self.on_declared is not None:
            self.on_declared()
        # Live only once every publisher to the plant reaches its subscriber: then step 0 loses
        # nothing. (Polled: a matching listener would hold a thread per publisher.) An s_i is held
        # until every neighbour's token has come instead (``Stepping``): its subscriptions came
        # before it, and a foreign neighbour whose law uses no s_j subscribes to none. Meanwhile the
        # plant must stay there.
        deadline = time.monotonic() + self.startup_timeout_s

        def declared() -> bool:
            if stepping.stopped is not None or stepping.tick():
                return True
            return not unmatched(publishers)

        def timed_out():
            hint = (" (a peer reaches only what it connects to: give --connect for the neighbours that listen, or "
                    "drop --listen to be the plant's client and let it route)" if self.mode == "peer" else "")
            raise RunFailed(f"{self.name}: startup: no subscriber for {sorted(publishers)[:10]} within "
                            f"{self.startup_timeout_s:g} s; are the neighbours and the plant running and connected?"
                            f"{hint}")

        inbox.serve(self._handle, declared, deadline - time.monotonic(), timed_out,
                    lambda: time.monotonic() + MATCHING_POLL_S)
        self.tokens = [session.liveliness().declare_token(keys.alive_agent(fid)) for fid in self.ids]
        stepping.live = True

    def _keys_of(self, r: Row) -> list[str]:
        """The keys of a row of the table this process takes in: its own followers' (``state``,
        ``report``), its own session's (``states``), the run's one (``stop``); for ``sliding``, in a
        graph, every follower's - only the graph neighbours are connected (peers do not route for
        each other), so one subscription hears exactly them: one callback thread, not one per
        neighbour - and behind a router, where a wildcard would bring every follower's s_i, each
        neighbour's it listens to."""
        run_id = self.keys.run_id
        if r.name == "sliding":
            if self.settings.topology == "graph":
                return [wildcard(r, run_id)]
            return [key_of(r, run_id, j) for j in self.stepping.watchers]
        if r.variable == "follower":
            return [key_of(r, run_id, fid) for fid in self.ids]
        if r.variable == "session":
            return [key_of(r, run_id, self.zid)]
        return [key_of(r, run_id)]

    def _loop(self) -> None:
        """Step after step until the plant's Stop. Each event is handled on the Zenoh thread that
        delivered it, and the step goes on from there (``Stepping.progress``); this thread is the
        stepping's watcher (``Stepping.tick``)."""
        stepping = self.stepping
        stepping.clock.excuse()
        stepping.phase_since = stepping.clock.now()
        gc.collect()
        gc.freeze()  # what start-up built is never collected: the collector looks at the step's objects only
        self.dispatcher = Dispatcher(self.inbox, self._handle, stepping.progress)
        self.dispatcher.watch(stepping.tick, WATCH_POLL_S)
