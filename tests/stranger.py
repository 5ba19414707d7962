"""A stranger on a run's bus: a plain Zenoh peer - no sff code, no run key - that plays with
liveliness tokens, records a run's signed samples and replays them (into a later run, or the same
one), or floods a key with large forged puts. Used by tests/faults/test_trust.py.

    python tests/stranger.py tokens RUN_ID SECONDS ENDPOINT...
    python tests/stranger.py hold-token KEY SECONDS ENDPOINT...
    python tests/stranger.py record FILE SECONDS KEY_EXPR[,KEY_EXPR...] ENDPOINT...
    python tests/stranger.py replay FILE SECONDS ENDPOINT...
    python tests/stranger.py flood KEY MIB RATE_PER_S SECONDS ENDPOINT...
    python tests/stranger.py answer KEY SECONDS ENDPOINT...
    python tests/stranger.py swallow KEY_EXPR[,KEY_EXPR...] SECONDS ENDPOINT...

Each prints one JSON line of what it did. It connects to the endpoints given (sff's sessions do
no scouting and no gossip: a peer reaches only what it connects to).
"""

from __future__ import annotations

import json
import os
import random
import signal
import sys
import time

import zenoh


def open_session(endpoints: list[str]) -> zenoh.Session:
    """A peer (or, with STRANGER_MODE=client, a client: then the plant routes for it as for its agents)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(os.environ.get("STRANGER_MODE", "peer")))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("connect/timeout_ms", "30000")  # a client waits for its plant to listen
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 500}))
    return zenoh.open(conf)


def tokens(session: zenoh.Session, run_id: str, seconds: float) -> dict:
    """Tokens that name follower 2 in other forms, wildcards, the exact form blinking, and a flood."""
    liveliness, done = session.liveliness(), {"declared": 0}

    def blink(key: str, hold_s: float) -> None:
        token = liveliness.declare_token(key)
        done["declared"] += 1
        time.sleep(hold_s)
        token.undeclare()

    end = time.monotonic() + seconds
    blink("sff/*/alive/agent/02", 0.5)  # what removed follower 2 for 1,138 steps (issue 16, case 1)
    blink(f"sff/{run_id}/alive/agent/**", 0.3)
    rng = random.Random(16)
    forms = ["2", "02", "002", "+2", "3", "9", "0", "10000", "*", "2/x", "１"]
    while time.monotonic() < end:
        blink(f"sff/{run_id}/alive/agent/2", 0.05)  # the exact form of a live follower, declared and undeclared
        held = [liveliness.declare_token(f"sff/{run_id}/alive/agent/{rng.choice(forms)}") for _ in range(20)]
        done["declared"] += len(held)
        time.sleep(0.02)
        for token in held:
            token.undeclare()
    return done


def hold_token(session: zenoh.Session, key: str, seconds: float) -> dict:
    token = session.liveliness().declare_token(key)
    print("holding", flush=True)
    time.sleep(seconds)
    token.undeclare()
    return {"held": key}


def record(session: zenoh.Session, path: str, seconds: float, key_exprs: str) -> dict:
    samples = []

    def on_sample(sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else b""
        samples.append({"key": str(sample.key_expr), "payload": sample.payload.to_bytes().hex(),
                        "attachment": attachment.hex()})

    subscribers = [session.declare_subscriber(k, on_sample) for k in key_exprs.split(",")]
    print("recording", flush=True)
    time.sleep(seconds)
    for subscriber in subscribers:
        subscriber.undeclare()
    with open(path, "w") as f:
        json.dump(samples, f)
    return {"recorded": len(samples), "keys": sorted({s["key"] for s in samples})}


def replay(session: zenoh.Session, path: str, seconds: float) -> dict:
    """Every recorded sample, payload and attachment (its MAC) unchanged, again and again."""
    with open(path) as f:
        samples = json.load(f)
    publishers = {}
    sent, end = 0, time.monotonic() + seconds
    while time.monotonic() < end and samples:
        for s in samples:
            key = s["key"]
            publisher = publishers.get(key) or publishers.setdefault(key, session.declare_publisher(key))
            publisher.put(bytes.fromhex(s["payload"]), attachment=bytes.fromhex(s["attachment"]) or None,
                          timestamp=session.new_timestamp())
            sent += 1
        time.sleep(0.01)
    return {"replayed": sent}


def flood(session: zenoh.Session, key: str, mib: float, rate: float, seconds: float) -> dict:
    """Large puts with a fake 16-byte signature (issue 16: 15 MiB on control/1 at 40/s took the
    plant from 201 MB to 2.1 GB in 8 s)."""
    publisher = session.declare_publisher(key)
    payload = os.urandom(int(mib * 2**20))
    start, sent = time.monotonic(), 0
    while time.monotonic() - start < seconds:
        publisher.put(payload, attachment=b"\0" * 16)
        sent += 1
        time.sleep(max(0.0, start + sent / rate - time.monotonic()))
    return {"flooded": sent, "bytes": sent * len(payload)}


def answer(session: zenoh.Session, key: str, seconds: float) -> dict:
    """A queryable on a plant's key (the scenario) that answers first: by turns a refusal of the
    agent's protocol version (an error reply, which cannot be signed) and a reply with no
    attachment and no scenario."""
    answered = {"refusals": 0, "garbage": 0}

    def on_query(query: zenoh.Query) -> None:
        if (answered["refusals"] + answered["garbage"]) % 2 == 0:
            answered["refusals"] += 1
            query.reply_err(b"this plant speaks sff protocol 9; the query named protocol 2 (attachment "
                            b"sff-protocol=N): the agent is refused")
        else:
            answered["garbage"] += 1
            query.reply(key, b"not a scenario")

    queryable = session.declare_queryable(key, on_query)
    print("answering", flush=True)
    time.sleep(seconds)
    queryable.undeclare()
    return answered


def swallow(session: zenoh.Session, key_exprs: str, seconds: float) -> dict:
    """Queryables declared *complete* that never answer (issue 25: Zenoh's default query target gave
    such a queryable every query of its key: faults not carried out, pings and link reports lost)."""
    taken = {"queries": 0}

    def on_query(query: zenoh.Query) -> None:
        taken["queries"] += 1  # and no reply: the query waits for its timeout

    queryables = [session.declare_queryable(k, on_query, complete=True) for k in key_exprs.split(",")]
    stopped = []
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(True))  # a SIGTERM ends it early, with its report
    print("swallowing", flush=True)
    end = time.monotonic() + seconds
    while not stopped and time.monotonic() < end:
        time.sleep(0.05)
    for queryable in queryables:
        queryable.undeclare()
    return taken


def main() -> int:
    command, *args = sys.argv[1:]
    if command == "tokens":
        run_id, seconds, *endpoints = args
        work = lambda s: tokens(s, run_id, float(seconds))
    elif command == "hold-token":
        key, seconds, *endpoints = args
        work = lambda s: hold_token(s, key, float(seconds))
    elif command == "record":
        path, seconds, key_exprs, *endpoints = args
        work = lambda s: record(s, path, float(seconds), key_exprs)
    elif command == "replay":
        path, seconds, *endpoints = args
        work = lambda s: replay(s, path, float(seconds))
    elif command == "answer":
        key, seconds, *endpoints = args
        work = lambda s: answer(s, key, float(seconds))
    elif command == "swallow":
        key_exprs, seconds, *endpoints = args
        work = lambda s: swallow(s, key_exprs, float(seconds))
    elif command == "flood":
        key, mib, rate, seconds, *endpoints = args
        work = lambda s: flood(s, key, float(mib), float(rate), float(seconds))
    else:
        raise SystemExit(f"unknown command {command}")
    session = open_session(endpoints)
    try:
        print(json.dumps(work(session)), flush=True)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
