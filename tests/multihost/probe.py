"""A foreign Zenoh session for the security tests: it tries to join a run's bus, listens on some
keys, publishes on others, and prints one JSON line of what happened. Run as a script (inside a
test's network namespace); it imports zenoh only.

    python probe.py --connect tls/10.77.77.1:7447 [--config FILE] [--listen-key KEY ...]
                    [--put KEY ...] [--listen-s 1.0]

Output: {"opened": false, "error": "..."} when the session cannot be opened, else
{"opened": true, "received": {KEY: count}, "put": n}.
"""

from __future__ import annotations

import argparse
import json
import time

import zenoh


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--config")
    parser.add_argument("--listen-key", action="append", default=[])
    parser.add_argument("--put", action="append", default=[])
    parser.add_argument("--listen-s", type=float, default=1.0)
    parser.add_argument("--get", action="append", default=[], help="query KEY and count the replies")
    args = parser.parse_args()

    conf = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("connect/timeout_ms", "3000")
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as error:
        print(json.dumps({"opened": False, "error": str(error).splitlines()[0][:300]}))
        return
    received = {key: 0 for key in args.listen_key}

    def counter(key):
        def on_sample(sample):
            received[key] += 1
        return on_sample

    subscribers = [session.declare_subscriber(key, counter(key)) for key in args.listen_key]
    puts = 0
    deadline = time.monotonic() + args.listen_s
    while time.monotonic() < deadline:
        for key in args.put:
            session.put(key, b"\x93\x01\x02\x03")  # msgpack [1, 2, 3]: well-formed, not a message of ours
            puts += 1
        time.sleep(0.01)
    for subscriber in subscribers:
        subscriber.undeclare()
    replies = {key: sum(1 for reply in session.get(key, timeout=2.0) if reply.ok is not None) for key in args.get}
    session.close()
    print(json.dumps({"opened": True, "received": received, "put": puts, "replies": replies}))


if __name__ == "__main__":
    main()
