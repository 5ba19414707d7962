"""The plant process: the lockstep clock of a run.

Step k (t_k = k dt) as the plant sees it:
0. have the launcher carry out the faults scheduled for this step;
1. publish every follower's state (k, t_k, q_i, v_i, and who takes part in the step);
2. wait, bounded by sim.step_timeout_s, for the control of every follower taking part;
3. apply the degraded policy to the followers that are gone, apply the thrust limit, record
   step k, integrate (1) to t_{k+1} with the thrust held (one compiled call, plant.stepper).
Before step 0 it waits until every agent is live and subscribed. A follower whose liveliness
token vanishes leaves the membership (or ends the run, with degraded.on_loss = "fail") and comes
back when its token does; a control that does not come in time ends the run with an error that
names the follower and the step.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import signal
import time
from pathlib import Path

import numpy as np
import zenoh

from bus.auth import REPLY, RunKey
from bus.inbox import UNSIGNED, Dispatcher, Event, Inbox, Rejections, Senders
from bus.keys import Keys, last_int
from bus.messages import (
    PROTOCOL_PREFIX,
    PROTOCOL_VERSION,
    Checkpoint,
    Control,
    LinkReport,
    MessageRejected,
    Progress,
    State,
    Stop,
    protocol_attachment,
    protocol_of,
)
from bus.process import RunFailed, Terminated
from bus.session import AGENT_MAX_MESSAGE_BYTES, declare_publisher, open_session, unmatched
from bus.session import close as close_session
from plant.core import PlantCore
from plant.realtime import DeadlineLog
from plant.recorder import DiskFull, Recorder
from plant.results import (
    analyse_faults,
    divergence_warnings,
    link_summary,
    network_warnings,
    read_datasets,
    summarize,
    write_json_atomic,
    write_link_series,
)
from scenarios.schema import Scenario

log = logging.getLogger(__name__)

PROGRESS_INTERVAL_S = 0.2
REPORT_TIMEOUT_S = 5.0
FAULT_TIMEOUT_S = 10.0
DEPARTURE_TIMEOUT_S = 3.0
MATCHING_POLL_S = 0.05
WATCH_POLL_S = 0.05  # how often the main thread looks at the deadlines while the callbacks step
EXIT_COMPLETED, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


class Plant:
    def __init__(
        self,
        scenario: Scenario,
        scenario_text: str,
        run_dir: Path,
        run_id: str,
        listen: list[str],
        connect: list[str] | None = None,
        bare: bool = False,
        warnings: list[str] | None = None,
        zenoh_config: Path | None = None,
        run_key: RunKey | None = None,
    ) -> None:
        self.scenario = scenario
        self.run_key = run_key or RunKey(None)
        self.zenoh_config = zenoh_config
        self.warnings = list(warnings or [])  # the start-up checks' findings (scenarios.checks), for the summary
        self.scenario_text = scenario_text
        self.run_dir = Path(run_dir)
        self.keys = Keys(run_id)
        self.listen = listen
        self.connect = connect or []
        self.bare = bare
        self.ids = scenario.follower_ids
        self.index = {fid: i for i, fid in enumerate(self.ids)}
        n = len(self.ids)
        self.alive: set[int] = set()
        self.step = -1  # the step whose controls are awaited
        self.core = PlantCore(scenario, bare=bare)
        self.received = np.zeros(n, dtype=bool)
        self.counters: dict[int, dict[str, int]] = {}
        self.rejections = Rejections()
        self.senders = Senders()
        self.steps_done = 0
        self.stepping_time_s = 0.0
        self.present: set[int] = set(self.ids)  # the followers taking part in the current step
        self.gone_at: dict[int, float] = {}  # monotonic time at which a follower's token vanished
        self.rejoining: set[int] = set()  # back, taking part again from the next step
        self.events: list[dict] = []  # faults executed, detections, rejoins
        self.checkpoints: dict[int, bytes] = {}
        sim = scenario.sim
        self.report_limit = LinkReport.size_limit(sim.steps, max(len(scenario.neighbours(fid)) for fid in self.ids))
        self.stalls: list[tuple[int, float, float]] = []  # (step, wall from, wall to) the plant process did not run
        self._last_look: float | None = None
        self.realtime = DeadlineLog(n, sim.dt_s, sim.steps, sim.real_time_factor) if sim.realtime else None

    def _event(self, **fields) -> None:
        fields.setdefault("step", max(self.step, 0))
        fields.setdefault("sim_time_s", max(self.step, 0) * self.scenario.sim.dt_s)
        fields.setdefault("wall_time", time.time())
        self.events.append(fields)
        log.info("event: %s", fields)

    # -- events -------------------------------------------------------------------------
    def _handle(self, event: Event) -> None:
        if not event.authentic:
            self.rejections.add(MessageRejected(event.kind, UNSIGNED), event.key)
            return
        if event.kind == "control":
            self._on_control(event)
        elif event.kind == "checkpoint":
            self._on_checkpoint(event)
        elif event.kind == "alive":
            fid = last_int(event.key)
            if fid in self.index and fid not in self.alive:
                self.alive.add(fid)
                self.senders.forget(fid)  # a (re)started agent is a new Zenoh session
                if self.step >= 0 and fid not in self.present:
                    self.rejoining.add(fid)
                    self._event(event="back", follower=fid)
        elif event.kind == "gone":
            fid = last_int(event.key)
            if fid in self.alive:
                self.alive.discard(fid)
                if self.step < 0 or self.scenario.degraded.on_loss == "fail":
                    raise RunFailed(
                        f"follower {fid} left the run (its liveliness token vanished) at step {max(self.step, 0)}"
                    )
                self.present.discard(fid)
                self.rejoining.discard(fid)
                self.gone_at[fid] = time.monotonic()
                self._event(event="gone", follower=fid, policy=self.scenario.degraded.thrust)

    def _on_control(self, event: Event) -> None:
        try:
            msg = Control.decode(event.payload)
            if last_int(event.key) != msg.sender or msg.sender not in self.index:
                raise MessageRejected("control", f"sender {msg.sender} does not match key {event.key}")
            if self.realtime is not None and (msg.step < self.step or (msg.step == self.step and self.awaiting is None)):
                self.senders.check(msg.sender, event.source, "control")
                self.realtime.late[self.index[msg.sender]] += 1  # its step was integrated without it: a miss
                return
            if msg.step != self.step:
                raise MessageRejected("control", f"step {msg.step} is not the current step {self.step}")
            i = self.index[msg.sender]
            if self.received[i]:
                raise MessageRejected("control", f"second control from follower {msg.sender} for step {msg.step}")
            self.senders.check(msg.sender, event.source, "control")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        self.senders.learn(msg.sender, event.source)
        if self.realtime is not None:
            self.realtime.control(i, time.monotonic() - self.step_since)
        self.core.set_control(i, msg.thrust_n, msg.sliding_m, msg.network_output_m_s2, msg.weights_norm, msg.nn_active)
        self.counters[msg.sender] = {"messages_sent": msg.messages_sent, "messages_rejected": msg.messages_rejected}
        self.received[i] = True

    def _on_checkpoint(self, event: Event) -> None:
        try:
            msg = Checkpoint.decode(event.payload)
            if last_int(event.key) != msg.sender or msg.sender not in self.index:
                raise MessageRejected("checkpoint", f"sender {msg.sender} does not match key {event.key}")
            self.senders.check(msg.sender, event.source, "checkpoint")
        except MessageRejected as error:
            self.rejections.add(error, event.key)
            return
        self.checkpoints[msg.sender] = event.payload

    def _reply_live(self, query) -> None:
        """Which followers are live (an agent checks that its id is not taken before it joins)."""
        dispatcher = getattr(self, "dispatcher", None)
        with dispatcher.lock if dispatcher is not None else contextlib.nullcontext():
            live = sorted(self.alive)
        self.run_key.reply(query, self.keys.live, json.dumps(live).encode())

    def _reply_checkpoint(self, query) -> None:
        """A restarted agent asks for its last checkpoint (nothing is answered before the first)."""
        if not self.run_key.allows(query):
            return  # W_i goes to the run's own processes only
        fid = last_int(str(query.key_expr))
        payload = self.checkpoints.get(fid)
        if payload is not None:
            self.run_key.reply(query, self.keys.checkpoint(fid), payload)

    def _wait(self, done, timeout_s: float, missing, wake_at=None) -> None:
        def timed_out():
            raise RunFailed(missing())

        self.inbox.serve(self._handle, done, timeout_s, timed_out, wake_at)

    # -- the run --------------------------------------------------------------------------
    def run(self, on_listening=None) -> int:
        """The whole run; returns the process's exit code. on_listening() is called once the
        session listens (the launcher waits for that before it starts the agents)."""
        started = self.started = time.monotonic()
        status, error = "failed", None
        self.recorder = None
        mode = "router" if self.scenario.bus.topology == "star" else "peer"  # star: the agents are our clients
        session = open_session(listen=self.listen, connect=self.connect, lease_s=self.scenario.bus.lease_s, mode=mode,
                               zenoh_config=self.zenoh_config,
                               max_message_bytes=max(AGENT_MAX_MESSAGE_BYTES, self.report_limit))
        if on_listening is not None:
            on_listening()
        try:
            self._declare(session)
            self._wait_for_agents()
            self._step_loop()
            status = "completed"
            stall_error = self._stall_error()
            if stall_error:  # the simulator itself stopped: the lockstep result is not the clean one
                status, error = "degraded", stall_error
                log.error("%s", error)
        except (RunFailed, DiskFull) as failure:
            error = str(failure)
            self.disk_full = isinstance(failure, DiskFull)
            log.error("run failed: %s", error)
        except (KeyboardInterrupt, Terminated):
            status = "interrupted"
            log.warning("interrupted at step %d", self.steps_done)
        finally:
            self._finish(session, status, error, time.monotonic() - started)
        return {"completed": EXIT_COMPLETED, "interrupted": EXIT_INTERRUPTED}.get(status, EXIT_FAILED)

    def _reply_scenario(self, query: zenoh.Query, text: bytes) -> None:
        """The resolved scenario, to an agent that speaks this plant's protocol version; to any
        other an error naming both versions (docs/PROTOCOL.md, "Versions")."""
        version = protocol_of(query.attachment)
        if version != str(PROTOCOL_VERSION):
            refusal = (f"this plant speaks sff protocol {PROTOCOL_VERSION}; the query named protocol {version} "
                       f"(attachment {PROTOCOL_PREFIX}N): the agent is refused")
            dispatcher = getattr(self, "dispatcher", None)
            with dispatcher.lock if dispatcher is not None else contextlib.nullcontext():
                self.rejections.add(MessageRejected("protocol", refusal), str(query.key_expr))
            query.reply_err(refusal.encode())
            return
        mac = self.run_key.sign(self.keys.scenario, text, REPLY)
        query.reply(self.keys.scenario, text, attachment=protocol_attachment(mac=mac))

    def _declare(self, session: zenoh.Session) -> None:
        keys = self.keys
        self.session = session
        self.inbox = Inbox(session, self.run_key)
        self.inbox.take_signals()  # a signal now ends the run at its next wait, never inside a compiled call
        text = self.scenario_text.encode()
        self._entities = [
            session.declare_queryable(keys.scenario, lambda query: self._reply_scenario(query, text)),
            session.declare_queryable(keys.live, self._reply_live),
            session.declare_subscriber(keys.control_all, self.inbox.messages("control")),
            session.declare_subscriber(keys.checkpoint_all, self.inbox.messages("checkpoint")),
            session.declare_queryable(keys.checkpoint_all, self._reply_checkpoint),
            session.liveliness().declare_subscriber(keys.alive_agents, self.inbox.liveliness(), history=True),
        ]
        run_key = self.run_key
        self.state_pub = {fid: declare_publisher(session, keys.state(fid), run_key=run_key) for fid in self.ids}
        self.state_pubs = [self.state_pub[fid] for fid in self.ids]
        self.progress_pub = declare_publisher(session, keys.progress, run_key=run_key)
        self.stop_pub = declare_publisher(session, keys.stop, run_key=run_key)
        self.token = session.liveliness().declare_token(keys.alive_plant)

    def _wait_for_agents(self) -> None:
        self.core.warm_up()
        waiting = dict(self.state_pub)  # polled: a matching listener would hold a thread per follower
        timeout = self.scenario.sim.startup_timeout_s
        self._wait(
            lambda: len(self.alive) == len(self.ids) and not unmatched(waiting),
            timeout,
            lambda: f"startup: follower(s) {sorted(set(self.ids) - self.alive) or sorted(waiting)} "
            f"not live within {timeout:g} s (sim.startup_timeout_s); is every agent started with --run-id "
            f"{self.keys.run_id} and connected to this plant?",
            wake_at=lambda: time.monotonic() + MATCHING_POLL_S,
        )
        log.info("all %d followers live; starting", len(self.ids))

    def _step_loop(self) -> None:
        """Step after step. The control that completes a step is handled on the Zenoh thread
        that delivered it, which integrates the step and publishes the next states right there
        (``_progress``); this thread watches the deadlines and grace periods, paces the run and
        has the launcher carry out the faults (``_check``)."""
        sc = self.scenario
        if not self.bare:
            self.recorder = Recorder(self.run_dir / "results.h5", len(self.ids), self._attrs(), sc.plant.record_flush_steps)
        self.wall_start = time.perf_counter()
        self.step0_wall_time = time.time()
        self.startup_time_s = time.monotonic() - self.started
        self._next_progress = self.wall_start
        self.schedule = self._fault_schedule()
        self.paced_from = time.monotonic()
        self.awaiting: list[tuple[int, int]] | None = None  # (index, id) of the controls awaited for self.step
        self.finished = False
        gc.collect()
        gc.freeze()  # what start-up built is never collected: the collector looks at the step's objects only
        self.dispatcher = Dispatcher(self.inbox, self._handle, self._progress)
        self.dispatcher.watch(self._check, WATCH_POLL_S, self._next_wake)
        steps = sc.sim.steps
        self.progress_pub.put(self._progress_message(steps, steps * sc.sim.dt_s).encode())

    def _begin_step(self, k: int) -> None:
        if k == 0:
            self.paced_from = time.monotonic()  # pacing counts from step 0, start-up excluded
        self.step = k
        self.awaiting = self._publish_states(k)
        self.step_since = time.monotonic()
        if self.realtime is not None:
            self.realtime.started(self.step_since - self._paced_start(k))

    def _deadline(self) -> float:
        """Real-time mode: the controls of the current step are due one step period (dt_s /
        real_time_factor of wall time) after its states went out. Measured from the states, not
        from the schedule, so that a late start of the plant's own (an HDF5 block write, a
        stall) is counted as the plant's lag, not as the followers' misses."""
        return self.step_since + self.scenario.sim.dt_s / self.scenario.sim.real_time_factor

    def _paced_start(self, k: int) -> float:
        """When step k may begin: simulated time held to sim.real_time_factor x wall time (0: at once)."""
        pace = self.scenario.sim.real_time_factor
        return self.paced_from + k * self.scenario.sim.dt_s / pace if pace > 0.0 else 0.0

    def _progress(self, deadline: bool = False) -> None:
        """After every event: once every awaited control is in (or its follower's grace period
        is over), phase 3, and the next step's states unless it is paced or has faults. In
        real-time mode ``deadline`` integrates the step with the controls that have come."""
        awaiting, received = self.awaiting, self.received
        if awaiting is None or not (deadline or all(received[i] or self._given_up(fid) for i, fid in awaiting)):
            return
        k = self.step
        self.core.step(k, received, None if self.recorder is None else self.recorder.next_record())
        if self.recorder is not None:
            self.recorder.commit()
        self.steps_done = k + 1
        self.stepping_time_s = time.perf_counter() - self.wall_start
        self.awaiting = None
        if k + 1 >= self.scenario.sim.steps:
            self.finished = True
        elif k + 1 not in self.schedule and self.scenario.sim.real_time_factor == 0.0:
            self._begin_step(k + 1)
            return
        self.dispatcher.wake()  # the end, a paced step or faults: the main thread's business

    def _check(self) -> bool:
        """The watcher's look (under the lock): True once the last step is done; begins a step
        that waited for its pacing time or its faults (phase 0); ends grace periods; raises when
        a control is later than sim.step_timeout_s."""
        if self.finished:
            return True
        self._look_for_a_stall()
        k = self.steps_done
        if self.awaiting is None:
            if time.monotonic() < self._paced_start(k):
                return False
            self.step = k  # the faults belong to the step they precede
            for n, phase in self.schedule.get(k, []):
                self._execute_fault(n, phase)
                self._last_look = time.monotonic()  # the launcher's time, not a stall of ours
            self._begin_step(k)
        self._progress()
        if self.realtime is not None:
            if self.awaiting is not None and time.monotonic() >= self._deadline():
                for i, fid in self.awaiting:  # no control before the next step was due: a deadline miss
                    if not self.received[i] and fid in self.present:
                        self.realtime.miss(i, self.step)
                self._progress(deadline=True)  # degraded.thrust for the missing
            return self.finished
        timeout = self.scenario.sim.step_timeout_s
        if self.awaiting is not None and time.monotonic() - self.step_since >= timeout:
            late = [fid for i, fid in self.awaiting if not self.received[i] and not self._given_up(fid)]
            raise RunFailed(f"step {self.step}: no control from follower(s) {late} within {timeout:g} s "
                            f"(sim.step_timeout_s)")
        return self.finished

    def _look_for_a_stall(self) -> None:
        """The watcher looks every WATCH_POLL_S; a gap longer than the liveliness lease means this
        process did not run (SIGSTOP, a host that froze it, swapping): the others have seen its
        token vanish and it theirs, so what followed is not a clean lockstep result."""
        now = time.monotonic()
        if self._last_look is not None and now - self._last_look > self.scenario.bus.lease_s:
            stall_s = now - self._last_look
            wall = time.time()
            self.stalls.append((self.step, wall - stall_s, wall))
            self._event(event="plant_stalled", stall_s=stall_s)
            log.warning("the plant process did not run for %.2f s at step %d (lease %g s)", stall_s, self.step,
                        self.scenario.bus.lease_s)
        self._last_look = now

    def _stall_error(self) -> str | None:
        """None, unless a stall of the plant's own made followers drop out (their tokens vanished
        during it or within two leases after it): then the message that makes the run degraded.
        A stall nobody noticed (the main thread descheduled on a loaded machine) changes nothing."""
        margin = 2.0 * self.scenario.bus.lease_s
        harmful = []
        for step, start, end in self.stalls:
            lost = sorted({e["follower"] for e in self.events
                           if e["event"] == "gone" and start <= e["wall_time"] <= end + margin})
            if lost:
                harmful.append((step, end - start, lost))
        if not harmful:
            return None
        step, stall_s, lost = max(harmful, key=lambda h: h[1])
        return (f"the plant process itself stalled for {stall_s:.2f} s at step {step} (longer than the liveliness "
                f"lease, {self.scenario.bus.lease_s:g} s), and follower(s) {lost} dropped out meanwhile: not the "
                f"clean lockstep result")

    def _next_wake(self) -> float:
        """The next time (monotonic) the watcher has something to do: a paced step or a grace expiry."""
        if self.awaiting is None:
            return self._paced_start(self.steps_done)
        if self.realtime is not None:
            return min(self._next_grace_expiry(), self._deadline())
        return self._next_grace_expiry()

    def _publish_states(self, k: int) -> list[tuple[int, int]]:
        """Phase 1: the membership of step k and every follower's state; returns the (index, id)
        of the followers whose control is awaited."""
        t = k * self.scenario.sim.dt_s
        self.present |= self.rejoining
        self.rejoining.clear()
        expected = [(i, fid) for i, fid in enumerate(self.ids) if fid in self.present]
        membership = b""
        if len(expected) != len(self.ids):
            bits = bytearray((len(self.ids) + 7) // 8)
            for i, _ in expected:
                bits[i >> 3] |= 1 << (i & 7)
            membership = bytes(bits)
        self.received[:] = False
        session, core = self.session, self.core
        for i, pub in enumerate(self.state_pubs):
            q, v = core.state(i)
            pub.put(State(k, t, q, v, membership).encode(), timestamp=session.new_timestamp())
        if self.recorder is not None:
            self.recorder.flush_if_due()  # HDF5 block write while the agents work on step k
        now = time.perf_counter()
        if now >= self._next_progress:
            self.progress_pub.put(self._progress_message(k, t).encode())
            self._next_progress = now + PROGRESS_INTERVAL_S
        return expected

    def _progress_message(self, k: int, t: float) -> Progress:
        """For the launcher's progress bar and ``sff watch``."""
        misses = int(self.realtime.misses.sum()) if self.realtime is not None else 0
        return Progress(k, self.scenario.sim.steps, t, self.stepping_time_s, self.rejections.total, misses,
                        self.core.worst_position_error_m(t))

    def _given_up(self, fid: int) -> bool:
        """A gone follower's control is no longer awaited once the grace period has passed."""
        gone = self.gone_at.get(fid)
        return fid not in self.present and gone is not None and time.monotonic() - gone >= self.scenario.degraded.grace_s

    def _next_grace_expiry(self) -> float:
        grace = self.scenario.degraded.grace_s
        now = time.monotonic()
        pending = [t + grace for fid, t in self.gone_at.items() if fid not in self.present and t + grace > now]
        return min(pending) if pending else float("inf")

    def _fault_schedule(self) -> dict[int, list[tuple[int, str]]]:
        dt = self.scenario.sim.dt_s
        schedule: dict[int, list[tuple[int, str]]] = {}
        for n, fault in enumerate(self.scenario.faults):
            schedule.setdefault(round(fault.at_s / dt), []).append((n, "start"))
            if fault.kind == "freeze":
                schedule.setdefault(round(fault.until_s / dt), []).append((n, "end"))
        return schedule

    def _execute_fault(self, n: int, phase: str) -> None:
        """Ask the launcher to carry out fault n now, at this step, and record when it did."""
        fault = self.scenario.faults[n]
        executed = None
        key = self.keys.fault(f"{n}-{phase}")
        for reply in self.session.get(key, timeout=FAULT_TIMEOUT_S, attachment=self.run_key.query_attachment(key)):
            if reply.ok is not None:
                if not self._signed_reply(reply.ok, "fault"):
                    continue
                try:
                    executed = float(json.loads(reply.ok.payload.to_string())["executed_wall_time"])
                except (ValueError, KeyError, TypeError):
                    pass
        self._event(event="fault", index=n, kind=fault.kind, phase=phase, follower=fault.follower,
                    executed_wall_time=executed)
        if executed is None:
            log.warning("fault %d (%s %s) was not executed: no launcher answered", n, fault.kind, phase)

    def _attrs(self) -> dict:
        sc = self.scenario
        return {
            "scenario": sc.name,
            "follower_ids": np.array(self.ids),
            "dt_s": sc.sim.dt_s,
            "thrust_limit_n": sc.plant.thrust_limit_n,
            "thrust_limit_mode": sc.plant.thrust_limit_mode,
            "tolerance_m": sc.sim.tolerance_m,
            "law": sc.controller.law,
            "frame": "leader LVLH-like: y radial, z orbit normal, x completes the right-handed set",
        }

    def _await_departures(self, timeout_s: float) -> None:
        """After the Stop, wait (bounded) until the agents have left: closing the session at once
        could drop the Stop on its way to some of a hundred agents, which would then take the
        plant's vanished token for a failure."""
        inbox = getattr(self, "inbox", None)
        deadline = time.monotonic() + timeout_s
        while inbox is not None and self.alive and time.monotonic() < deadline:
            event = inbox.get(deadline)
            if event is not None and event.kind == "gone":
                self.alive.discard(last_int(event.key))

    def _signed_reply(self, sample: zenoh.Sample, kind: str) -> bool:
        """Whether a reply carries the run key's MAC; one that does not is counted and ignored."""
        if self.run_key.signed(sample):
            return True
        self.rejections.add(MessageRejected(kind, UNSIGNED), str(sample.key_expr))
        return False

    def _collect_reports(self) -> list[dict]:
        """Ask every agent what it measured on its links (bounded; a dead agent has no report)."""
        reports: list[dict] = []
        self.agent_events: dict[str, list] = {}
        try:
            handlers = [(fid, self.session.get(self.keys.report(fid), timeout=REPORT_TIMEOUT_S,
                                               consolidation=zenoh.ConsolidationMode.NONE,
                                               attachment=self.run_key.query_attachment(self.keys.report(fid))))
                        for fid in self.ids]
        except (AttributeError, zenoh.ZError):
            return reports
        for fid, handler in handlers:
            for reply in handler:
                if reply.ok is None or not self._signed_reply(reply.ok, "link_report"):
                    continue
                known = self.senders.known.get(fid)
                replier = str(reply.replier_id.zid) if reply.replier_id is not None else None
                if known is not None and replier != known:
                    self.rejections.add(MessageRejected("link_report", f"answered by session {str(replier)[:8]}.., "
                                                        f"not follower {fid}'s"), str(reply.ok.key_expr))
                    continue
                try:
                    report = LinkReport.decode(reply.ok.payload.to_bytes(), self.report_limit)
                    if report.receiver != fid:
                        raise MessageRejected("link_report", f"the report of {report.receiver} on follower {fid}'s key")
                    reports.extend(report.links)
                    self.agent_events[str(report.receiver)] = json.loads(report.events)
                except MessageRejected as error:
                    self.rejections.add(error, str(reply.ok.key_expr))
        return sorted(reports, key=lambda r: (int(r["sender"]), int(r["receiver"])))

    def _finish(self, session: zenoh.Session, status: str, error: str | None, wall_time_s: float) -> None:
        # Write what the run has, whatever else arrives now; the launcher's SIGKILL is the bound.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            reports = self._collect_reports()
            if self.recorder is not None:
                full = self.recorder.close(keep_journal=getattr(self, "disk_full", False))
                if full and error is None:  # the last block found the disk full
                    status, error = "failed", "the disk filled at the end of the run: the last block is in the journal"
                if not full:
                    write_link_series(self.run_dir / "results.h5", reports, self.scenario.sim.dt_s)
            try:
                self.stop_pub.put(Stop(self.steps_done, status).encode(), timestamp=session.new_timestamp())
            except (AttributeError, zenoh.ZError):
                pass
            sc = self.scenario
            extra = {"error": error, "warnings": self.warnings, "plant_messages_rejected": self.rejections.total,
                     "links": [link_summary(r, sc.sim.dt_s) for r in reports],
                     "rejected_by_kind": self.rejections.by_kind, "bare": self.bare, "steps": self.steps_done,
                     "startup_time_s": getattr(self, "startup_time_s", None),
                     "step0_wall_time": getattr(self, "step0_wall_time", None)}
            if self.realtime is not None:
                extra["realtime"] = self.realtime.summary(self.ids, self.steps_done)
            summary = summarize(
                None if self.bare else self.run_dir / "results.h5",
                scenario_name=sc.name, follower_ids=self.ids, dt_s=sc.sim.dt_s, tolerance_m=sc.sim.tolerance_m,
                status=status, wall_time_s=wall_time_s, stepping_time_s=self.stepping_time_s,
                agent_counters=self.counters, extra=extra,
                surface=None if sc.controller.law == "none" else
                {name: getattr(sc.controller, name) for name in ("a", "b", "g", "h", "p", "q")},
            )
            results = self.run_dir / "results.h5"
            data = read_datasets(results) if self.recorder is not None and results.exists() else {}
            found = network_warnings(data, self.ids, sc.controller.kappa1) + divergence_warnings(data, self.ids)
            summary["warnings"] = self.warnings + found
            summary["run_warnings"] = found  # what the run itself showed (sff run prints them)
            summary["events"] = self.events
            summary["faults"] = analyse_faults(self.events, data, self.ids, sc.sim.tolerance_m)
            summary["neighbour_events"] = getattr(self, "agent_events", {})
            write_json_atomic(self.run_dir / "summary.json", summary)
            self._await_departures(DEPARTURE_TIMEOUT_S)
        finally:
            close_session(session)
