"""Zenoh session setup: peer mode, no multicast scouting, explicit endpoints, a short lease."""

from __future__ import annotations

import json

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
