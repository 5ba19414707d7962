"""Publish random and mutated payloads onto a live run's keys (run by the fault tests).

    python tests/fuzz_bus.py RUN_DIR COUNT SEED

Reads RUN_DIR/processes.json for the run id and the endpoints of the plant and of every agent
process (with gossip off a session reaches only what it connects to), connects to all of them as
one more Zenoh peer and publishes COUNT payloads: random bytes, random msgpack, and valid messages of
every type mutated field by field (NaN, inf, wrong types, unknown ids, stale, current and
far-future steps, replayed sequence numbers, bit flips), with and without HLC timestamps. With the run's key in
SFF_RUN_KEY it signs half of them (an insider's garbage: it reaches the decoders and the sender
checks), the other half not (an outsider's: refused by the MAC check). Prints a JSON line with how
many went to each kind of key.
"""

from __future__ import annotations

import json
import math
import random
import sys
import time
from pathlib import Path

import msgpack

from sff.bus.auth import NONCE_BYTES, RunKey, new_nonce
from sff.bus.keys import Keys
from sff.bus.messages import Control, Progress, Sliding, State, Stop, hex_field, protocol_attachment, protocol_fields
from sff.bus.session import open_session

ODD_VALUES = [float("nan"), float("inf"), -float("inf"), "x", None, True, 2**70, -1, [], {}, b"\x00", 1e308, 0]


def valid_messages(step: int, rng: random.Random) -> list[tuple[str, bytes]]:
    v3 = tuple(rng.uniform(-100, 100) for _ in range(3))
    i, j = rng.choice([(1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)])
    return [
        ("state", State(step, step * 0.01, v3, v3).encode()),
        ("sliding", Sliding(j, step, step * 0.01, rng.randrange(0, step + 2), v3).encode()),
        ("control", Control(i, step, v3, v3, v3, 1.0, True, 5, 0).encode()),
        ("stop", Stop(step, "completed").encode()),
        ("progress", Progress(step, 10, 0.1).encode()),
    ]


def mutate(payload: bytes, rng: random.Random) -> bytes:
    how = rng.randrange(4)
    if how == 0:  # bit flips
        data = bytearray(payload)
        for _ in range(rng.randint(1, 4)):
            k = rng.randrange(len(data))
            data[k] ^= 1 << rng.randrange(8)
        return bytes(data)
    items = msgpack.unpackb(payload)
    if how == 1:  # one field replaced by an odd value
        items[rng.randrange(len(items))] = rng.choice(ODD_VALUES)
    elif how == 2:  # truncated or extended
        items = items[: rng.randrange(len(items))] if rng.random() < 0.5 else items + [0.0]
    else:  # ints where floats belong and the other way round
        items = [float(x) if type(x) is int else int(x) if type(x) is float and math.isfinite(x) else x for x in items]
    try:
        return msgpack.packb(items)
    except (OverflowError, TypeError, ValueError):
        return payload[: len(payload) // 2]


def main() -> int:
    run_dir, count, seed = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    table = json.loads((run_dir / "processes.json").read_text())
    keys = Keys(table["run_id"])
    rng = random.Random(seed)
    session = open_session(connect=[table["endpoint"], *table.get("endpoints", {}).values()])
    try:
        return fuzz(session, keys, count, rng)
    finally:
        session.close()  # a session with a callback subscriber keeps the process alive otherwise


def instance_key(session, keys: Keys) -> RunKey:
    """The run's key (SFF_RUN_KEY) bound to the run instance the plant names in its scenario reply:
    an insider's, whose MACs pass."""
    run_key = RunKey.from_environment()
    for reply in session.get(keys.scenario, attachment=protocol_attachment(challenge=new_nonce()), timeout=5.0):
        if reply.ok is not None:
            nonce = hex_field(protocol_fields(reply.ok.attachment), "nonce", NONCE_BYTES)
            if nonce is not None:
                return run_key.bound(nonce)
    return run_key


def fuzz(session, keys: Keys, count: int, rng: random.Random) -> int:
    run_key = instance_key(session, keys)
    current = {"step": 0}
    me = str(session.zid())

    def on_progress(sample) -> None:
        if sample.timestamp is not None and str(sample.timestamp.get_id()) == me:
            return  # our own garbage
        try:
            current["step"] = Progress.decode(sample.payload.to_bytes()).step
        except Exception:
            pass

    sub = session.declare_subscriber(keys.progress, on_progress)
    key_of = {
        "state": lambda: keys.state(rng.choice([1, 2, 3, 4, 77])),
        "sliding": lambda: keys.sliding(rng.choice([1, 2, 3, 9])),
        "control": lambda: keys.control(rng.choice([1, 2, 3, 5])),
        "stop": lambda: keys.stop,
        "progress": lambda: keys.progress,
    }
    publishers = {}
    sent: dict[str, int] = {}
    deadline = time.monotonic() + 120
    for n in range(count):
        if time.monotonic() > deadline:
            break
        kind = rng.choice(list(key_of))
        step = max(0, current["step"] + rng.choice([0, 0, 1, 2, -1, -50, 10**6]))
        payload = dict(valid_messages(step, rng))[kind]
        roll = rng.random()
        if roll < 0.15:
            payload = rng.randbytes(rng.randrange(0, 64))
        elif roll < 0.25:
            payload = msgpack.packb(rng.choice([None, 1, "x", [1, 2], {"a": 1}, [rng.random()] * 20]))
        elif roll < 0.75:
            payload = mutate(payload, rng)
        # else: a well-formed message, but from this session, which is nobody on the run
        key = key_of[kind]()
        pub = publishers.get(key) or publishers.setdefault(key, session.declare_publisher(key))
        attachment = run_key.sign(key, payload) if rng.random() < 0.5 else None
        if rng.random() < 0.8:
            pub.put(payload, timestamp=session.new_timestamp(), attachment=attachment)
        else:
            pub.put(payload, attachment=attachment)
        sent[kind] = sent.get(kind, 0) + 1
        if n % 200 == 0:
            time.sleep(0.005)  # let the run breathe: the point is hostile input, not a flood
    sub.undeclare()
    print(json.dumps(sent))
    return 0


if __name__ == "__main__":
    sys.exit(main())
