"""The messaging floor on a ring: the least a lockstep step can cost with one process per follower.

``sff bench`` measures sff's rings against this. ``shared/bench/floor.py`` (the project's
yardstick at N = 3) runs the three-phase step on a complete graph, where every agent connects to
every other: at N = 100 that is 10,000 sliding messages a step and 100 x 100 connections, no
measure of a ring. This is the same step reduced to its messages, on the ring and with the
transport settings sff's own processes use (peer mode, gossip and multicast off, explicit
connections to the plant and the two neighbours only, the same lease and one-worker Zenoh
runtimes), so that its time per step at N = 10, 30, 100 says what the machine allows any design
of this kind, and sff's ratios can be read against the floor's own:

    plant --state(k)--> follower i --s_i(k)--> i-1, i+1 --u_i(k)--> plant, repeated.

No physics, no law, no validation, no signatures, no recording. Usage (prints one line):

    python -m scenarios.bench.ringfloor N STEPS PORT [CPUS]   # ports PORT (plant) .. PORT + N (followers)

CPUS (``0,1,0,...``: the plant's, then each follower's) pins the processes as ``sff run`` does
(``processes.pin_cpus``), so that sff and its floor are compared with the same placement.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import msgpack
import zenoh

LEASE_MS = 10_000  # bus.lease_s of the shipped scenarios
STARTING_AT_ONCE = 2 * (os.cpu_count() or 1)  # as the launcher: start-up is CPU-bound
RESEND_S = 0.5  # a follower waiting for its neighbours puts its s_i again (one lost to a start-up race)
STALL_S = 30.0


def _session(listen: str, connect: list[str]) -> zenoh.Session:
    config = zenoh.Config()
    for key, value in (("mode", "peer"), ("scouting/multicast/enabled", False), ("scouting/gossip/enabled", False),
                       ("listen/endpoints", [listen]), ("connect/endpoints", connect),
                       ("transport/link/tx/lease", LEASE_MS)):
        config.insert_json5(key, json.dumps(value))
    return zenoh.open(config)


def _endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def follower(i: int, n: int, port: int) -> None:
    left, right = (i - 1) % n, (i + 1) % n
    # Each ring link is opened by one side: i connects to i - 1, and the last follower to the first.
    connect = [_endpoint(port)] + ([_endpoint(port + i)] if i > 0 else [])
    if i == n - 1 and n > 2:
        connect.append(_endpoint(port + 1))
    session = _session(_endpoint(port + 1 + i), connect)
    lock = threading.Condition()
    states: dict[int, bool] = {}
    heard: dict[int, set] = {}

    def on_state(sample: zenoh.Sample) -> None:
        message = msgpack.unpackb(sample.payload.to_bytes())
        with lock:
            states[message["k"]] = message.get("stop", False)
            lock.notify()

    def on_sliding(sample: zenoh.Sample) -> None:
        message = msgpack.unpackb(sample.payload.to_bytes())
        with lock:
            heard.setdefault(message["k"], set()).add(message["i"])
            lock.notify()

    entities = [session.declare_subscriber(f"ringfloor/state/{i}", on_state),
                session.declare_subscriber(f"ringfloor/s/{left}", on_sliding),
                session.declare_subscriber(f"ringfloor/s/{right}", on_sliding)]
    sliding = session.declare_publisher(f"ringfloor/s/{i}")
    control = session.declare_publisher(f"ringfloor/u/{i}")
    ready = session.declare_publisher("ringfloor/ready")
    print("declared", flush=True)  # the parent starts the next follower
    neighbours = len({left, right} - {i})
    parent = os.getppid()

    def orphaned() -> bool:  # the plant process is gone (killed by a timeout, say): leave too
        return os.getppid() != parent

    try:
        while len(list(session.info.peers_zid())) < 1 + neighbours:  # the plant and both neighbours connected
            if orphaned():
                return
            time.sleep(0.05)
        ready.put(msgpack.packb(i))
        k = 0
        while True:
            with lock:
                while k not in states:
                    if not lock.wait(1.0):
                        if orphaned():
                            return
                        ready.put(msgpack.packb(i))
                if states.pop(k):
                    break
            payload = msgpack.packb({"k": k, "i": i, "s": [0.1, 0.2, 0.3], "t": time.time()})
            sliding.put(payload)
            with lock:
                while len(heard.get(k, ())) < neighbours:
                    if not lock.wait(RESEND_S):
                        if orphaned():
                            return
                        sliding.put(payload)
                heard.pop(k, None)
            control.put(msgpack.packb({"k": k, "i": i, "u": [0.0, 0.0, 0.0]}))
            k += 1
    finally:
        for entity in entities:
            entity.undeclare()
        session.close()


def _check(children: list[subprocess.Popen]) -> None:
    for i, child in enumerate(children):
        if child.poll() is not None:
            raise SystemExit(f"ringfloor: follower {i} exited with {child.returncode}")


def plant(n: int, steps: int, port: int, cpus: list[int] | None = None) -> float:
    """Start the N followers, run STEPS lockstep steps, return steps/s."""
    if cpus:
        os.sched_setaffinity(0, {cpus[0]})  # before the session starts its threads
    session = _session(_endpoint(port), [])
    lock = threading.Condition()
    ready: set[int] = set()
    controls: dict[int, int] = {}

    def on_ready(sample: zenoh.Sample) -> None:
        with lock:
            ready.add(msgpack.unpackb(sample.payload.to_bytes()))
            lock.notify()

    def on_control(sample: zenoh.Sample) -> None:
        message = msgpack.unpackb(sample.payload.to_bytes())
        with lock:
            controls[message["k"]] = controls.get(message["k"], 0) + 1
            lock.notify()

    entities = [session.declare_subscriber("ringfloor/ready", on_ready),
                session.declare_subscriber("ringfloor/u/*", on_control)]
    publishers = [session.declare_publisher(f"ringfloor/state/{i}") for i in range(n)]
    children: list[subprocess.Popen] = []
    try:
        starting: list[subprocess.Popen] = []
        for i in range(n):
            if len(starting) >= STARTING_AT_ONCE:
                starting.pop(0).stdout.readline()
            child = subprocess.Popen([sys.executable, "-P", "-m", "sff.scenarios.bench.ringfloor", "follower", str(i), str(n),
                                      str(port)],
                                     stdout=subprocess.PIPE, text=True)
            if cpus:
                os.sched_setaffinity(child.pid, {cpus[1 + i]})  # still importing: its threads inherit it
            children.append(child)
            starting.append(child)
        deadline = time.monotonic() + 60.0 + n
        with lock:
            while len(ready) < n:
                lock.wait(1.0)
                _check(children)
                if time.monotonic() > deadline:
                    raise SystemExit(f"ringfloor: {n - len(ready)} followers not ready within {60 + n} s")
        time.sleep(0.5)  # their subscriptions reach their neighbours
        start = time.perf_counter()
        for k in range(steps):
            for publisher in publishers:
                publisher.put(msgpack.packb({"k": k, "q": [0.0] * 6, "t": k * 0.01}))
            with lock:
                waited_from = time.monotonic()
                while controls.get(k, 0) < n:
                    if not lock.wait(1.0):
                        _check(children)
                        if time.monotonic() - waited_from > STALL_S:
                            raise SystemExit(f"ringfloor: stalled at step {k}")
                controls.pop(k)
        elapsed = time.perf_counter() - start
        for publisher in publishers:
            publisher.put(msgpack.packb({"k": steps, "stop": True}))
        for child in children:
            child.wait(10)
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
                child.wait()
        for entity in entities:
            entity.undeclare()
        session.close()
    print(f"ringfloor N={n}: {steps} steps in {elapsed:.3f} s = {steps / elapsed:.0f} steps/s "
          f"({elapsed / steps * 1e6:.0f} us/step)")
    return steps / elapsed


if __name__ == "__main__":
    if sys.argv[1] == "follower":
        follower(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]))
    else:
        plant(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]),
              [int(c) for c in sys.argv[4].split(",")] if len(sys.argv) > 4 else None)
