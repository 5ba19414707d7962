"""The plant process: the lockstep clock of a run, on the bus.

Step k (t_k = k dt) as the plant sees it:
0. have the launcher carry out the faults scheduled for this step;
1. publish the state of every follower taking part (k, t_k, q_i, v_i, and who takes part);
2. wait for the control of every follower taking part;
3. apply the degraded policy to the followers whose control did not come, apply the thrust
   limit, record step k, integrate (1) to t_{k+1} with the thrust held (one compiled call,
   plant.stepper).
Who takes part, who is gone and why, when a step begins and what is sent again is the policy of
``plant.lockstep``, which this process only feeds: liveliness hints, controls, the answers to
its pings (``bus.ping``) and the watcher's looks. Before step 0 it waits until every follower
has answered from a session of its own and every state publisher has matched.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import signal
import time
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from sff.bus.auth import REPLY, RunKey, new_nonce
from sff.bus.inbox import UNSIGNED, Dispatcher, Event, Inbox, Rejections, reason_unusable
from sff.bus.keys import Keys
from sff.bus.messages import (
    PROTOCOL_PREFIX,
    PROTOCOL_VERSION,
    SCENARIO_JSON,
    Batch,
    Checkpoint,
    Control,
    LinkReport,
    MessageRejected,
    Ping,
    Pong,
    Progress,
    ReportRequest,
    State,
    Stop,
    hex_field,
    protocol_attachment,
    protocol_fields,
    scenario_as_json,
)
from sff.bus.phases import latency_to, sliding_hold_steps, step_phases
from sff.bus.ping import ANSWER, REACHABLE, UNANSWERED, ping
from sff.bus.process import RunFailed, RunStatus, Terminated, exit_code_of, id_list
from sff.bus.protocol import FAULT_TIMEOUT_S, REPORT_TIMEOUT_S, Role, dispatch_table
from sff.bus.query import ask, first, query, replier_of
from sff.bus.session import AGENT_MAX_MESSAGE_BYTES, declare_publisher, open_session, unmatched
from sff.bus.session import close as close_session
from sff.bus.wiring import declare_receivers
from sff.plant.lockstep import ACCEPTED, LIVE, Limits, Lockstep, ScheduledFault
from sff.plant.report import write_run_report
from sff.plant.results import DiskFull
from sff.plant.safety import EVENTS_LISTED, KeepOutMonitor, pair_name
from sff.plant.settings import PlantSettings

if TYPE_CHECKING:
    from sff.plant.core import PlantCore
    from sff.plant.links import LinkSeries
    from sff.plant.recorder import Recorder

log = logging.getLogger(__name__)

PROGRESS_INTERVAL_S = 0.2
DEPARTURE_TIMEOUT_S = 3.0
MATCHING_POLL_S = 0.05
WATCH_POLL_S = 0.05  # how often the main thread looks at the deadlines while the callbacks step
LINK_REPORT = "link_report"  # the event of an answer to a ReportRequest
LINK_FLUSH_S = 0.5  # link reports reach the disk at most this long after they came (a burst: once per this)
LINK_CHUNK_ROWS = 1 << 16  # HDF5 chunk of the links' table (512 KiB of float64; a short run's: its length)


def scheduled_faults(settings: PlantSettings) -> list[ScheduledFault]:
    dt = settings.dt_s
    return [ScheduledFault(n, f.kind, f.follower, round(f.at_s / dt),
                           round(f.until_s / dt) if f.kind == "freeze" else None)
            for n, f in enumerate(settings.faults)]


def lockstep_limits(settings: PlantSettings) -> Limits:
    s = settings
    return Limits(dt_s=s.dt_s, steps=s.steps, step_timeout_s=s.step_timeout_s, freeze_limit_s=s.freeze_limit_s,
                  reconnect_s=s.reconnect_s, on_loss=s.on_loss, real_time_factor=s.real_time_factor,
                  realtime=s.realtime, thrust_policy=s.degraded_thrust, rejoin_timeout_s=s.startup_timeout_s)


class PlantProcess:
    """The plant process's adapter: Zenoh in and out, the policy (``Lockstep``) and the numeric
    core (``PlantCore``) in between. It is the policy's ``Port``."""

    def __init__(
        self,
        settings: PlantSettings,
        scenario_text: str,
        run_dir: Path,
        run_id: str,
        listen: list[str],
        connect: list[str] | None = None,
        bare: bool = False,
        warnings: list[str] | None = None,
        zenoh_config: Path | None = None,
        run_key: RunKey | None = None,
        nonce: bytes | None = None,
    ) -> None:
        self.settings = settings
        # Every MAC of the run binds this instance (bus.auth): a fresh nonce, or the launcher's.
        self.nonce = nonce or new_nonce()
        self.run_key = (run_key or RunKey(None)).bound(self.nonce)
        self.zenoh_config = zenoh_config
        self.warnings = list(warnings or [])  # the start-up checks' findings (scenarios.spec.checks), for the summary
        self.scenario_text = scenario_text
        self.scenario_bytes = scenario_text.encode()
        # Two phases or three (docs/PROTOCOL.md, "The step cycle"): each agent decides it with the
        # same function from the same resolved scenario; the plant's own step is the same either
        # way (State out, every Control in), it only says which in summary.json.
        data = tomllib.loads(scenario_text)
        self.phases, self.phases_reason = step_phases(data)
        self.sliding_hold_steps = sliding_hold_steps(data)  # ... and for how many steps an agent may hold its s_i
        self.scenario_json = scenario_as_json(data)  # for agents that ask for it (answer_scenario)
        self.run_dir = Path(run_dir)
        self.keys = Keys(run_id)
        self.listen = listen
        self.connect = connect or []
        self.bare = bare
        self.ids = settings.follower_ids
        self.index = {fid: i for i, fid in enumerate(self.ids)}
        self.core: PlantCore | None = None  # built once the session listens (load_numeric_core)
        self.lockstep = Lockstep(self.ids, lockstep_limits(settings), self, scheduled_faults(settings))
        self.counters: dict[int, dict[str, int]] = {}
        self.rejections = Rejections()
        self.stepping_time_s = 0.0
        self.checkpoints: dict[int, tuple[int, bytes]] = {}  # follower -> (step, payload) of its newest checkpoint
        self.previous_checkpoints: dict[int, tuple[int, bytes]] = {}  # ... and of the one before it
        # follower -> (the step of its scheduled kill, the checkpoint a restart gets): fixed by the schedule
        self.restore_checkpoints: dict[int, tuple[int, tuple[int, bytes] | None]] = {}
        self.report_limit = LinkReport.size_limit(settings.steps, max(len(f.neighbours) for f in settings.followers))
        self.recorder: Recorder | None = None
        self.link_series: LinkSeries | None = None
        self.agent_events: dict[str, list] = {}  # each follower's view of its neighbours (from its link reports)
        self.dispatcher: Dispatcher | None = None
        self._published_step = -1
        self._next_progress = 0.0
        self.link_report_steps = settings.link_report_steps
        self.batching: dict[int, str] = {}  # follower -> the session that asked for its States in Batches
        self.batch_pubs: dict = {}  # session -> its Batch publisher (states/<session>)
        self.puts = {"state_batches": 0, "states_one_by_one": 0}  # what publish_states put
        self._handlers = dispatch_table(self, Role.PLANT, replies=(ANSWER, UNANSWERED, LINK_REPORT))
        self.reported_at_end: set[int] = set()  # followers whose own process answered the last report query
        # What the run's life sets, each once: the session and what is declared on it, the clocks of
        # the stepping, whether the disk filled.
        self.session: zenoh.Session | None = None
        self.inbox: Inbox | None = None
        self._entities: list = []
        self.state_pubs: list = []
        self.progress_pub = self.stop_pub = self.token = None
        self.started = 0.0  # monotonic, when run() began
        self.wall_start = 0.0  # perf_counter, when step 0 began
        self.startup_time_s: float | None = None
        self.step0_wall_time: float | None = None
        self.disk_full = False
        self.keep_out = None  # the live keep-out check (plant.safety), if the scenario has one
        if settings.keep_out_m is not None and not bare:
            self.keep_out = KeepOutMonitor(settings.keep_out_m, self.ids)
        self.keep_out_events = 0  # violations seen (the first EVENTS_LISTED named among the events)

    @property
    def steps_done(self) -> int:
        return self.lockstep.steps_done

    # -- events -------------------------------------------------------------------------
    def _handle(self, event: Event) -> None:
        """Every event, to its handler by name (``bus.protocol.dispatch_table``)."""
        unusable = reason_unusable(event)
        if unusable is not None:
            self.rejections.add(unusable, event.key)
            return
        self._handlers[event.kind](event)

    def _sender(self, event: Event, kind: str, claimed: int) -> int:
        """The follower a message speaks for: the one its key names, which must be the one the
        message says sent it and a follower of this run (its session is the lockstep's to check)."""
        fid = self.keys.follower_in(event.key, kind)
        if fid != claimed or fid not in self.index:
            raise MessageRejected(kind, f"sender {claimed} does not match key {event.key}")
        return fid

    def on_token(self, event: Event) -> None:
        fid = self.keys.follower_in(event.key, "alive/agent")
        if fid not in self.index:
            self.rejections.add(MessageRejected("liveliness", f"a token on {event.key} names no follower of "
                                                "this run exactly"), event.key)
            return
        self.lockstep.on_token(fid, event.kind == "alive")

    def on_control(self, event: Event) -> None:
        lockstep = self.lockstep
        try:
            msg = Control.decode(event.payload)
            self._sender(event, "control", msg.sender)
            verdict = lockstep.check_control(msg.sender, msg.step, event.source, event.payload)
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        if verdict is ACCEPTED:
            i = self.index[msg.sender]
            self.core.set_control(i, msg.thrust_n, msg.sliding_m, msg.network_output_m_s2, msg.weights_norm,
                                  msg.nn_active, msg.covariance and (msg.position_estimate_m, msg.velocity_estimate_m_s,
                                                                     msg.covariance))
            self.counters[msg.sender] = {"messages_sent": msg.messages_sent, "messages_rejected": msg.messages_rejected}
            lockstep.control_received(i)

    def on_controls(self, event: Event) -> None:
        """A process's Controls of a step in one Batch, on the key of its own session: each is read
        as if it had come on its follower's key from that session."""
        try:
            if self.keys.session_in(event.key, "controls") != event.source:
                raise MessageRejected("batch", f"a batch on {event.key} from session {str(event.source)[:8]}..")
            batch = Batch.decode(event.payload)
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        for fid, payload in zip(batch.followers, batch.messages):
            self.on_control(event._replace(kind="control", key=self.keys.control(fid), payload=payload))

    def on_unanswered(self, event: Event) -> None:
        """A ping got no valid answer."""
        fid = self.keys.follower_in(event.key, "report")
        if fid in self.index:
            self.lockstep.on_unanswered(fid, reachable=event.payload == REACHABLE)

    def on_answer(self, event: Event) -> None:
        """A ping's answer (a Pong signed for its challenge)."""
        fid = self.keys.follower_in(event.key, "report")
        if fid not in self.index:
            return
        try:
            pong = Pong.decode(event.payload)
            if pong.sender != fid:
                raise MessageRejected("pong", f"the answer of {pong.sender} on follower {fid}'s key")
            refusal = self.lockstep.on_pong(fid, event.source, pong.state_step)
            if refusal is not None:
                raise MessageRejected("pong", refusal)
            self._batch(fid, event.source if pong.batched else None)
        except MessageRejected as error:
            self.rejections.add(error, event.key)

    def on_checkpoint(self, event: Event) -> None:
        """W_i from an agent: kept if it is newer than the one held (checkpoints only move forward:
        a replayed old one cannot be handed to a restarted follower)."""
        try:
            msg = Checkpoint.decode(event.payload)
            self._sender(event, "checkpoint", msg.sender)
            member = self.lockstep.members[msg.sender]
            if event.source is None or event.source != member.session:
                raise MessageRejected("checkpoint", f"not from the session of follower {msg.sender}")
            held = self.checkpoints.get(msg.sender)
            if held is not None and msg.step <= held[0]:
                raise MessageRejected("checkpoint", f"step {msg.step} is not after the checkpoint held (step {held[0]})")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        if held is not None:
            self.previous_checkpoints[msg.sender] = held
        self.checkpoints[msg.sender] = (msg.step, event.payload)
        pinned = self.restore_checkpoints.get(msg.sender)
        if pinned is not None and msg.step > pinned[0]:  # a restarted process's own: the pin is done with
            del self.restore_checkpoints[msg.sender]
        self.lockstep.on_heard(msg.sender, event.source)

    def _pin_checkpoint(self, fid: int, kill_step: int) -> None:
        """A scheduled kill at ``kill_step``: the checkpoint its restart gets is the newest of step
        kill_step - 1 or before, whatever else was on its way. (W_i of step c is put after u_i(c - 1),
        so it has come before the kill at kill_step >= c + 1 can begin; one of step kill_step may or
        may not have come.)"""
        held = [c for c in (self.checkpoints.get(fid), self.previous_checkpoints.get(fid))
                if c is not None and c[0] <= kill_step - 1]
        self.restore_checkpoints[fid] = (kill_step, max(held, default=None, key=lambda c: c[0]))

    def _request_link_reports(self, step: int) -> None:
        """Ask every live follower for its links' records beyond what results.h5 holds (the answers
        come as LINK_REPORT events): the agents keep no more than a few periods of them."""
        series = self.link_series
        if series is None:
            return
        for m in self.lockstep.by_index:
            if m.status is LIVE:
                payload = ReportRequest(step, series.held(m.id, m.session)).encode()
                ping(self.session, self.inbox, self.run_key, "report", self.keys.report(m.id), payload,
                     self.wake, kinds=(LINK_REPORT, None), max_bytes=self.report_limit)

    def on_link_report(self, event: Event) -> None:
        fid = self.keys.follower_in(event.key, "report")
        if fid in self.index:
            try:
                self._take_link_report(fid, event.source, event.payload)
            except MessageRejected as error:
                self.rejections.add(error, event.key)

    def _take_link_report(self, fid: int, source: str | None, payload: bytes) -> None:
        """Append a follower's link report (signed for our query) to results.h5 - only its own
        process's (a stranger's session is refused) - and keep its view of its neighbours."""
        known = self.lockstep.members[fid].session
        if known is None:
            return  # a follower that never joined (a failed start-up) has nothing to report
        if source != known:
            raise MessageRejected("link_report", f"answered by session {str(source)[:8]}.., not follower {fid}'s")
        report = LinkReport.decode(payload, self.report_limit)
        if report.receiver != fid:
            raise MessageRejected("link_report", f"the report of {report.receiver} on follower {fid}'s key")
        if self.link_series is not None:
            self.link_series.take(report, source)
            self._flush_links(every_s=LINK_FLUSH_S)
        self.agent_events[str(fid)] = json.loads(report.events)

    def _flush_links(self, every_s: float = 0.0) -> None:
        """Append the link records taken since the last flush to results.h5 (all links' in one
        write per series), if the last flush is ``every_s`` old."""
        if self.link_series is not None:
            try:
                self.link_series.flush(every_s)
            except OSError as error:  # HDF5 could not write (the disk): the run stops as on a full disk
                raise DiskFull(f"results.h5: the links' records could not be written ({error})") from None

    def _locked(self):
        return self.dispatcher.lock if self.dispatcher is not None else contextlib.nullcontext()

    def answer_live(self, query) -> None:
        """Which followers are live (confirmed by their own sessions): an agent checks that its id
        is not taken before it joins, and asks it to learn whether the plant is still there."""
        challenge = self.run_key.allows(query)
        with self._locked():
            live = [m.id for m in self.lockstep.by_index if m.status is LIVE]
        payload = json.dumps(live).encode()
        if challenge is not None:
            self.run_key.reply(query, self.keys.live, payload, challenge)
        else:  # an observer without the key (sff watch): answered all the same, unbound
            self.run_key.reply(query, self.keys.live, payload, b"")

    def answer_checkpoint(self, query) -> None:
        """A restarted agent asks for its last checkpoint (nothing is answered before the first)."""
        challenge = self.run_key.allows(query)
        if challenge is None:
            return  # W_i goes to the run's own processes only
        fid = self.keys.follower_in(str(query.key_expr), "checkpoint")
        with self._locked():
            pinned = self.restore_checkpoints.get(fid)
            held = pinned[1] if pinned is not None else self.checkpoints.get(fid)
        if held is not None:
            self.run_key.reply(query, self.keys.checkpoint(fid), held[1], challenge)

    def answer_scenario(self, query: zenoh.Query) -> None:
        """The resolved scenario and the run instance's nonce, signed for the query's challenge, to
        an agent that speaks this plant's protocol version; to any other an error naming both
        versions (docs/PROTOCOL.md, "Versions")."""
        fields = protocol_fields(query.attachment)
        version = fields["version"]
        if version != str(PROTOCOL_VERSION):
            refusal = (f"this plant speaks sff protocol {PROTOCOL_VERSION}; the query named protocol {version} "
                       f"(attachment {PROTOCOL_PREFIX}N): the agent is refused")
            with self._locked():
                self.rejections.add(MessageRejected("protocol", refusal), str(query.key_expr))
            query.reply_err(refusal.encode())
            return
        challenge = hex_field(fields, "challenge", 16) or b""
        json_asked = hex_field(fields, "format", len(SCENARIO_JSON)) == SCENARIO_JSON and self.scenario_json is not None
        text = self.scenario_json if json_asked else self.scenario_bytes
        mac = self.run_key.sign(self.keys.scenario, text, REPLY, challenge)
        query.reply(self.keys.scenario, text, attachment=protocol_attachment(nonce=self.nonce, mac=mac))

    def _batch(self, fid: int, source: str | None) -> None:
        """Follower fid's process (session ``source``) takes its States in Batches (None: one by one)."""
        if source is None:
            self.batching.pop(fid, None)
            return
        self.batching[fid] = source
        if source not in self.batch_pubs:
            self.batch_pubs[source] = declare_publisher(self.session, self.keys.states(source), run_key=self.run_key)

    # -- the policy's port ----------------------------------------------------------------
    def publish_states(self, step: int, membership: bytes, indices) -> None:
        t = step * self.settings.dt_s
        session, core, pubs = self.session, self.core, self.state_pubs
        batching, members, batches, puts = self.batching, self.lockstep.by_index, {}, self.puts
        for i in indices:
            q, v = core.state(i)
            payload = State(step, t, q, v, membership).encode()
            member = members[i]
            source = batching.get(member.id)
            if source is not None and source == member.session:
                followers, payloads = batches.setdefault(source, ([], []))
                followers.append(member.id)
                payloads.append(payload)
            else:
                pubs[i].put(payload, timestamp=session.new_timestamp())
                puts["states_one_by_one"] += 1
        for source, (followers, payloads) in batches.items():
            publisher = self.batch_pubs[source]
            if publisher.matching_status.matching:
                publisher.put(Batch(tuple(followers), tuple(payloads)).encode(), timestamp=session.new_timestamp())
                puts["state_batches"] += 1
            else:  # its subscription has not reached us yet: one by one, as to any follower
                for fid, payload in zip(followers, payloads):
                    pubs[self.index[fid]].put(payload, timestamp=session.new_timestamp())
                puts["states_one_by_one"] += len(followers)
        if step == self._published_step:
            return  # the same step again (a new membership, or a state lost on the way)
        self._published_step = step
        if self.recorder is not None:
            self.recorder.flush_if_due()  # HDF5 block write while the agents work on step k
        if self.link_series is not None and self.link_series.unwritten:
            self._flush_links(every_s=LINK_FLUSH_S)  # the last answers of a burst, once it is LINK_FLUSH_S old
        if self.link_report_steps and step and step % self.link_report_steps == 0:
            self._request_link_reports(step)
        now = time.perf_counter()
        if now >= self._next_progress:
            self.progress_pub.put(self._progress_message(step, t).encode())
            self._next_progress = now + PROGRESS_INTERVAL_S

    def integrate(self, step: int, received: np.ndarray) -> None:
        entered = self.keep_out.look(step, self.core.q) if self.keep_out is not None else ()  # the states recorded now
        self.core.step(step, received, None if self.recorder is None else self.recorder.next_record())
        if self.recorder is not None:
            self.recorder.commit()
        self.stepping_time_s = time.perf_counter() - self.wall_start
        if entered:
            self._keep_out_violated(step, entered)

    def _keep_out_violated(self, step: int, entered: list[dict]) -> None:
        """Pairs within the keep-out for the first time at ``step`` (recorded): an event each (the
        first EVENTS_LISTED pairs of the run), and with on_violation = "fail" the run's end."""
        keep_out_m = self.keep_out.keep_out_m
        for violation in entered[: max(0, EVENTS_LISTED - self.keep_out_events)]:
            self.lockstep.note("keep_out_violation", keep_out_m=keep_out_m, **violation)
        self.keep_out_events += len(entered)
        if self.settings.on_violation == "fail":
            first = entered[0]
            raise RunFailed(f"step {step} ({step * self.settings.dt_s:g} s): {pair_name(first['pair'])} are "
                            f"{first['distance_m']:.4g} m apart, within the keep-out of {keep_out_m:g} m "
                            "(safety.on_violation = \"fail\")")

    def keep_out_reason(self) -> str | None:
        """Why the result is degraded by the keep-out (on_violation = "degrade"), or None."""
        first = self.keep_out.first if self.keep_out is not None else None
        if first is None or self.settings.on_violation != "degrade":
            return None
        return (f"keep-out violated (safety.on_violation = \"degrade\"): {pair_name(first['pair'])} came within "
                f"{self.keep_out.keep_out_m:g} m at step {first['step']} ({first['step'] * self.settings.dt_s:g} s, "
                f"{first['distance_m']:.4g} m apart); {len(self.keep_out.seen)} pair(s) in all, summary.json safety")

    def ping(self, follower_ids, step: int) -> None:
        payload = Ping(step).encode()
        for fid in follower_ids:
            ping(self.session, self.inbox, self.run_key, "ping", self.keys.report(fid), payload, self.wake)

    def execute_fault(self, number: int, phase: str) -> float:
        """Have the launcher carry out fault ``number`` now, at this step; when it did (wall time).
        A fault nobody carried out fails the run naming it: a run with its faults is a test, and one
        without them is not the test the scenario asks for."""
        fault = self.settings.faults[number]
        key = self.keys.fault(f"{number}-{phase}")

        def executed_at(reply, challenge: bytes) -> float | None:
            if reply.ok is None or not self._signed_reply(reply.ok, "fault", challenge):
                return None
            try:
                return float(json.loads(reply.ok.payload.to_string())["executed_wall_time"])
            except (ValueError, KeyError, TypeError):
                return None

        def attempt():
            challenge, attachment = self.run_key.query_attachment(key)
            return attachment, lambda reply: executed_at(reply, challenge)

        # Asked until the launcher answers: a fault early in the run can come before the launcher's
        # session has joined (its queryable then matches nothing, and a query comes back at once).
        executed = ask(self.session, "fault", key, attempt, FAULT_TIMEOUT_S)
        if executed is None:
            who = f" of follower {fault.follower}" if fault.follower is not None else ""
            raise RunFailed(f"fault {number} ({fault.kind}{who} at {fault.at_s:g} s, {phase}) was not carried out: no "
                            f"launcher answered {key} within {FAULT_TIMEOUT_S:g} s with this run's signature; a run "
                            "without its scheduled faults is not the run the scenario asks for")
        if fault.kind == "kill" and fault.follower in self.index:
            self._pin_checkpoint(fault.follower, self.lockstep.step)
        return executed

    def wake(self) -> None:
        if self.dispatcher is not None:
            self.dispatcher.wake()

    # -- the run --------------------------------------------------------------------------
    def run(self, on_listening=None) -> int:
        """The whole run; returns the process's exit code. on_listening() is called once the
        session listens (the launcher waits for that before it starts the agents)."""
        started = self.started = time.monotonic()
        status, error = RunStatus.FAILED, None
        mode = "router" if self.settings.topology == "star" else "peer"  # star: the agents are our clients
        session = open_session(listen=self.listen, connect=self.connect, lease_s=self.settings.lease_s, mode=mode,
                               zenoh_config=self.zenoh_config,
                               max_message_bytes=max(AGENT_MAX_MESSAGE_BYTES, self.report_limit))
        if on_listening is not None:
            on_listening()
        try:
            self._declare(session)
            self._wait_for_agents()
            self._step_loop()
            status = RunStatus.COMPLETED
            reason = "; ".join(r for r in (self.lockstep.degraded_reason(), self.keep_out_reason()) if r)
            if reason:  # a thrust substituted with no scheduled fault to explain it, or a keep-out to "degrade"
                status, error = RunStatus.DEGRADED, reason
                log.error("%s", error)
        except (RunFailed, DiskFull) as failure:
            error = str(failure)
            self.disk_full = isinstance(failure, DiskFull)
            log.error("run failed: %s", error)
        except (KeyboardInterrupt, Terminated):
            status = RunStatus.INTERRUPTED
            log.warning("interrupted at step %d", self.steps_done)
        except Exception as failure:  # unforeseen (a compiled kernel's, a library's): summary.json names it
            error = f"the plant failed at step {self.steps_done}: {type(failure).__name__}: {' '.join(str(failure).split())}"
            log.exception("run failed: %s", error)
        finally:
            status = self._finish(session, status, error, time.monotonic() - started)
        return exit_code_of(status)

    def _declare(self, session: zenoh.Session) -> None:
        keys = self.keys
        self.session = session
        self.inbox = inbox = Inbox(session, self.run_key)
        inbox.take_signals()  # a signal now ends the run at its next wait, never inside a compiled call
        self._entities = declare_receivers(session, inbox, self, Role.PLANT, keys.run_id)
        run_key = self.run_key
        self.state_pubs = [declare_publisher(session, keys.state(fid), run_key=run_key) for fid in self.ids]
        self.progress_pub = declare_publisher(session, keys.progress, run_key=run_key)
        self.stop_pub = declare_publisher(session, keys.stop, run_key=run_key)
        self.token = session.liveliness().declare_token(keys.alive_plant)

    def load_numeric_core(self) -> None:
        """Import and build the numeric core and load its compiled step from numba's cache (over a
        second, numba's import most of it), and import h5py for the record: once the session listens
        and answers, so that the agents connect and fetch the scenario meanwhile."""
        from sff.plant.core import PlantCore
        from sff.plant.links import LinkSeries  # noqa: F401 - h5py's import: here, not at step 0

        self.core = PlantCore(self.settings, bare=self.bare)
        self.core.warm_up()

    def _wait_for_agents(self) -> None:
        """Until every follower has answered from a session of its own and every state publisher
        has matched (polled: a matching listener would hold a thread per follower)."""
        self.load_numeric_core()
        waiting = dict(enumerate(self.state_pubs))
        timeout = self.settings.startup_timeout_s
        lockstep = self.lockstep

        def ready() -> bool:
            lockstep.startup_tick()
            return lockstep.ready() and not unmatched(waiting)

        def missing() -> str:
            absent = lockstep.not_ready() or [self.ids[i] for i in sorted(waiting)]
            return (f"startup: follower(s) {id_list(absent)} not live within {timeout:g} s (sim.startup_timeout_s); is every "
                    f"agent started with --run-id {self.keys.run_id} (and the run's key) and connected to this plant?")

        def timed_out():
            raise RunFailed(missing())

        self.inbox.serve(self._handle, ready, timeout, timed_out, lambda: time.monotonic() + MATCHING_POLL_S)
        log.info("all %d followers live; starting", len(self.ids))

    def _step_loop(self) -> None:
        """Step after step. The control that completes a step is handled on the Zenoh thread that
        delivered it, which integrates the step and publishes the next states right there (the
        policy calls back ``integrate`` and ``publish_states``); this thread is the policy's
        watcher (``Lockstep.tick``): pacing, faults, who is gone, pings, deadlines."""
        s = self.settings
        links = {(j, f.id) for f in s.followers for j in f.neighbours}
        from sff.plant.links import LinkSeries
        from sff.plant.recorder import Recorder

        # chunks of the table of all links: a short run's whole records (about one per step and link), at most 64 Ki rows
        chunk_rows = min(max(s.steps, 1) * max(len(links), 1), LINK_CHUNK_ROWS)
        if not self.bare:
            self.recorder = Recorder(self.run_dir / "results.h5", len(self.ids), self._attrs(), s.record_flush_steps,
                                     self.core.extras)
            self.link_series = LinkSeries(self.recorder.file, s.dt_s, chunk_rows, links)
        else:
            self.link_series = LinkSeries.in_memory(s.dt_s, chunk_rows, links)
        self.wall_start = time.perf_counter()
        self.step0_wall_time = time.time()
        self.startup_time_s = time.monotonic() - self.started
        self._next_progress = self.wall_start
        gc.collect()
        gc.freeze()  # what start-up built is never collected: the collector looks at the step's objects only
        self.dispatcher = Dispatcher(self.inbox, self._handle, _nothing)
        self.lockstep.start()
        self.dispatcher.watch(self.lockstep.tick, WATCH_POLL_S, self.lockstep.next_wake)
        self.progress_pub.put(self._progress_message(s.steps, s.steps * s.dt_s).encode())

    def _progress_message(self, k: int, t: float) -> Progress:
        """For the launcher's progress bar and ``sff watch``."""
        realtime = self.lockstep.realtime
        misses = int(realtime.misses.sum()) if realtime is not None else 0
        return Progress(k, self.settings.steps, t, self.stepping_time_s, self.rejections.total, misses,
                        self.core.worst_position_error_m(t))

    def _attrs(self) -> dict:
        s = self.settings
        return {
            "scenario": s.name,
            "follower_ids": np.array(self.ids),
            "dt_s": s.dt_s,
            "integration_dt_s": s.dt_s / s.substeps,
            "true_mass_kg": np.array([f.true_mass_kg for f in s.followers]),
            "dynamics": "inertial" if s.inertial else "relative",
            "thrust_limit_n": s.thrust_limit_n,
            "thrust_limit_mode": s.thrust_limit_mode,
            "tolerance_m": s.tolerance_m,
            "law": s.law,
            "frame": "leader LVLH-like: y radial, z orbit normal, x completes the right-handed set",
        }

    def _await_departures(self, timeout_s: float) -> None:
        """After the Stop, wait (bounded) until the agents have left: closing the session at once
        could drop the Stop on its way to some of a hundred agents, which would then take the
        plant's vanished token for a failure."""
        inbox = self.inbox
        members = self.lockstep.members
        deadline = time.monotonic() + timeout_s
        while inbox is not None and any(m.token for m in members.values()) and time.monotonic() < deadline:
            event = inbox.get(deadline)
            if event is not None and event.kind == "gone":
                fid = self.keys.follower_in(event.key, "alive/agent")
                if fid in members:
                    members[fid].token = False

    def _signed_reply(self, sample: zenoh.Sample, kind: str, challenge: bytes) -> bool:
        """Whether a reply carries the run key's MAC for our query's challenge; one that does not is
        counted and ignored."""
        if self.run_key.signed(sample, challenge):
            return True
        self.rejections.add(MessageRejected(kind, UNSIGNED), str(sample.key_expr))
        return False

    def _collect_reports(self) -> None:
        """At the end, ask every follower for the rest of its links' records (bounded; a dead agent
        has none: results.h5 keeps what it answered before). The queries go out together; each is
        read until its follower's own answer (``_take_link_report`` refuses any other)."""
        if self.session is None:
            return  # the run ended before its session was declared
        try:
            handlers = []
            for fid in self.ids:
                key = self.keys.report(fid)
                challenge, attachment = self.run_key.query_attachment(key)
                handlers.append((fid, challenge, query(self.session, "report", key, attachment)))
        except zenoh.ZError:
            return
        for fid, challenge, handler in handlers:
            def taken(reply, fid=fid, challenge=challenge) -> bool | None:
                if reply.ok is None or not self._signed_reply(reply.ok, "link_report", challenge):
                    return None
                try:
                    self._take_link_report(fid, replier_of(reply), reply.ok.payload.to_bytes())
                except MessageRejected as error:
                    self.rejections.add(error, str(reply.ok.key_expr))
                    return None
                return True

            if first(handler, taken):
                self.reported_at_end.add(fid)

    def _unreported(self) -> list[int]:
        """The followers live at the end whose process did not answer the last report query."""
        return [m.id for m in self.lockstep.by_index if m.status is LIVE and m.id not in self.reported_at_end]

    def _finish(self, session: zenoh.Session, status: RunStatus, error: str | None, wall_time_s: float) -> RunStatus:
        """Write what the run has, whatever else arrives now (the launcher's SIGKILL is the bound);
        returns the run's status as summary.json has it."""
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        phases, began = {}, time.monotonic()  # how long each part of the end takes (logged)

        def done(phase: str) -> None:
            nonlocal began
            phases[phase] = time.monotonic() - began
            began += phases[phase]

        try:
            if not self.disk_full:
                try:
                    self._collect_reports()
                    done("link reports")
                    self._flush_links()
                except DiskFull as failure:
                    self.disk_full = True
                    status, error = RunStatus.FAILED, str(failure) if error is None else f"{error}; then {failure}"
                unreported = self._unreported() if status in (RunStatus.COMPLETED, RunStatus.DEGRADED) else []
                if unreported:  # results.h5 would lack their links' records: not the whole result
                    why = (f"the link records of follower(s) {id_list(unreported)} never came (no answer of their "
                           f"own process to the plant's last report query within {REPORT_TIMEOUT_S:g} s)")
                    status, error = RunStatus.DEGRADED, why if error is None else f"{error}; {why}"
                    log.error("%s", why)
            done("links written")
            links = self.link_series.summaries() if self.link_series is not None else []
            done("link summaries")
            in_journal = 0
            if self.recorder is not None:
                pending = self.recorder.pending
                full = self.recorder.close(keep_journal=self.disk_full)
                in_journal = pending if full else 0
                if full and error is None:  # the last block found the disk full
                    status, error = RunStatus.FAILED, "the disk filled at the end of the run: the last block is in the journal"
            done("results closed")
            try:
                if self.stop_pub is not None:
                    self.stop_pub.put(Stop(self.steps_done, status).encode(), timestamp=session.new_timestamp())
            except zenoh.ZError:
                pass
            lockstep = self.lockstep
            extra = {"plant_messages_rejected": self.rejections.total, "links": links,
                     "rejected_by_kind": self.rejections.by_kind, "bare": self.bare, "steps": self.steps_done,
                     "startup_time_s": self.startup_time_s,
                     "step0_wall_time": self.step0_wall_time,
                     "steps_completed": self.steps_done, "steps_in_journal": in_journal,
                     "phases": self.phases, "phases_reason": self.phases_reason,
                     "sliding_hold_steps": self.sliding_hold_steps,
                     "transport_latency_to": latency_to(self.phases),
                     "absence": lockstep.absence(), "plant_stalls": lockstep.stall_summary(),
                     "slow_steps": lockstep.slow_steps, "run_instance": self.nonce.hex(),
                     "inbox_dropped": self.inbox.dropped if self.inbox is not None else 0,
                     "fan_out": {"processes_batched": len(self.batch_pubs), "followers_batched": len(self.batching),
                                 **self.puts}}
            if lockstep.realtime is not None:
                extra["realtime"] = lockstep.realtime.summary(self.ids, self.steps_done)
            write_run_report(self.run_dir, self.settings, status, error, recorded=self.recorder is not None,
                             wall_time_s=wall_time_s, stepping_time_s=self.stepping_time_s,
                             agent_counters=self.counters, extra=extra, warnings=self.warnings,
                             events=lockstep.events, neighbour_events=self.agent_events)
            done("summary")
            self._await_departures(DEPARTURE_TIMEOUT_S)
            done("departures")
            log.info("the end of the run: %s", ", ".join(f"{k} {v:.2f} s" for k, v in phases.items()))
        finally:
            close_session(session)
        return status


def _nothing() -> None:
    """The plant's step goes on inside the policy's handlers: nothing to do after an event."""
