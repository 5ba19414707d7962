"""Asking another process whether it is there: a query carrying a fresh challenge, whose answer
must be signed for that challenge (``bus.auth``), so that no recorded answer can stand in for it.

The answers arrive as inbox events: ``answer`` (an answer signed for the challenge, its payload
and its replier's session in ``source``) for each, and ``unanswered`` once the query is over
without a valid one - with payload ``b"reachable"`` when some session took the query but did not
answer it (it is silent: frozen, or a stranger's queryable), ``b""`` when nobody had a queryable
on the key (a process that is gone, or a link that is down). The callbacks run on Zenoh's own
thread (no Python thread per query) and only post events; the process handles them under its lock.
"""

from __future__ import annotations

import zenoh

from sff.bus.auth import RunKey
from sff.bus.inbox import Event, Inbox
from sff.bus.messages import MAX_PAYLOAD_BYTES
from sff.bus.query import query, replier_of

ANSWER, UNANSWERED = "answer", "unanswered"
REACHABLE = b"reachable"


def ping(session: zenoh.Session, inbox: Inbox, run_key: RunKey, kind: str, key: str, payload: bytes,
         wake=None, kinds: tuple[str, str | None] = (ANSWER, UNANSWERED), max_bytes: int = MAX_PAYLOAD_BYTES) -> None:
    """Ask the queryable(s) on ``key`` as the protocol table's row ``kind`` says; never blocks.
    ``wake()``, if given, has the process's watcher take the answer at once (instead of at its next
    look). ``kinds`` names the events of an answer and of its absence (None: no event),
    ``max_bytes`` the largest answer taken (a Pong by default)."""
    answer_kind, unanswered_kind = kinds
    challenge, attachment = run_key.query_attachment(key, payload)
    state = {"answered": False, "reachable": False}

    def on_reply(reply: zenoh.Reply) -> None:
        state["reachable"] = True
        sample = reply.ok
        if sample is None:
            return  # a timeout (or an error) of a session that took the query
        replier = replier_of(reply)
        size = len(sample.payload)
        if size > max_bytes:  # a large answer is not copied out of Zenoh
            inbox.post(Event(answer_kind, key, source=replier, authentic=False, oversized=size))
            return
        payload = sample.payload.to_bytes()
        signed = run_key.check_reply(key, payload, sample.attachment, challenge)
        state["answered"] |= signed
        inbox.post(Event(answer_kind, key, payload if signed else b"", source=replier, authentic=signed))
        if wake is not None:
            wake()

    def on_done() -> None:
        if not state["answered"] and unanswered_kind is not None:
            inbox.post(Event(unanswered_kind, key, REACHABLE if state["reachable"] else b""))

    try:
        query(session, kind, key, attachment, payload,
              handler=zenoh.handlers.Callback(on_reply, on_done, indirect=False))
    except zenoh.ZError:
        pass  # the session is closing
