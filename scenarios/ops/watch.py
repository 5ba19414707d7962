"""``sff watch``: the live status of the runs on a bus, in the terminal.

A Zenoh client of the given endpoint (a plant or a router) that listens to every run's
``progress`` messages and liveliness tokens, and asks each new run's plant for its scenario (for
the follower ids). Per run: the plant's liveliness, each follower's, the step, the step rate and
the real-time factor (over the last few seconds), the worst position error, the messages the
plant rejected and, in real-time mode, the deadline misses. It only listens: it publishes
nothing and declares no token.
"""

from __future__ import annotations

import threading
import time
import tomllib
from collections import deque
from dataclasses import dataclass, field

import zenoh

from bus.keys import RUN_ID_PATTERN
from bus.messages import MessageRejected, Progress, protocol_attachment
from bus.process import EXIT_FAILED, EXIT_OK

RATE_WINDOW_S = 3.0


@dataclass
class RunView:
    run_id: str
    plant_live: bool = False
    agents_live: set[int] = field(default_factory=set)
    follower_ids: list[int] | None = None
    realtime: bool = False
    progress: Progress | None = None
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


class Watch:
    def __init__(self, session: zenoh.Session, run_id: str | None = None) -> None:
        self.session = session
        self.prefix = f"sff/{run_id}" if run_id else "sff/*"
        self.runs: dict[str, RunView] = {}
        self.lock = threading.Lock()
        self._asked: set[str] = set()
        self.rejected = 0  # progress messages that were not ours
        self._entities = [
            session.declare_subscriber(f"{self.prefix}/progress", self._on_progress),
            session.liveliness().declare_subscriber(f"{self.prefix}/alive/**", self._on_alive, history=True),
        ]

    def _run(self, key: str) -> RunView | None:
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != "sff" or not RUN_ID_PATTERN.fullmatch(parts[1]):
            return None
        return self.runs.setdefault(parts[1], RunView(parts[1]))

    def _on_progress(self, sample: zenoh.Sample) -> None:
        try:
            progress = Progress.decode(sample.payload.to_bytes())
        except MessageRejected:
            self.rejected += 1
            return
        with self.lock:
            run = self._run(str(sample.key_expr))
            if run is not None:
                run.progress = progress
                run.history.append((time.monotonic(), progress.step, progress.time_s))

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
        """Ask each run's plant, once, for the scenario: the follower ids, real-time or not."""
        with self.lock:
            pending = [run_id for run_id, run in self.runs.items() if run.plant_live and run_id not in self._asked]
        for run_id in pending:
            self._asked.add(run_id)
            for reply in self.session.get(f"sff/{run_id}/scenario", timeout=2.0, attachment=protocol_attachment()):
                if reply.ok is None:
                    continue
                try:
                    data = tomllib.loads(reply.ok.payload.to_string())
                    ids = [int(f["id"]) for f in data["follower"]]
                    realtime = bool(data.get("sim", {}).get("realtime", False))
                except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
                    continue
                with self.lock:
                    self.runs[run_id].follower_ids, self.runs[run_id].realtime = ids, realtime
                break

    def render(self, endpoint: str) -> str:
        lines = [f"sff watch {endpoint}  {time.strftime('%H:%M:%S')}"]
        with self.lock:
            runs = sorted(self.runs.values(), key=lambda r: r.run_id)
            if not runs:
                lines.append("  no run seen yet (is the endpoint a plant's or a router's?)")
            for run in runs:
                lines += ["", *_render_run(run)]
        return "\n".join(lines)

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()


def _render_run(run: RunView) -> list[str]:
    p = run.progress
    head = f"run {run.run_id}: plant {'live' if run.plant_live else 'gone'}"
    if p is not None:
        steps_per_s, factor = run.rates()
        done = 100.0 * p.step / p.steps_total if p.steps_total else 0.0
        head += f", step {p.step}/{p.steps_total} ({done:.0f} %), t = {p.time_s:.2f} s"
        if steps_per_s is not None:
            head += f", {steps_per_s:.0f} steps/s, real-time factor {factor:.2f}"
    lines = [head]
    ids = run.follower_ids or sorted(run.agents_live)
    gone = [fid for fid in ids if fid not in run.agents_live]
    live = f"followers live {len(ids) - len(gone)}/{len(ids)}" if run.follower_ids else \
        f"followers live {len(run.agents_live)} (scenario not read yet)"
    lines.append(f"  {live}" + (f", gone: {_ids(gone)}" if gone else ""))
    if p is not None:
        detail = f"  worst |e1| {p.worst_position_error_m:.3e} m, messages rejected by the plant {p.messages_rejected}"
        if run.realtime:
            detail += f", deadline misses {p.deadline_misses}"
        lines.append(detail)
    return lines


def _ids(ids: list[int], limit: int = 20) -> str:
    text = " ".join(map(str, ids[:limit]))
    return text + (f" ... ({len(ids)})" if len(ids) > limit else "")


def watch(session: zenoh.Session, endpoint: str, run_id: str | None, once: bool, interval_s: float, out) -> int:
    """Print the status every interval_s (clearing the terminal), or once after interval_s."""
    view = Watch(session, run_id)
    try:
        while True:
            deadline = time.monotonic() + interval_s
            while time.monotonic() < deadline:
                view.fetch_scenarios()
                time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
            view.fetch_scenarios()
            text = view.render(endpoint)
            if once:
                print(text, file=out, flush=True)
                return EXIT_OK if view.runs else EXIT_FAILED
            print("\033[H\033[2J" + text, file=out, flush=True)
    finally:
        view.close()
