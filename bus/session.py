"""Zenoh session setup: no scouting of any kind, explicit endpoints, a short lease.

Multicast scouting is off (two runs on one machine must never find each other) and so is gossip:
with gossip on, every peer learns every other peer's locator from the plant and connects to it,
so a swarm of N processes holds N (N - 1) / 2 connections and each process grows with N (at
N = 100 that was 16 GB and 7,858 threads; no step 0 after five minutes). With gossip off a
session talks to exactly the endpoints it is given: the launcher wires each agent process to the
plant and to the processes of its graph neighbours (``scenarios.launch.launcher``). In client mode
(``bus.topology = "star"``) an agent connects to the plant's router only, which routes for it.
"""

from __future__ import annotations

import json
import logging
import re
import time
from pathlib import Path

import zenoh

from sff.bus.auth import RunKey
from sff.bus.files import not_a_regular_file

# Settings sff chooses, which a user's Zenoh config file may change: (key, JSON5 value).
# Shared memory would map a segment (and a watchdog thread) into every process on the host:
# ~18 MB more RSS each, for payloads of a few dozen bytes. Connect retries come after 5 ms, doubling
# to every 100 ms (Zenoh's default: from 1 s, doubling) so that a process started before its peer -
# sff run starts the agents with the plant - joins within 0.1 s of the peer's listening, and within
# milliseconds when it was only milliseconds early, as a campaign's forked agents often are (a first
# retry after 50 ms held their step 0 back by 50 ms; doubling from 100 ms, an agent that started
# 1.5 s before its plant connected 1 s after the plant listened).
AGENT_MAX_MESSAGE_BYTES = 16 * 2**20  # an agent's largest: the resolved scenario (a trace inside it)
DEFAULTS = (
    ("scouting/multicast/enabled", "false"),
    ("scouting/gossip/enabled", "false"),
    ("transport/shared_memory/enabled", "false"),
    ("connect/retry", json.dumps({"period_init_ms": 5, "period_max_ms": 100, "period_increase_factor": 2})),
)


class SessionError(Exception):
    """A Zenoh session cannot be configured or opened; the message is one line naming the cause."""


def zenoh_reason(error: BaseException) -> str:
    """Zenoh's message without its Rust source locations, on one line."""
    text = re.sub(r" at /\S+\.rs:\d+\.?", "", str(error))
    inner = re.search(r'msg: "(.*?)"', text)  # a JSON5 parse error wraps the useful part
    return " ".join((inner.group(1) if inner else text).split())


def _owned(lease_s: float, mode: str) -> tuple[tuple[str, str, str], ...]:
    """The settings sff must own: (key, JSON5 value, why)."""
    return (
        ("mode", json.dumps(mode), "the role and bus.topology decide it"),
        ("transport/link/tx/lease", str(max(50, int(round(lease_s * 1000)))),
         "the transport lease is bus.lease_s (--lease-s)"),
        ("transport/link/tx/keep_alive", "4", "keep-alives go out four times per lease"),
    )


def _endpoints(value, mode: str) -> list[str]:
    """A config's listen/connect endpoints for this mode (a list, or a table per mode)."""
    if isinstance(value, dict):
        value = value.get(mode, [])
    return [str(v) for v in value or []]


def _load_file(zenoh_config: Path | str) -> zenoh.Config:
    """The user's Zenoh config file; one line naming the problem if it cannot be read."""
    why = not_a_regular_file(zenoh_config)
    if why is not None:
        raise SessionError(f"--zenoh-config {zenoh_config}: {why}")
    try:
        return zenoh.Config.from_file(str(zenoh_config))
    except (zenoh.ZError, OSError, ValueError) as error:
        raise SessionError(f"--zenoh-config {zenoh_config}: {zenoh_reason(error)}") from None


def file_setting(zenoh_config: Path | str | None, key: str):
    """What a Zenoh config file sets ``key`` to (parsed JSON), or None where the file leaves it
    at Zenoh's default or there is no file."""
    if zenoh_config is None:
        return None
    value = _load_file(zenoh_config).get_json(key)
    return None if value == zenoh.Config().get_json(key) else json.loads(value)


def file_endpoints(zenoh_config: Path | str | None, key: str, mode: str) -> list[str]:
    """The ``listen`` or ``connect`` endpoints a Zenoh config file gives a session of ``mode``."""
    return _endpoints(file_setting(zenoh_config, f"{key}/endpoints"), mode)


def session_config(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    lease_s: float = 10.0,
    mode: str = "peer",
    zenoh_config: Path | str | None = None,
    connect_timeout_s: float | None = None,
    max_message_bytes: int | None = None,
    wait_for_peers: bool = True,
) -> zenoh.Config:
    """The configuration every sff process uses: Zenoh's defaults, then the user's Zenoh config
    file if given (TLS, authentication, access control...), then sff's settings - those of
    ``DEFAULTS`` only where the file leaves them at Zenoh's default, those sff owns always (a file
    that sets one of them to another value is an error naming it). Endpoints are the union of
    the file's and the command line's.

    The transport lease is announced by each process for its own links, so each sets its own
    (measured: a lease set only on the receiving side has no effect); keep-alives go out four
    times per lease. It only keeps links open: who takes part is the plant's policy
    (``plant.lockstep``), which has its own, shorter limits.

    A client's open blocks until it reaches its router, for ``connect_timeout_s`` (Zenoh's
    default for a client is to try once: an agent started before the plant would fail at once).
    ``max_message_bytes`` is the largest message the session takes in (Zenoh drops larger ones
    before they reach us; its default is 1 GiB, so one hostile put could cost the process as much).

    A peer's open waits for every connect endpoint to be reached (Zenoh's ``scouting/delay``, at most
    0.5 s). ``wait_for_peers=False`` returns at once, the connections going on in the background:
    for an agent of ``sff run``, started beside the plant and the neighbours it connects to, which
    are often not listening yet (it then sat out the whole 0.5 s though they listened within 20 ms),
    and which then waits for the links themselves (``wait_for_links``).
    """
    pristine = zenoh.Config()
    conf = zenoh.Config() if zenoh_config is None else _load_file(zenoh_config)

    def user_set(key: str) -> bool:
        return zenoh_config is not None and conf.get_json(key) != pristine.get_json(key)

    for key, value, why in _owned(lease_s, mode):
        if user_set(key) and json.loads(conf.get_json(key)) != json.loads(value):
            raise SessionError(f"--zenoh-config {zenoh_config} sets {key} = {conf.get_json(key)}, but sff sets it "
                               f"to {value} ({why}); remove it from the file")
        conf.insert_json5(key, value)
    defaults = DEFAULTS
    if connect_timeout_s is not None:
        defaults += (("connect/timeout_ms", str(max(1, int(connect_timeout_s * 1000)))),)
    if max_message_bytes is not None:
        defaults += (("transport/link/rx/max_message_size", str(int(max_message_bytes))),)
    if not wait_for_peers:
        defaults += (("scouting/delay", "0"),)
    for key, value in defaults:
        if not user_set(key):
            conf.insert_json5(key, value)
    for key, given in (("listen/endpoints", listen), ("connect/endpoints", connect)):
        from_file = _endpoints(json.loads(conf.get_json(key)), mode) if user_set(key) else []
        endpoints = from_file + [e for e in given or [] if e not in from_file]
        try:
            conf.insert_json5(key, json.dumps(endpoints))
        except zenoh.ZError as error:
            raise SessionError(f"bad endpoint in {endpoints}: {zenoh_reason(error)}") from None
    return conf


def open_session(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    lease_s: float = 10.0,
    mode: str = "peer",
    zenoh_config: Path | str | None = None,
    connect_timeout_s: float | None = None,
    max_message_bytes: int | None = None,
    wait_for_peers: bool = True,
) -> zenoh.Session:
    """Open the process's session (``session_config``'s arguments); a bad endpoint or config raises
    SessionError (one line)."""
    conf = session_config(listen, connect, lease_s, mode, zenoh_config, connect_timeout_s, max_message_bytes,
                          wait_for_peers)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as error:
        raise SessionError(f"cannot open a Zenoh session ({mode}, listen {listen or []}, connect {connect or []}): "
                           f"{zenoh_reason(error)}") from None


PEER_WAIT_S = 0.5  # Zenoh's own bound on a peer's wait for its connect endpoints (scouting/delay)


def _locator(endpoint: str) -> str:
    return endpoint.split("#", 1)[0].split("?", 1)[0]


def wait_for_links(session: zenoh.Session, endpoints: list[str], timeout_s: float = PEER_WAIT_S) -> bool:
    """Until the session has a link to each of ``endpoints`` (polled), at most ``timeout_s``: what a
    peer's open waits for, without the rest of Zenoh's wait. An agent asks for its run's scenario
    only then, so that every plant it can reach answers - two are refused - not just the first
    one up. Whether every endpoint was reached (a hostname's link is to its address: it waits the
    whole bound, as Zenoh's open did)."""
    wanted = {_locator(e) for e in endpoints}
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            linked = {str(link.dst) for link in session.info.links()}
        except (AttributeError, zenoh.ZError):  # a Zenoh without the links API: its open waited already
            return True
        if wanted <= linked:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)


class SignedPublisher:
    """A publisher whose every put carries the run key's MAC of its key expression and payload."""

    __slots__ = ("_publisher", "_key", "_run_key")

    def __init__(self, publisher: zenoh.Publisher, key: str, run_key: RunKey) -> None:
        self._publisher, self._key, self._run_key = publisher, key, run_key

    def put(self, payload: bytes, timestamp: zenoh.Timestamp | None = None) -> None:
        self._publisher.put(payload, timestamp=timestamp, attachment=self._run_key.sign(self._key, payload))

    @property
    def matching_status(self):
        return self._publisher.matching_status

    def undeclare(self) -> None:
        self._publisher.undeclare()


def declare_publisher(session: zenoh.Session, key: str, remote_only: bool = False,
                      run_key: RunKey | None = None) -> zenoh.Publisher | SignedPublisher:
    """A publisher of the lockstep's messages (state, sliding, control, stop, checkpoint).

    Zenoh's default congestion control drops a message when the transmission queue is full;
    for a lockstep step a dropped message is a stalled step (and a dropped Stop an agent that
    takes the plant's departure for a failure), so these block instead. Blocking costs nothing
    measurable on an idle link.

    ``remote_only``: the put does not come back to this session's own subscribers (an agent's
    wildcard ``sliding/*`` would otherwise hear each of its own s_i, a callback per step for nothing).
    With a ``run_key`` (``bus.auth``) every put is signed.
    """
    destination = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
    publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                          allowed_destination=destination)
    return SignedPublisher(publisher, key, run_key) if run_key is not None and run_key.enabled else publisher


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
