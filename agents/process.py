"""The agent process: one or more followers' cores (``agents.core``) on the bus.

A process hosts K followers (``sff agent --id I [--id J ...]``; one by default). They share one
Zenoh session but talk to each other and to the plant only through the bus, as followers in
separate processes do. The step protocol - phases, what is sent again, whether the plant is
still there - is ``agents.stepping``, which this process feeds with what arrives and whose puts
it carries out. The process fetches the scenario and the run instance's nonce from the plant
(and, after a restart, each checkpoint), so the same command works on another machine; it
answers the plant's pings and its request for the link reports at the end. It exits when the
plant says the run is over, and with an error when the plant is gone.

Imports stay light (no numpy unless a link model draws random numbers or a follower flies a navigation
filter, no numba, no pydantic):
a 100-follower swarm is 100 of these processes.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import time

import zenoh

from sff.agents.config import ConfigError, follower_config, run_settings
from sff.agents.core import AgentCore
from sff.agents.handshake import Handshake
from sff.agents.law import LawFailed
from sff.agents.stepping import PlantGone, Stepping
from sff.bus.auth import RunKey
from sff.bus.inbox import Dispatcher, Event, Inbox, Rejections, Senders, reason_unusable
from sff.bus.keys import Keys
from sff.bus.messages import (
    HELD_PREFIX,
    LIVE_MAX_BYTES,
    Batch,
    LinkReport,
    MessageRejected,
    Ping,
    Pong,
    Sliding,
    State,
    Stop,
    decode_report_query,
)
from sff.bus.ping import ANSWER, REACHABLE, UNANSWERED, ping
from sff.bus.process import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_LAW_FAILED,
    EXIT_OK,
    RunFailed,
    Terminated,
    id_list,
)
from sff.bus.protocol import Role, Row, dispatch_table, key_of, wildcard
from sff.bus.session import (
    AGENT_MAX_MESSAGE_BYTES,
    SessionError,
    declare_publisher,
    file_endpoints,
    file_setting,
    open_session,
    unmatched,
    wait_for_links,
)
from sff.bus.session import close as close_session
from sff.bus.wiring import declare_receivers

log = logging.getLogger(__name__)

MATCHING_POLL_S = 0.05
MAX_HELD_WORDS = 16  # sessions kept per neighbour as reading held Slidings (one a restart; beyond: strangers')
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
        # A process of several also puts its followers' s_i of a step in one Batch, for the processes
        # that take Batches: those whose Batch of s_j came here (docs/PROTOCOL.md, "Batches").
        self.batching_sessions: set[str] = set()
        self.held_seen: dict[int, bytes] = {}  # per neighbour, the last Batch of its held s_i that came
        self.holding: dict[int, set[str]] = {}  # neighbour J -> the sessions that said on held/J they read held Slidings
        self.sliding_puts = {"batches": 0, "in_batches": 0, "one_by_one": 0}  # of put_slidings: logged at the end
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
        latency_s = (event.received_ns - event.timestamp.get_time_as_ntp64().as_nanos()) * 1e-9 \
            if event.timestamp is not None else 0.0
        sender = self.keys.follower_in(event.key, "sliding")
        if event.payload[:2] == HELD_PREFIX:
            self._on_held_batch(sender, event, latency_s)
            return
        self.stepping.on_sliding(sender, Sliding.decode(event.payload), event.source, event.timestamp is not None,
                                 latency_s)

    def _on_held_batch(self, sender: int | None, event: Event, latency_s: float) -> None:
        """A Batch on ``sliding/J``: follower J's s_j of several steps, in step order, held and put
        together (docs/PROTOCOL.md, "Held Slidings"). Each is read as if it had come alone; the same
        Batch again (J's latest, put again) is ignored. Its session takes Batches."""
        if sender is not None and event.payload == self.held_seen.get(sender):
            self.senders.check(sender, event.source, "sliding")  # (a stranger's replay of it is refused)
            return
        batch = Batch.decode(event.payload)
        if any(fid != sender for fid in batch.followers):
            raise MessageRejected("batch", f"a batch on {event.key} names another follower than its key's")
        taken = self._take_slidings(batch, event, latency_s)
        if taken and event.source is not None and event.source == self.senders.known.get(sender):
            self.held_seen[sender] = event.payload  # (a replay under another session's id says nothing of that one)
            self._reads_held(sender, event.source)

    def on_slidings(self, event: Event) -> None:
        """Another process's s_i of a step, in one put on the key of its own session: each is read as
        if it had come on its follower's key (``sliding/I``) from that session, and refused, or
        ignored, as it would have been there. The followers this process has no use for are skipped
        unread."""
        source = event.source
        if source is None or self.keys.session_in(event.key, "slidings") != source:
            raise MessageRejected("batch", f"a batch on {event.key} from session {str(source)[:8]}..")
        batch = Batch.decode(event.payload)
        self.batching_sessions.add(source)  # it takes Batches: what its neighbours here send it can go in ours
        self._take_slidings(batch, event, (event.received_ns - event.timestamp.get_time_as_ntp64().as_nanos()) * 1e-9)

    def _take_slidings(self, batch: Batch, event: Event, latency_s: float) -> int:
        """Each Sliding of a Batch, read as if it had come alone on its follower's key from the
        Batch's session (a refusal counted, as there); a follower this process has no use for is
        skipped unread. Returns how many were taken."""
        stepping, rejections = self.stepping, self.rejections
        watchers, followers, stamped = stepping.watchers, self.run_followers, event.timestamp is not None
        taken = 0
        for fid, payload in zip(batch.followers, batch.messages):
            if fid not in watchers and fid in followers:
                continue  # a neighbour of another process's
            try:
                stepping.on_sliding(fid, Sliding.decode(payload), event.source, stamped, latency_s)
                taken += 1
            except MessageRejected as error:
                rejections.add(error, event.key)
        return taken

    def on_held(self, event: Event) -> None:
        """A neighbour's word, on its ``held/J``, that its process reads held Slidings: its payload is
        that process's session id, which the run key's MAC covers (a timestamp's id does not). A
        follower here may hold its own for J while J speaks from that session (docs/PROTOCOL.md,
        "Held Slidings")."""
        j, source = self.keys.follower_in(event.key, "held"), event.source
        if j not in self.stepping.watchers:
            raise MessageRejected("held", f"a word on {event.key}, which names no neighbour here")
        if source is None or event.payload != source.encode():
            raise MessageRejected("held", f"a word on {event.key} naming another session than its sender's")
        self._reads_held(j, source)  # (held for only while J's Slidings come from it: ``holds``)

    def _reads_held(self, j: int, source: str) -> None:
        """Session ``source`` reads held Slidings for neighbour j. Every such session is kept - a
        replay of a word J's earlier session said must not hide its present one's - up to a few."""
        sessions = self.holding.setdefault(j, set())
        if len(sessions) < MAX_HELD_WORDS:
            sessions.add(source)

    def _say_reads_held(self, j: int) -> None:
        """Neighbour j's token appeared: its subscriptions came before it, so it hears us now. On
        held/I of each follower here that has it as neighbour: its process reads held Slidings."""
        stamp = self.session.new_timestamp()
        for core in self.stepping.watchers.get(j, ()):
            pub = self.held_pubs.get(core.id)
            if pub is not None:
                pub.put(self.zid.encode(), timestamp=stamp)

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
        if alive and self.held_pubs:
            self._say_reads_held(j)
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
        self._hand_over(fid, payload, stamp)

    def _hand_over(self, fid: int, payload: bytes, stamp) -> None:
        """Follower fid's s_i to its neighbours hosted here, as if it had come back."""
        if fid in self.stepping.watchers:
            now = stamp.get_time_as_ntp64().as_nanos()
            self._handle(Event("sliding", self.keys.sliding(fid), payload, stamp, now, self.zid))

    def put_slidings(self, slidings: list[tuple[int, bytes]]) -> None:
        """A step's s_i. From a process that batches them: in one Batch on ``slidings/<Z>`` each s_i
        whose neighbours elsewhere are all in processes that take Batches (the session that speaks
        for each is one whose Batch came here), on ``sliding/I`` any other; none for a follower whose
        neighbours are all hosted here. Each s_i goes once, in one form, through each receiver's
        link model as before. The Batch goes every step, empty or not: it tells the other processes
        that this one takes Batches."""
        if self.slidings_pub is None:
            for fid, payload in slidings:
                self.put_sliding(fid, payload)
            return
        known, batching, away, session = self.senders.known, self.batching_sessions, self.neighbours_away, self.session
        followers, payloads = [], []
        stamp = session.new_timestamp()
        for fid, payload in slidings:
            elsewhere = away[fid]
            if not elsewhere:
                continue
            if all(known.get(j) in batching for j in elsewhere):
                followers.append(fid)
                payloads.append(payload)
            else:
                self.sliding_pubs[fid].put(payload, timestamp=session.new_timestamp())
        self.slidings_pub.put(Batch(tuple(followers), tuple(payloads)).encode(), timestamp=stamp)
        puts = self.sliding_puts
        puts["batches"] += 1
        puts["in_batches"] += len(followers)
        puts["one_by_one"] += len(slidings) - len(followers)
        for fid, payload in slidings:
            self._hand_over(fid, payload, stamp)

    def holds(self, fid: int) -> bool:
        """Whether follower fid may hold its s_i for a Batch of several steps on ``sliding/I``: the run
        holds Slidings, this process hosts it alone, and every neighbour's session reads them."""
        if self.hold_steps == 1:
            return False
        known, holding = self.senders.known, self.holding
        return all(known.get(j) in holding.get(j, ()) for j in self.neighbours_away[fid])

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
                                   max_message_bytes=AGENT_MAX_MESSAGE_BYTES, wait_for_peers=False)
        except SessionError as error:
            hint = (f" within {self.startup_timeout_s:g} s (--startup-timeout-s): a client needs the plant's or a "
                    "router's endpoint; is it right and reachable, and - with TLS or passwords - were this "
                    "session's certificate and password accepted? the other side's log says") \
                if self.mode == "client" else ""
            log.error("%s: %s%s", self.name, error, hint)
            return EXIT_BAD_INPUT
        try:
            if self.mode == "peer":  # (a client's open waited for its router)
                wait_for_links(session, self.connect)
            handshake = Handshake(session, self.keys, self.run_key, self.senders, self.rejections, self.ids,
                                  self.startup_timeout_s, self.connect, self.zenoh_config, self.mode)
            data = handshake.fetch_scenario()
            self.run_key = handshake.run_key  # bound to the run instance the plant named
            settings = run_settings(data)
            # In a star the plant is a router and routes only for clients; in a graph a client
            # reaches its neighbours through the session it connects to (the plant or a router).
            if settings.topology == "star" and self.mode != "client":
                raise ConfigError("the run's bus.topology is 'star': start its agents with --mode client "
                                  f"(this one: --mode {self.mode})")
            for fid in self.ids:
                self.cores[fid] = AgentCore(follower_config(data, fid), settings, bare=self.bare)
            self.settings = settings
            handshake.refuse_live_ids()
            self.restored = handshake.restore_checkpoints({fid: core.controller for fid, core in self.cores.items()})
            self._declare(session)
            self._loop()
            return EXIT_OK
        except LawFailed as failure:  # the launcher stops the run at once, with this line and the traceback
            log.error("%s\n%s", failure, failure.traceback)
            return EXIT_LAW_FAILED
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
        self.run_followers = set(self.settings.follower_ids)
        self.neighbours_away = {fid: [j for j in core.neighbour_ids if j not in self.cores]  # whose s_j come over the bus
                                for fid, core in self.cores.items()}
        # Two phases: the s_j(k - 1) a step takes came before its State(k), nearly always; they wait in
        # Zenoh's channel for the State's callback instead of waking a thread each (``Inbox.defer``).
        deferred = ("sliding", "slidings", "held") if stepping.two_phase else ()
        self.hold_steps = 1 if self.batched else self.settings.sliding_hold_steps  # (held Slidings: a follower alone)
        self._entities = declare_receivers(session, inbox, self, self.role, keys.run_id, self._keys_of,
                                           stamp_arrival=("sliding", "slidings"), deferred=deferred)
        self.sliding_pubs, self.control_pubs, self.checkpoint_pubs = {}, {}, {}
        publishers = {}
        self.slidings_pub = None
        # In a run that holds Slidings every process says on held/I, for each follower I it hosts, that
        # it reads them (its session id, whenever a neighbour's token appears); a process of one
        # follower holds its own where it may.
        self.held_pubs = {fid: declare_publisher(session, keys.held(fid), remote_only=True, run_key=self.run_key)
                          for fid in self.cores if self.settings.sliding_hold_steps > 1}
        if self.batched:  # one States put in and one Controls put out per step (the plant learns it from our Pongs)
            self.controls_pub = publishers["controls"] = declare_publisher(session, keys.controls(self.zid),
                                                                           run_key=self.run_key)
            if self.settings.batch_sliding:  # remote only: nothing this process puts comes back into its callbacks
                self.slidings_pub = declare_publisher(session, keys.slidings(self.zid), remote_only=True,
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
        if r.name == "slidings":  # any process's: which processes host our neighbours is learnt from their Batches
            return [wildcard(r, run_id)]
        if r.name == "held":  # whether the neighbours read held Slidings: only a process that holds asks
            return [key_of(r, run_id, j) for j in self.stepping.watchers] if self.hold_steps > 1 else []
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
        self.dispatcher = Dispatcher(self.inbox, self._handle, stepping.progress, stepping.awaiting_neighbours)
        self.dispatcher.watch(stepping.tick, WATCH_POLL_S)
        if self.hold_steps > 1:
            held = stepping.held_puts
            log.info("%s: %d s_i went in %d held Batches (of up to %d steps)", self.name, held["in_batches"],
                     held["batches"], self.hold_steps)
        if self.slidings_pub is not None:
            puts = self.sliding_puts
            log.info("%s: %d s_i went in %d Batches, %d one by one or to this process's own", self.name,
                     puts["in_batches"], puts["batches"], puts["one_by_one"])
