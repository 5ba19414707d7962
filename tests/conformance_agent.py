"""A foreign agent written from docs/PROTOCOL.md alone: it imports zenoh, msgpack and numpy (and
the standard library), none of sff's packages. It takes one follower's place in a run and
commands the protocol's reference law "pd" (or "none"), sending s_i (13) every step.

    python conformance_agent.py --id I --run-id ID --connect ENDPOINT [--protocol N]

Exit codes: 0 the run ended (a Stop arrived), 1 the run failed, 2 refused or bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import sys
import time
import tomllib

import msgpack
import numpy as np
import zenoh

PROTOCOL = 2  # PROTOCOL.md, "Versions"
TAG_STATE, TAG_SLIDING, TAG_CONTROL, TAG_STOP, TAG_REPORT, TAG_PING, TAG_PONG = 1, 2, 3, 5, 6, 8, 9


def sig(x: np.ndarray, exponent: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** exponent


class Follower:
    """What the law needs of the resolved scenario (PROTOCOL.md, "The law of a foreign agent")."""

    def __init__(self, scenario: dict, fid: int) -> None:
        ids = [f["id"] for f in scenario["follower"]]
        if fid not in ids:
            raise SystemExit(f"follower {fid} is not in the scenario (ids {ids})")
        me = scenario["follower"][ids.index(fid)]
        self.law = me.get("law", scenario["controller"]["law"])
        if self.law not in ("pd", "none"):
            raise SystemExit(f"this agent implements laws 'pd' and 'none'; the scenario gives follower {fid} "
                             f"{self.law!r}")
        c, orbit = scenario["controller"], scenario["orbit"]
        self.a, self.b, self.g_over_h, self.p_over_q = c["a"], c["b"], c["g"] / c["h"], c["p"] / c["q"]
        self.n = math.sqrt(orbit["mu_m3_s2"] / orbit["radius_m"] ** 3)
        self.mass = me["mass_kg"]
        self.desired = me["desired"]
        pd = me.get("pd", {})
        self.kp, self.kd = pd.get("kp_per_s2", 0.0), pd.get("kd_per_s", 0.0)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = self.desired
        if d["kind"] == "pco":
            rho, theta = d["rho_m"], self.n * t + math.radians(d["phase_deg"])
            c, s = math.cos(theta), math.sin(theta)
            return (rho * np.array([-c, 0.5 * s, s]), rho * self.n * np.array([s, 0.5 * c, c]),
                    rho * self.n**2 * np.array([c, -0.5 * s, -s]))
        return np.array([d["offset_m"], 0.0, 0.0]), np.zeros(3), np.zeros(3)

    def step(self, t: float, position: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q_d, v_d, a_d = self.reference(t)
        e1, e2 = position - q_d, velocity - v_d
        s = e1 + self.a * sig(e1, self.g_over_h) + self.b * sig(e2, self.p_over_q)  # (13)
        if self.law == "none":
            return np.zeros(3), s
        return self.mass * (a_d - self.kp * e1 - self.kd * e2), s


def floats(values) -> list[float]:
    return [float(v) for v in values]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--id", type=int, required=True)
    parser.add_argument("--run-id", required=True)
    parser.add_argument("--connect", required=True)
    parser.add_argument("--protocol", type=int, default=PROTOCOL)
    parser.add_argument("--timeout-s", type=float, default=60.0)
    args = parser.parse_args()
    fid, prefix = args.id, f"sff/{args.run_id}"

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("connect/timeout_ms", str(int(args.timeout_s * 1000)))
    conf.insert_json5("transport/link/tx/lease", "10000")
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    session = zenoh.open(conf)
    try:
        return run(session, args, fid, prefix)
    finally:
        session.close()


def run(session: zenoh.Session, args, fid: int, prefix: str) -> int:
    # 1. The scenario, from the plant's queryable, naming our protocol version and a fresh challenge
    # (an unsigned run: no MAC to check; the reply names the run instance's nonce).
    scenario, deadline = None, time.monotonic() + args.timeout_s
    while scenario is None and time.monotonic() < deadline:
        query = f"sff-protocol={args.protocol};challenge={os.urandom(16).hex()}"
        for reply in session.get(f"{prefix}/scenario", timeout=1.0, attachment=query):
            if reply.ok is None:
                print(f"refused: {reply.err.payload.to_string()}", file=sys.stderr)
                return 2
            theirs = reply.ok.attachment.to_string() if reply.ok.attachment is not None else "none"
            version, *fields = theirs.split(";")
            if version != f"sff-protocol={args.protocol}" or not any(f.startswith("nonce=") for f in fields):
                print(f"refused: the plant speaks {theirs}, this agent sff-protocol={args.protocol}", file=sys.stderr)
                return 2
            scenario = tomllib.loads(reply.ok.payload.to_string())
    if scenario is None:
        print("no plant answered", file=sys.stderr)
        return 1
    follower = Follower(scenario, fid)

    # 2. Subscriptions, publishers, the report queryable (Pings and the report); then the token.
    inbox: queue.Queue = queue.Queue()
    state_sub = session.declare_subscriber(f"{prefix}/state/{fid}", lambda s: inbox.put(("state", s.payload.to_bytes())))
    stop_sub = session.declare_subscriber(f"{prefix}/stop", lambda s: inbox.put(("stop", s.payload.to_bytes())))
    sliding_pub = session.declare_publisher(f"{prefix}/sliding/{fid}", congestion_control=zenoh.CongestionControl.BLOCK)
    control_pub = session.declare_publisher(f"{prefix}/control/{fid}", congestion_control=zenoh.CongestionControl.BLOCK)
    latest = {"state_step": -1, "sliding": None, "control": None}  # what we hold and last put, by step

    def on_query(query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        key = f"{prefix}/report/{fid}"
        if not payload:  # the plant's request for our link report, at the end: we report nothing
            query.reply(key, msgpack.packb([TAG_REPORT, fid, [], "[]"]))
            return
        ping = msgpack.unpackb(payload)
        if ping[0] != TAG_PING:
            return
        for what, publisher in (("sliding", sliding_pub), ("control", control_pub)):  # what may have been lost
            if latest[what] is not None and latest[what][0] == ping[1]:
                publisher.put(latest[what][1], timestamp=session.new_timestamp())
        query.reply(key, msgpack.packb([TAG_PONG, fid, latest["state_step"]]))

    queryable = session.declare_queryable(f"{prefix}/report/{fid}", on_query)
    token = session.liveliness().declare_token(f"{prefix}/alive/agent/{fid}")

    # 3. The step cycle: a State for step k -> Sliding(k) to the neighbours, Control(k) to the plant.
    # (This law uses no neighbour's s_j, so a State again with a new membership changes nothing.)
    sent, last_step = 0, -1
    try:
        while True:
            try:
                kind, payload = inbox.get(timeout=args.timeout_s)
            except queue.Empty:
                print(f"no state for step {last_step + 1} within {args.timeout_s} s", file=sys.stderr)
                return 1
            message = msgpack.unpackb(payload)
            if kind == "stop":
                return 0 if message[0] == TAG_STOP else 1
            if message[0] != TAG_STATE or message[1] <= last_step:
                continue  # a repeat of a State we hold
            _, k, t, x, y, z, vx, vy, vz, _present = message
            latest["state_step"] = k
            thrust, s = follower.step(t, np.array([x, y, z]), np.array([vx, vy, vz]))
            sliding = msgpack.packb([TAG_SLIDING, fid, k, t, sent, *floats(s)])
            latest["sliding"] = (k, sliding)
            sliding_pub.put(sliding, timestamp=session.new_timestamp())
            sent += 1
            control = msgpack.packb([TAG_CONTROL, fid, k, *floats(thrust), *floats(s), 0.0, 0.0, 0.0, 0.0, False, sent, 0])
            latest["control"] = (k, control)
            control_pub.put(control, timestamp=session.new_timestamp())
            last_step = k
    finally:
        for entity in (token, queryable, state_sub, stop_sub, sliding_pub, control_pub):
            entity.undeclare()


if __name__ == "__main__":
    sys.exit(main())
