"""A process adapter's receivers, declared from the protocol table (``bus.protocol``).

For a role, every row it subscribes to gets a subscriber (with the row's size limit: a larger
payload is not even copied out of Zenoh), the tokens it watches one liveliness subscriber, and
every key it answers one queryable, answered by the adapter's ``answer_<key>``; what arrives goes
to the adapter's inbox as an event of the row's name, which the adapter hands to ``on_<name>``
(``bus.protocol.dispatch_table``). Which keys of a row a process takes - all the run's, its own
followers', its own session's - is the adapter's to say (``keys_of``).
"""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from sff.bus.inbox import Inbox
from sff.bus.protocol import TOKEN, Role, Row, answered_by, key_pattern, queryables, received_by, subscribed_by, wildcard


def token_key(rows: list[Row], run_id: str) -> str:
    """One key expression for the tokens of these rows (one liveliness subscriber, one callback
    thread): the row's wildcard, or ``**`` under what their keys have in common."""
    if len(rows) == 1:
        return wildcard(rows[0], run_id)
    parts = [key_pattern(r, run_id).split("/") for r in rows]
    common = []
    for segments in zip(*parts):
        if len(set(segments)) > 1:
            break
        common.append(segments[0])
    return "/".join(common + ["**"])


def declare_receivers(session: zenoh.Session, inbox: Inbox, adapter, role: Role, run_id: str,
                      keys_of: Callable[[Row], list[str]] | None = None, stamp_arrival: tuple[str, ...] = (),
                      deferred: tuple[str, ...] = ()) -> list:
    """Declare every subscriber and queryable ``role`` has in the table; returns the entities (keep
    them: an undeclared entity hears nothing). ``keys_of(row)`` gives the keys a row is taken on
    (default: every key of it in the run); ``stamp_arrival`` names the rows whose events carry their
    arrival time, ``deferred`` those taken only when the process looks (``Inbox.defer``)."""
    keys_of = keys_of or (lambda r: [wildcard(r, run_id)])
    entities = []
    for r in subscribed_by(role):
        stamp = r.name in stamp_arrival
        if r.name in deferred:
            entities += [inbox.defer(session, key, r.name, stamp, r.max_bytes) for key in keys_of(r)]
            continue
        callback = inbox.messages(r.name, stamp_arrival=stamp, max_bytes=r.max_bytes)
        entities += [session.declare_subscriber(key, callback) for key in keys_of(r)]
    tokens = received_by(role, TOKEN)
    if tokens:
        entities.append(session.liveliness().declare_subscriber(token_key(tokens, run_id), inbox.liveliness(),
                                                                history=True))
    answering = {r.key: r for r in answered_by(role)}
    for key_method, method in queryables(role).items():
        answer = getattr(adapter, method)
        entities += [session.declare_queryable(key, answer) for key in keys_of(answering[key_method])]
    return entities
