"""Forge messages on a live run as a foreign peer that copies the run's identities (issue 10,
defects 4 and 5), run by the fault tests.

    python tests/forge_bus.py RUN_DIR SECONDS

Reads RUN_DIR/processes.json and connects to every process of the run as one more Zenoh peer,
without the run key. It captures a live state sample (the plant's HLC timestamp id) and a sliding
sample (follower 1's), then for SECONDS, against the step it hears: publishes Control, State,
Sliding and Stop messages for the current and next steps under the copied ids, replays the captured
samples unchanged and with the step rewritten (their attachments kept), and asks the launcher to
carry out fault 0 now. It answers every link-report and checkpoint query with a forged reply
until RUN_DIR/summary.json appears. Prints one JSON line: what it sent, whether it had copied the
ids, and how many replies its fault queries got.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import msgpack
import zenoh

from sff.bus.keys import Keys
from sff.bus.messages import Checkpoint, Control, LinkReport, Sliding, State, Stop
from sff.bus.session import open_session


def copied(session: zenoh.Session, stamp_id: bytes) -> zenoh.Timestamp:
    """A timestamp of now that names another session."""
    return zenoh.Timestamp(session.new_timestamp().get_time_as_ntp64(), zenoh.TimestampId(stamp_id))


def main() -> int:
    run_dir, seconds = Path(sys.argv[1]), float(sys.argv[2])
    table = json.loads((run_dir / "processes.json").read_text())
    keys = Keys(table["run_id"])
    session = open_session(connect=[table["endpoint"], *table.get("endpoints", {}).values()])
    try:
        return forge(session, keys, run_dir, seconds)
    finally:
        session.close()


def forge(session: zenoh.Session, keys: Keys, run_dir: Path, seconds: float) -> int:
    captured: dict[str, zenoh.Sample] = {}
    lock = threading.Lock()

    def capture(name: str):
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                captured[name] = sample  # the latest
        return on_sample

    def on_report_query(query: zenoh.Query) -> None:
        fid = int(str(query.key_expr).rsplit("/", 1)[-1])
        query.reply(keys.report(fid), LinkReport(fid, (), "[]").encode())

    def on_checkpoint_query(query: zenoh.Query) -> None:
        fid = int(str(query.key_expr).rsplit("/", 1)[-1])
        query.reply(keys.checkpoint(fid), Checkpoint(fid, 0, (1e3,) * 57).encode())

    entities = [session.declare_subscriber(keys.state(1), capture("state")),
                session.declare_subscriber(keys.sliding(1), capture("sliding")),
                session.declare_queryable(f"{keys.prefix}/report/*", on_report_query),
                session.declare_queryable(keys.checkpoint_all, on_checkpoint_query)]
    deadline = time.monotonic() + 60
    while len(captured) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    sent: dict[str, int] = {}
    fault_replies = 0
    publishers: dict[str, zenoh.Publisher] = {}

    def put(kind: str, key: str, payload: bytes, stamp: zenoh.Timestamp | None, attachment=None) -> None:
        pub = publishers.get(key) or publishers.setdefault(key, session.declare_publisher(key))
        pub.put(payload, timestamp=stamp, attachment=attachment)
        sent[kind] = sent.get(kind, 0) + 1

    end = time.monotonic() + seconds
    while time.monotonic() < end and len(captured) == 2:
        with lock:
            state, sliding = captured["state"], captured["sliding"]
        plant_id, agent_id = bytes(state.timestamp.get_id()), bytes(sliding.timestamp.get_id())
        k = State.decode(state.payload.to_bytes()).step
        for step in (k, k + 1):
            v = (50.0, -50.0, 50.0)
            put("control", keys.control(1), Control(1, step, v, v, v, 1.0, True, step, 0).encode(),
                copied(session, agent_id))
            put("state", keys.state(2), State(step, step * 0.01, v, v).encode(), copied(session, plant_id))
            put("sliding", keys.sliding(1), Sliding(1, step, step * 0.01, step, v).encode(), copied(session, agent_id))
        # The captured samples again: as they were, and with the step moved on (the MAC kept).
        attachment = state.attachment.to_bytes() if state.attachment is not None else None
        put("replay", str(state.key_expr), state.payload.to_bytes(), state.timestamp, attachment)
        items = msgpack.unpackb(state.payload.to_bytes())
        items[1] += 1
        put("replay", str(state.key_expr), msgpack.packb(items), copied(session, plant_id), attachment)
        for reply in session.get(keys.fault("0-start"), timeout=0.2):
            fault_replies += reply.ok is not None
        time.sleep(0.02)
    put("stop", keys.stop, Stop(1, "completed").encode(), copied(session, plant_id) if captured else None)
    deadline = time.monotonic() + 120  # keep answering report queries until the run has written its summary
    while not (run_dir / "summary.json").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    for entity in entities:
        entity.undeclare()
    print(json.dumps({"sent": sent, "copied_ids": len(captured) == 2, "fault_replies": fault_replies}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
