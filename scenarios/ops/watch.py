"""``sff watch``: the live status of the runs on a bus, in the terminal.

A Zenoh client of the given endpoint (a plant or a router) that listens to every run's
``progress`` messages and liveliness tokens, asks each new run's plant for its scenario (the
follower ids, and whether the run is keyed) and, at every refresh, asks the plant's ``live`` for
the followers it counts as live. Per run: the plant's liveliness, the followers live, the step,
the step rate and the real-time factor (over the last few seconds), the worst position error,
the messages the plant rejected and, in real-time mode, the deadline misses. It only listens and
asks: it publishes nothing and declares no token. Its keys are the protocol table's
(``bus.protocol``).

**Keyed runs.** A plant that signs (its scenario answer carries a MAC) signs its Progress too. With
the run's key (``--run-key-file``) the watch checks every Progress, its scenario answer and its
``live`` answers; without it, it cannot check a MAC but shows no Progress that carries none. A
Progress that fails is not shown, and counted ("forged progress ignored"). Until a run's scenario
is read, its Progress waits.

**Start-up.** A run whose plant is up (its token, its ``live`` answers) but has sent no Progress has
not reached step 0: the watch says it waits for step 0 and counts the followers that have joined so
far (none of them is "gone" yet). Nothing on the bus at all (a router no plant has reached yet, or
not an sff endpoint) is said apart from that.
"""

from __future__ import annotations

import json
import threading
import time
import tomllib
from collections import deque
from dataclasses import dataclass, field

import zenoh

from sff.bus.auth import MAC_BYTES, NONCE_BYTES, REPLY, RunKey, attachment_bytes, new_nonce
from sff.bus.keys import RUN_ID_PATTERN
from sff.bus.messages import MessageRejected, Progress, hex_field, protocol_attachment, protocol_fields
from sff.bus.process import EXIT_BROKEN_PIPE, EXIT_FAILED, EXIT_OK
from sff.bus.protocol import key_of, row, wildcard
from sff.bus.query import query

RATE_WINDOW_S = 3.0
PROGRESS, SCENARIO, LIVE = row("progress"), row("scenario"), row("live")
WATCH_QUERY_TIMEOUT_S = 2.0  # a plant behind a router on another machine answers within this


@dataclass
class RunView:
    run_id: str
    plant_live: bool = False
    agents_live: set[int] = field(default_factory=set)  # from the tokens (a hint until the plant answers live)
    live: list[int] | None = None  # the plant's answer on live: the followers it counts as live
    follower_ids: list[int] | None = None
    realtime: bool = False
    keyed: bool | None = None  # the plant signs (its scenario answer carries a MAC); None: not read yet
    plant: str | None = None  # the plant's session (its scenario answer's)
    run_key: RunKey | None = None  # the watch's key bound to this run instance, if it holds one
    progress: Progress | None = None
    waiting: tuple[str, bytes, bytes | None] | None = None  # the newest Progress until the scenario is read
    forged: int = 0  # Progress messages that failed the run's signature (not shown)
    history: deque = field(default_factory=lambda: deque(maxlen=64))  # (wall, step, time_s)

    def rates(self) -> tuple[float | None, float | None]:
        """(steps per second, simulated seconds per wall second) over the last RATE_WINDOW_S."""
        if len(self.history) < 2:
            return None, None
        newest = self.history[-1]
        oldest = next((h for h in self.history if newest[0] - h[0] <= RATE_WINDOW_S), self.history[0])
        wall = newest[0] - oldest[0]
        if wall <= 0.0:
            return None, None
        return (newest[1] - oldest[1]) / wall, (newest[2] - oldest[2]) / wall

    def genuine(self, key: str, payload: bytes, mac: bytes | None) -> bool:
        """Whether a Progress may be shown: in a keyed run it carries a MAC (checked, with the key)."""
        if not self.keyed:
            return True
        if self.run_key is not None:
            return self.run_key.check(key, payload, mac)
        return mac is not None and len(mac) == MAC_BYTES

    def take(self, key: str, payload: bytes, mac: bytes | None, rejected) -> None:
        if self.keyed is None:
            self.waiting = (key, payload, mac)
            return
        if not self.genuine(key, payload, mac):
            self.forged += 1
            return
        try:
            progress = Progress.decode(payload)
        except MessageRejected:
            rejected()
            return
        self.progress = progress
        self.history.append((time.monotonic(), progress.step, progress.time_s))


class Watch:
    def __init__(self, session: zenoh.Session, run_id: str | None = None, run_key: RunKey | None = None) -> None:
        self.session = session
        self.run_id = run_id or "*"
        self.run_key = run_key if run_key is not None and run_key.enabled else None
        self.runs: dict[str, RunView] = {}
        self.lock = threading.Lock()
        self._asked: set[str] = set()
        self.rejected = 0  # progress messages that were not ours
        liveliness = session.liveliness()
        self._entities = [
            session.declare_subscriber(wildcard(PROGRESS, self.run_id), self._on_progress),
            *(liveliness.declare_subscriber(wildcard(row(name), self.run_id), self._on_alive, history=True)
              for name in ("alive_plant", "alive_agent")),
        ]

    def _run(self, key: str) -> RunView | None:
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != "sff" or not RUN_ID_PATTERN.fullmatch(parts[1]):
            return None
        return self.runs.setdefault(parts[1], RunView(parts[1]))

    def _reject(self) -> None:
        self.rejected += 1

    def _on_progress(self, sample: zenoh.Sample) -> None:
        if len(sample.payload) > PROGRESS.max_bytes:
            self.rejected += 1
            return
        key = str(sample.key_expr)
        payload, mac = sample.payload.to_bytes(), attachment_bytes(sample.attachment)
        with self.lock:
            run = self._run(key)
            if run is not None:
                run.take(key, payload, mac, self._reject)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        live = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            run = self._run(key)
            if run is None:
                return
            tail = key.split("/")[3:]
            if tail == ["plant"]:
                run.plant_live = live
            elif len(tail) == 2 and tail[0] == "agent" and tail[1].isdigit():
                (run.agents_live.add if live else run.agents_live.discard)(int(tail[1]))

    def fetch_scenarios(self) -> None:
        """Ask each run's plant, once, for the scenario: the follower ids, real-time or not, keyed or not."""
        with self.lock:
            pending = [run_id for run_id, run in self.runs.items() if run.plant_live and run_id not in self._asked]
        for run_id in pending:
            self._asked.add(run_id)
            key = key_of(SCENARIO, run_id)
            challenge = new_nonce()
            for reply in query(self.session, "scenario", key, protocol_attachment(challenge=challenge),
                               timeout_s=WATCH_QUERY_TIMEOUT_S):
                if reply.ok is None or len(reply.ok.payload) > SCENARIO.max_bytes:
                    continue
                fields = protocol_fields(reply.ok.attachment)
                text, nonce = reply.ok.payload.to_bytes(), hex_field(fields, "nonce", NONCE_BYTES)
                mac = hex_field(fields, "mac", MAC_BYTES)
                bound = self.run_key.bound(nonce) if self.run_key is not None and nonce is not None else None
                if self.run_key is not None and (bound is None or not bound.check(key, text, mac, REPLY, challenge)):
                    continue  # not the plant of a run of our key
                try:
                    data = tomllib.loads(text.decode())
                    ids = [int(f["id"]) for f in data["follower"]]
                    realtime = bool(data.get("sim", {}).get("realtime", False))
                except (UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
                    continue
                with self.lock:
                    run = self.runs[run_id]
                    run.follower_ids, run.realtime, run.keyed = ids, realtime, mac is not None
                    run.plant = str(reply.replier_id.zid) if reply.replier_id is not None else None
                    run.run_key = bound
                    if run.waiting is not None:
                        waiting, run.waiting = run.waiting, None
                        run.take(*waiting, self._reject)
                break

    def fetch_live(self) -> None:
        """Ask each run's plant which followers it counts as live (its answer only: from its session,
        and signed for our challenge when we hold the key)."""
        with self.lock:
            asking = [(run_id, run.plant, run.run_key) for run_id, run in self.runs.items() if run.plant is not None]
        for run_id, plant, run_key in asking:
            key = key_of(LIVE, run_id)
            challenge, attachment = (run_key or RunKey(None)).query_attachment(key)
            for reply in query(self.session, "live", key, attachment, timeout_s=WATCH_QUERY_TIMEOUT_S):
                if reply.ok is None or reply.replier_id is None or str(reply.replier_id.zid) != plant \
                        or len(reply.ok.payload) > LIVE.max_bytes:
                    continue
                if run_key is not None and not run_key.signed(reply.ok, challenge):
                    continue
                try:
                    live = sorted({int(i) for i in json.loads(reply.ok.payload.to_string())})
                except (ValueError, TypeError):
                    continue
                with self.lock:
                    self.runs[run_id].live = live
                break

    def render(self, endpoint: str) -> str:
        lines = [f"sff watch {endpoint}  {time.strftime('%H:%M:%S')}"]
        with self.lock:
            runs = sorted(self.runs.values(), key=lambda r: r.run_id)
            if not runs:
                lines.append(f"  no run seen yet: something listens on {endpoint}, but no plant has declared itself "
                             "there (a router that no plant has reached yet, a plant still opening its session, or "
                             "not an sff endpoint: the endpoint is a plant's or a router's)")
            for run in runs:
                lines += ["", *_render_run(run)]
        return "\n".join(lines)

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()


def _render_run(run: RunView) -> list[str]:
    p = run.progress
    head = f"run {run.run_id}: plant {'live' if run.plant_live else 'gone'}"
    if run.keyed:
        head += ", signed" + ("" if run.run_key is not None else " (not checked: no --run-key-file)")
    starting = p is None and run.plant_live  # the plant is up and has not stepped yet
    if p is not None:
        steps_per_s, factor = run.rates()
        done = 100.0 * p.step / p.steps_total if p.steps_total else 0.0
        head += f", step {p.step}/{p.steps_total} ({done:.0f} %), t = {p.time_s:.2f} s"
        if steps_per_s is not None:
            head += f", {steps_per_s:.0f} steps/s, real-time factor {factor:.2f}"
    elif starting:
        head += ", starting up: waiting for step 0 (the plant starts once every follower has joined)"
    lines = [head]
    live_ids = set(run.live) if run.live is not None else run.agents_live
    ids = run.follower_ids or sorted(live_ids)
    gone = [fid for fid in ids if fid not in live_ids]
    if run.follower_ids is None:
        live = f"followers live {len(live_ids)} (scenario not read yet)"
    else:
        live = f"followers live {len(ids) - len(gone)}/{len(ids)}" + ("" if run.live is not None else " (tokens)")
    missing = ", not joined yet: " if starting else ", gone: "  # before step 0 nobody has left
    lines.append(f"  {live}" + (f"{missing}{_ids(gone)}" if gone else ""))
    if p is not None:
        detail = f"  worst |e1| {p.worst_position_error_m:.3e} m, messages rejected by the plant {p.messages_rejected}"
        if run.realtime:
            detail += f", deadline misses {p.deadline_misses}"
        lines.append(detail)
    if run.forged:
        lines.append(f"  forged progress ignored {run.forged}")
    return lines


def _ids(ids: list[int], limit: int = 20) -> str:
    text = " ".join(map(str, ids[:limit]))
    return text + (f" ... ({len(ids)})" if len(ids) > limit else "")


def watch(session: zenoh.Session, endpoint: str, run_id: str | None, once: bool, interval_s: float, out,
          run_key: RunKey | None = None) -> int:
    """Print the status every interval_s (clearing the terminal), or once after interval_s."""
    view = Watch(session, run_id, run_key)
    try:
        while True:
            deadline = time.monotonic() + interval_s
            while time.monotonic() < deadline:
                view.fetch_scenarios()
                time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
            view.fetch_scenarios()
            view.fetch_live()
            text = view.render(endpoint)
            if once:
                print(text, file=out, flush=True)
                return EXIT_OK if view.runs else EXIT_FAILED
            print("\033[H\033[2J" + text, file=out, flush=True)
            if getattr(out, "cut", False):  # the reader left (`sff watch | head`): nobody sees the next one
                return EXIT_BROKEN_PIPE
    finally:
        view.close()
