"""Who speaks for whom, and what was refused: the validation state every process keeps
(no transport here; ``bus.inbox`` hands the processes their messages)."""

from __future__ import annotations

import logging

from sff.bus.messages import MessageRejected

log = logging.getLogger(__name__)


class Senders:
    """Which Zenoh session speaks for each sender: learnt from the first valid message (or told),
    forgotten when the plant's membership shows the sender out of a step (it may come back as a
    restarted process, a new session). A message whose HLC timestamp names another session is not
    from that sender."""

    def __init__(self) -> None:
        self.known: dict[object, str] = {}

    def check(self, sender: object, source: str | None, kind: str) -> None:
        if source is None:
            raise MessageRejected(kind, "no Zenoh timestamp, so no sender identity")
        expected = self.known.get(sender)
        if expected is not None and source != expected:
            raise MessageRejected(kind, f"claims to be from {sender} but was sent by session {source[:8]}..")

    def learn(self, sender: object, source: str) -> None:
        self.known.setdefault(sender, source)

    def forget(self, sender: object) -> None:
        self.known.pop(sender, None)


UNSIGNED = "not signed with the run's key for this run instance (not from a process of this run)"


class Rejections:
    """Counts rejected messages by kind and logs the first of each kind."""

    def __init__(self) -> None:
        self.by_kind: dict[str, int] = {}

    def add(self, error: MessageRejected, key: str) -> None:
        first = error.kind not in self.by_kind
        self.by_kind[error.kind] = self.by_kind.get(error.kind, 0) + 1
        if first:
            log.warning("rejected a %s message on %s: %s (further rejections are only counted)", error.kind, key, error.reason)

    @property
    def total(self) -> int:
        return sum(self.by_kind.values())
