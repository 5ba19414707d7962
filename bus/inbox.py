"""Everything Zenoh delivers to a process, the process's one bounded wait, and the count of
rejected messages.

Zenoh calls subscriber and liveliness callbacks on threads of its own (zenoh-python gives each
callback a thread, so a process declares as few as it can). The callbacks here only copy the
sample into an Event. While a process starts up, events go into a queue and the main thread takes
them one at a time with a bounded wait (``Inbox.serve``). Once it steps, a ``Dispatcher`` handles
each event on the thread that delivered it, under the process's one lock, and carries the step on
from there; the main thread then only watches deadlines, signals and failures. Either way the
process's state is touched by one thread at a time and every wait has a timeout.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import zenoh

from sff.bus.auth import RunKey, attachment_bytes
from sff.bus.messages import MAX_PAYLOAD_BYTES, MessageRejected
from sff.bus.process import deliver_signals_to, interruption
from sff.bus.rejections import UNSIGNED, Rejections, Senders  # noqa: F401 (what the processes take from here)

log = logging.getLogger(__name__)

SIGNAL = "signal"  # the kind of the event a SIGINT or SIGTERM becomes (see take_signals)
QUEUE_LIMIT = 10_000  # events waiting for the main thread at most (each at most MAX_PAYLOAD_BYTES): more are dropped
DEFERRED_CAPACITY = 4096  # samples a deferred subscriber holds (Inbox.defer); a step brings a few per neighbour process


class Event(NamedTuple):
    kind: str  # the subscription's name, "alive", "gone" or SIGNAL
    key: str
    payload: bytes = b""
    timestamp: Any = None  # zenoh.Timestamp of the sample, if it had one
    received_ns: int = 0  # the receiver's HLC time (ns) when the sample arrived (0 if not taken)
    source: str | None = None  # the Zenoh id in the sample's HLC timestamp: the session that sent it
    authentic: bool = True  # it carries the run key's MAC (or the process holds no key: see bus.auth)
    oversized: int = 0  # the payload's size, when it was over its kind's limit (then it is not kept)


class Inbox:
    def __init__(self, session: zenoh.Session | None = None, run_key: RunKey | None = None) -> None:
        self._queue: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self._session = session
        self.run_key = run_key if run_key is not None and run_key.enabled else None
        self.dropped = 0  # events dropped because the queue was full (a flood before the process stepped)
        self.deliver: Callable[[Event], None] = self.post  # a Dispatcher's once it has started
        self._deferred: list[tuple[zenoh.Subscriber, str, bool, int]] = []  # (subscriber, kind, stamp_arrival, max_bytes)

    def messages(self, kind: str, stamp_arrival: bool = False,
                 max_bytes: int = MAX_PAYLOAD_BYTES) -> Callable[[zenoh.Sample], None]:
        """A subscriber callback that delivers each sample as an Event of this kind. A payload over
        ``max_bytes`` is not even copied out of Zenoh: a flood of large puts costs no memory (a
        callback slower than the flood would let Zenoh's queue of 256 samples fill with them)."""
        def on_sample(sample: zenoh.Sample) -> None:
            self.deliver(self._event(kind, sample, stamp_arrival, max_bytes))

        return on_sample

    def _event(self, kind: str, sample: zenoh.Sample, stamp_arrival: bool, max_bytes: int) -> Event:
        size = len(sample.payload)
        if size > max_bytes:
            return Event(kind, str(sample.key_expr), authentic=False, oversized=size)
        session = self._session
        received = session.new_timestamp().get_time_as_ntp64().as_nanos() if stamp_arrival and session else 0
        stamp = sample.timestamp
        source = str(stamp.get_id()) if stamp is not None else None
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        run_key = self.run_key  # read at each sample: an agent binds its key to the run instance after start-up
        authentic = run_key is None or run_key.check(key, payload, attachment_bytes(sample.attachment))
        return Event(kind, key, payload, stamp, received, source, authentic)

    def defer(self, session: zenoh.Session, key: str, kind: str, stamp_arrival: bool = False,
              max_bytes: int = MAX_PAYLOAD_BYTES) -> zenoh.Subscriber:
        """A subscriber whose samples wait in Zenoh's own channel (no Python thread wakes for them)
        until the process takes them (``take_deferred``: before each event a callback delivers, and
        whenever the main thread looks). For messages that are nearly always there before they are
        needed: a two-phase agent's s_j(k - 1) come before its State(k). Their arrival time, if
        stamped, is when they are taken. The channel is bounded (DEFERRED_CAPACITY): when it is
        full, Zenoh waits for room, so nothing is lost."""
        subscriber = session.declare_subscriber(key, zenoh.handlers.FifoChannel(DEFERRED_CAPACITY))
        self._deferred.append((subscriber, kind, stamp_arrival, max_bytes))
        return subscriber

    @property
    def deferring(self) -> bool:
        """Whether any subscriber is deferred (``defer``)."""
        return bool(self._deferred)

    def take_deferred(self, handle: Callable[[Event], None]) -> int:
        """Hand every sample waiting on a deferred subscriber to ``handle``, in the order each came;
        returns how many."""
        taken = 0
        for subscriber, kind, stamp_arrival, max_bytes in self._deferred:
            while (sample := subscriber.try_recv()) is not None:
                handle(self._event(kind, sample, stamp_arrival, max_bytes))
                taken += 1
        return taken

    def liveliness(self) -> Callable[[zenoh.Sample], None]:
        """A liveliness-subscriber callback: tokens appearing ("alive") and vanishing ("gone")."""
        def on_token(sample: zenoh.Sample) -> None:
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            self.deliver(Event(kind, str(sample.key_expr)))

        return on_token

    def post(self, event: Event) -> None:
        """Queue an event for the main thread; beyond QUEUE_LIMIT it is dropped (and counted)."""
        if self._queue.qsize() >= QUEUE_LIMIT:
            self.dropped += 1
            return
        self._queue.put(event)

    def take_signals(self) -> None:
        """From now on SIGINT and SIGTERM arrive here as events, and ``serve`` raises them."""
        deliver_signals_to(lambda signum: self._queue.put(Event(SIGNAL, str(signum))))  # never dropped

    def serve(self, handle: Callable[[Event], None], done: Callable[[], bool], timeout_s: float,
              on_timeout: Callable[[], Any], wake_at: Callable[[], float] | None = None) -> Any:
        """The one bounded wait of every sff process: hand events to ``handle`` until ``done()``.

        ``done()`` is checked before every wait (it may raise to end the wait its own way).
        When ``timeout_s`` passes first, returns ``on_timeout()`` (which may raise); ``wake_at()``
        may name an earlier time (monotonic) at which ``done()`` is checked again, such as the end
        of a grace period. Returns None when done.
        """
        deadline = time.monotonic() + timeout_s
        while not done():
            event = self.get(deadline if wake_at is None else min(deadline, wake_at()))
            if event is not None:
                if event.kind == SIGNAL:
                    raise interruption(int(event.key))
                handle(event)
            elif time.monotonic() >= deadline:
                return on_timeout()
        return None

    def get(self, deadline: float) -> Event | None:
        """The next event; None if none comes before time.monotonic() passes the deadline."""
        remaining = deadline - time.monotonic()
        try:
            if remaining <= 0.0:
                return self._queue.get_nowait()  # past the deadline: only what is already there
            return self._queue.get(timeout=remaining)
        except queue.Empty:
            return None


LOOK_FIRST_S, LOOK_LAST_S = 50e-6, 2e-3  # how often the main thread looks for deferred messages a step waits for


def _never() -> bool:
    return False


class Dispatcher:
    """Live stepping without a hand-off: each event is handled (``handle``) on the Zenoh thread that
    delivered it, one at a time under ``lock``, and ``advance()`` then does whatever step work the
    event made possible (compute, publish) on that same thread. Measured on 2 cores, waking the
    main thread for every message cost a third of the N = 3 step rate.

    A handler puts while it holds the lock (at once: the step's messages leave as soon as they
    exist), so nothing a process puts may come back into its own callbacks: zenoh-python hands each
    callback's samples to a thread of its own over a bounded channel (about 256 deep), and a put to
    the session's own subscriber waits for room there - while that thread waits for the lock. A
    process of 100 followers that put each s_i to its own wildcard subscriber did exactly that,
    forever; an agent now hands an s_i to a neighbour hosted beside it in the process and puts it
    for the other processes only (``agents.process``).

    The main thread ``watch``es: every ``poll_s`` (or at once after ``wake()``) it takes, under the
    lock, what is still queued (a signal raises there; events that raced the start are handled),
    raises what a handler raised, and calls ``check()``, which may raise (a deadline passed), do
    work itself (a grace period ended) or return True (the run is over).

    Messages of a deferred subscriber (``Inbox.defer``) wake no thread: each delivered event is
    preceded by what waits there, and while ``waiting()`` says the step needs some that have not
    come, the main thread looks for them every LOOK_FIRST_S, less often the longer they take (at
    most every LOOK_LAST_S).
    """

    def __init__(self, inbox: Inbox, handle: Callable[[Event], None], advance: Callable[[], None],
                 waiting: Callable[[], bool] | None = None) -> None:
        self.inbox = inbox
        self.lock = threading.RLock()  # reentrant: a handler may ask for a report while it holds it
        self._handle = handle
        self._advance = advance
        self._deferring = inbox.deferring
        self._waiting = waiting if waiting is not None and self._deferring else _never  # for deferred messages
        self._woken = threading.Event()
        self._error: BaseException | None = None
        self._closed = False

    def deliver(self, event: Event) -> None:
        with self.lock:
            if self._closed or self._error is not None:
                return
            try:
                if self._deferring:  # what came before this event on the deferred subscribers, first
                    self.inbox.take_deferred(self._handle)
                self._handle(event)
                self._advance()
                if self._waiting():  # the step needs deferred messages that have not come: the main thread looks
                    self._woken.set()
            except Exception as error:  # for the main thread to raise
                self._error = error
                self._woken.set()

    def wake(self) -> None:
        """Have the main thread check now (a Stop came, say)."""
        self._woken.set()

    def _take_queued(self) -> None:
        inbox = self.inbox
        while (event := inbox.get(0.0)) is not None:
            if event.kind == SIGNAL:
                raise interruption(int(event.key))
            self._handle(event)
            self._advance()
        if self._deferring and inbox.take_deferred(self._handle):
            self._advance()

    def watch(self, check: Callable[[], bool], poll_s: float, next_wake: Callable[[], float] | None = None) -> None:
        """Start delivering here, then watch until ``check()`` is True, waking every ``poll_s`` or
        at ``next_wake()`` (monotonic) if sooner; stops delivering on the way out."""
        try:
            with self.lock:
                self.inbox.deliver = self.deliver
                self._take_queued()  # what came before the switch, in order
                self._advance()
            look_s = LOOK_FIRST_S
            while True:
                with self.lock:
                    if self._error is not None:
                        raise self._error
                    self._take_queued()
                    if check():
                        return
                    wait_s = poll_s if next_wake is None else min(poll_s, next_wake() - time.monotonic())
                    if self._waiting():  # deferred messages the step needs: look again soon, then less often
                        wait_s, look_s = min(wait_s, look_s), min(2.0 * look_s, LOOK_LAST_S)
                    else:
                        look_s = LOOK_FIRST_S
                if wait_s > 0.0:
                    self._woken.wait(wait_s)
                self._woken.clear()
        finally:
            with self.lock:
                self._closed = True
                self.inbox.deliver = self.inbox.post


def reason_unusable(event: Event) -> MessageRejected | None:
    """Why an event's message cannot be read at all (too large, or not signed with the run's key), or None."""
    if event.oversized:
        return MessageRejected(event.kind, f"a payload of {event.oversized} bytes, over the size limit of its kind")
    if not event.authentic:
        return MessageRejected(event.kind, UNSIGNED)
    return None
