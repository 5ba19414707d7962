"""Zenoh session setup: no scouting of any kind, explicit endpoints, a short lease.

Multicast scouting is off (two runs on one machine must never find each other) and so is gossip:
with gossip on, every peer learns every other peer's locator from the plant and connects to it,
so a swarm of N processes holds N (N - 1) / 2 connections and each process grows with N (at
N = 100 that was 16 GB and 7,858 threads; no step 0 after five minutes). With gossip off a
session talks to exactly the endpoints it is given: the launcher wires each agent process to the
plant and to the processes of its graph neighbours (``scenarios.launcher``). In client mode
(``bus.topology = "star"``) an agent connects to the plant's router only, which routes for it.
"""

from __future__ import annotations

import json
import logging

import zenoh


def session_config(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    lease_s: float = 0.5,
    mode: str = "peer",
) -> zenoh.Config:
    """The configuration every sff process uses.

    The liveliness lease is announced by the process that declares the token, so each process
    sets its own (ZENOH.md); keep-alives go out four times per lease.
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # Shared memory would map a segment (and a watchdog thread) into every process on the host:
    # ~18 MB more RSS each, for payloads of a few dozen bytes.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    conf.insert_json5("transport/link/tx/lease", str(max(50, int(round(lease_s * 1000)))))
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    # Retry a connect endpoint that is not up yet quickly (the default starts at 1 s).
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}))
    return conf


def open_session(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    lease_s: float = 0.5,
    mode: str = "peer",
) -> zenoh.Session:
    return zenoh.open(session_config(listen, connect, lease_s, mode))


def declare_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher of the lockstep's messages (state, sliding, control, stop, checkpoint).

    Zenoh's default congestion control drops a message when the transmission queue is full;
    for a lockstep step a dropped message is a stalled step (and a dropped Stop an agent that
    takes the plant's departure for a failure), so these block instead. Blocking costs nothing
    measurable on an idle link.
    """
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def unmatched(publishers: dict) -> dict:
    """Drop from ``publishers`` (name -> publisher) those that have reached a subscriber; returns
    what is left. Polled during start-up (a matching listener would cost a thread each)."""
    for name in [name for name, pub in publishers.items() if pub.matching_status.matching]:
        del publishers[name]
    return publishers


def close(session: zenoh.Session) -> None:
    """Close a session at the end of a process; a close that times out (Zenoh gives up after
    10 s when a peer does not drain) is logged in one line, not raised."""
    try:
        session.close()
    except zenoh.ZError as error:
        logging.getLogger(__name__).warning("closing the Zenoh session: %s", error)
