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
import queue
import sys
import time
import tomllib

import msgpack
import numpy as np
import zenoh

PROTOCOL = 1  # PROTOCOL.md, "Versions"
TAG_STATE, TAG_SLIDING, TAG_CONTROL, TAG_STOP, TAG_REPORT = 1, 2, 3, 5, 6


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
    conf.insert_json5("transport/link/tx/lease", "500")
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    session = zenoh.open(conf)
    try:
        return run(session, args, fid, prefix)
    finally:
        session.close()


def run(session: zenoh.Session, args, fid: int, prefix: str) -> int:
    # 1. The scenario, from the plant's queryable, naming our protocol version.
    scenario, deadline = None, time.monotonic() + args.timeout_s
    while scenario is None and time.monotonic() < deadline:
        for reply in session.get(f"{prefix}/scenario", timeout=1.0, attachment=f"sff-protocol={args.protocol}"):
            if reply.ok is None:
                print(f"refused: {reply.err.payload.to_string()}", file=sys.stderr)
                return 2
            theirs = reply.ok.attachment.to_string() if reply.ok.attachment is not None else "none"
            if theirs != f"sff-protocol={args.protocol}":
                print(f"refused: the plant speaks {theirs}, this agent sff-protocol={args.protocol}", file=sys.stderr)
                return 2
            scenario = tomllib.loads(reply.ok.payload.to_string())
    if scenario is None:
        print("no plant answered", file=sys.stderr)
        return 1
    follower = Follower(scenario, fid)

    # 2. Subscriptions, publishers, the report queryable; then the liveliness token.
    inbox: queue.Queue = queue.Queue()
    state_sub = session.declare_subscriber(f"{prefix}/state/{fid}", lambda s: inbox.put(("state", s.payload.to_bytes())))
    stop_sub = session.declare_subscriber(f"{prefix}/stop", lambda s: inbox.put(("stop", s.payload.to_bytes())))
    report = msgpack.packb([TAG_REPORT, fid, [], "[]"])
    queryable = session.declare_queryable(f"{prefix}/report/{fid}", lambda q: q.reply(f"{prefix}/report/{fid}", report))
    sliding_pub = session.declare_publisher(f"{prefix}/sliding/{fid}", congestion_control=zenoh.CongestionControl.BLOCK)
    control_pub = session.declare_publisher(f"{prefix}/control/{fid}", congestion_control=zenoh.CongestionControl.BLOCK)
    token = session.liveliness().declare_token(f"{prefix}/alive/agent/{fid}")

    # 3. The step cycle: a State for step k -> Sliding(k) to the neighbours, Control(k) to the plant.
    sent, last_step = 0, -1
    timeout_s = scenario["sim"]["startup_timeout_s"]
    try:
        while True:
            try:
                kind, payload = inbox.get(timeout=timeout_s)
            except queue.Empty:
                print(f"no state for step {last_step + 1} within {timeout_s} s", file=sys.stderr)
                return 1
            message = msgpack.unpackb(payload)
            if kind == "stop":
                return 0 if message[0] == TAG_STOP else 1
            if message[0] != TAG_STATE or message[1] <= last_step:
                continue
            timeout_s = scenario["sim"]["step_timeout_s"]
            _, k, t, x, y, z, vx, vy, vz, _present = message
            thrust, s = follower.step(t, np.array([x, y, z]), np.array([vx, vy, vz]))
            sliding_pub.put(msgpack.packb([TAG_SLIDING, fid, k, t, sent, *floats(s)]),
                            timestamp=session.new_timestamp())
            sent += 1
            control_pub.put(msgpack.packb([TAG_CONTROL, fid, k, *floats(thrust), *floats(s), 0.0, 0.0, 0.0, 0.0,
                                           False, sent, 0]), timestamp=session.new_timestamp())
            last_step = k
    finally:
        for entity in (token, queryable, state_sub, stop_sub, sliding_pub, control_pub):
            entity.undeclare()


if __name__ == "__main__":
    sys.exit(main())
