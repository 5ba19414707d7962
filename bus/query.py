"""Every query of a run, made one way: to every queryable on its key, taking only a valid answer.

Zenoh's default target (``BEST_MATCHING``) hands a query to one queryable declared *complete* when
there is one; none of sff's is, so a stranger that declares one on ``sff/*/fault/*`` or
``sff/*/report/*`` and never answers would take every query of that key for itself: the launcher
would never carry out a fault, an agent never answer a ping (issue 25). A query of sff goes to
every matching queryable (``QueryTarget.ALL``), its replies are not consolidated (each one arrives
as it comes, none is held back for another), and the caller reads them until the first valid one
(``first``): a silent stranger then costs nothing, a valid answer is taken the moment it arrives.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import TypeVar

import zenoh

from sff.bus.protocol import row

# How the rows of the protocol table (bus.protocol) say a query is asked, in Zenoh's terms.
TARGETS = {"all": zenoh.QueryTarget.ALL}
CONSOLIDATIONS = {"none": zenoh.ConsolidationMode.NONE}

T = TypeVar("T")
RETRY_S = 0.05  # ``ask``: a query that got no valid answer is asked again after this long


def query(session: zenoh.Session, kind: str, key: str, attachment: bytes | None = None,
          payload: bytes | None = None, handler=None, timeout_s: float | None = None):
    """``session.get`` on ``key`` as the protocol table's row ``kind`` says (every queryable there,
    replies unconsolidated, its timeout); returns Zenoh's reply handler (an iterable of replies that
    ends at the timeout or once every queryable answered), or None with a callback ``handler``.
    ``timeout_s`` replaces the row's timeout for a querier that waits longer (an observer across routers)."""
    how = row(kind).query
    options = {"target": TARGETS[how.target], "consolidation": CONSOLIDATIONS[how.consolidation],
               "timeout": how.timeout_s if timeout_s is None else timeout_s, "attachment": attachment}
    if payload is not None:
        options["payload"] = payload
    if handler is not None:
        return session.get(key, handler, **options)
    return session.get(key, **options)


def first(replies: Iterable[zenoh.Reply], accept: Callable[[zenoh.Reply], T | None]) -> T | None:
    """What ``accept`` makes of the first reply it takes (not None), reading no further: the query's
    other queryables - a stranger's that never answers among them - are not waited for."""
    for reply in replies:
        value = accept(reply)
        if value is not None:
            return value
    return None


def replier_of(reply: zenoh.Reply) -> str | None:
    """The Zenoh session id of a reply's replier, as sff writes session ids."""
    return str(reply.replier_id.zid) if reply.replier_id is not None else None


class QueryableWatch:
    """Whether a queryable on ``key`` is within reach, with a wait until one is (the matching
    status of a querier on it): a process started before the one that answers - an agent before
    its plant - waits for that queryable instead of asking again and again (a query that no
    queryable matches comes back at once, empty). One listener thread while it lasts: ``close``
    it once the answer has come."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._matched = threading.Event()
        self._querier = session.declare_querier(key, target=TARGETS["all"])
        self._listener = self._querier.declare_matching_listener(self._on_status)
        if self._querier.matching_status.matching:
            self._matched.set()

    def _on_status(self, status) -> None:
        if status.matching:
            self._matched.set()
        else:
            self._matched.clear()

    def wait(self, timeout_s: float) -> bool:
        """Until a queryable matches (True), or ``timeout_s`` has passed (False)."""
        return self._matched.wait(max(0.0, timeout_s))

    def close(self) -> None:
        self._listener.undeclare()
        self._querier.undeclare()


def ask(session: zenoh.Session, kind: str, key: str,
        attempt: Callable[[], tuple[bytes | None, Callable[[zenoh.Reply], T | None]]], timeout_s: float) -> T | None:
    """The first valid answer to a query on ``key`` within ``timeout_s``, asking until then: once a
    queryable is in reach (a query that none matches comes back at once, empty - the answering
    process may not have joined yet), and again RETRY_S after a query that brought no valid answer (only
    a stranger's, or none). ``attempt()`` gives each query its attachment (a fresh challenge) and the
    ``accept`` of ``first`` for it. For an answerer that does what is asked once and answers a repeat
    the same (the launcher and the plant's faults)."""
    deadline = time.monotonic() + timeout_s
    watch = QueryableWatch(session, key)
    try:
        while True:
            watch.wait(deadline - time.monotonic())
            attachment, accept = attempt()
            value = first(query(session, kind, key, attachment, timeout_s=max(0.01, deadline - time.monotonic())),
                          accept)
            if value is not None or time.monotonic() + RETRY_S >= deadline:
                return value
            time.sleep(RETRY_S)
    finally:
        watch.close()
