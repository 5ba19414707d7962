"""Deferred subscribers (``Inbox.defer``): their samples wait in Zenoh's channel, wake no thread, and
are handled in order before the next delivered event, or by the watching thread while the step
waits for them. Real Zenoh sessions on loopback."""

import threading
import time

from sff.bus.inbox import Dispatcher, Inbox
from sff.bus.session import close, declare_publisher, open_session
from sff.scenarios.launch.launcher import free_port

WAIT_S = 20.0  # what a busy machine may take to carry a subscription or a sample


def _matched(*publishers) -> None:
    deadline = time.monotonic() + WAIT_S
    while not all(p.matching_status.matching for p in publishers):
        assert time.monotonic() < deadline, "the subscriptions never reached the sender"
        time.sleep(0.02)


class Receiver:
    """A receiving session: ``later`` deferred, ``now`` a callback subscriber, a Dispatcher watching."""

    def __init__(self, endpoint: str, poll_s: float = 0.05) -> None:
        self.session = open_session(connect=[endpoint])
        self.inbox = Inbox(self.session)
        self.handled: list[tuple[str, bytes, str]] = []  # (kind, payload, thread name)
        self.need = 0  # how many deferred messages the "step" waits for
        self.done = threading.Event()
        self.entities = [self.inbox.defer(self.session, "test/later/*", "later", stamp_arrival=True),
                         self.session.declare_subscriber("test/now", self.inbox.messages("now"))]
        self.dispatcher = Dispatcher(self.inbox, self._handle, lambda: None, lambda: self.need > 0)
        self.watcher = threading.Thread(target=self.dispatcher.watch, args=(self.done.is_set, poll_s), name="watcher")
        self.watcher.start()

    def _handle(self, event) -> None:
        self.handled.append((event.kind, event.payload, threading.current_thread().name))
        if event.kind == "later":
            assert event.received_ns > 0  # stamped when taken
            self.need = max(0, self.need - 1)

    def kinds(self) -> list[tuple[str, bytes]]:
        with self.dispatcher.lock:
            return [(kind, payload) for kind, payload, _ in self.handled]

    def close(self) -> None:
        self.done.set()
        self.dispatcher.wake()
        self.watcher.join(10)
        for entity in self.entities:
            entity.undeclare()
        close(self.session)


def _until(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.005)


def test_deferred_samples_wait_for_the_next_event_and_come_before_it_in_order():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sender = open_session(listen=[endpoint])
    receiver = Receiver(endpoint, poll_s=60.0)  # the watcher's own looks (which take them too) do not come
    try:
        later, now = declare_publisher(sender, "test/later/1"), declare_publisher(sender, "test/now")
        _matched(later, now)
        for n in range(5):
            later.put(b"%d" % n)
        time.sleep(0.25)  # they have arrived; nothing wants them, so nothing takes them
        assert receiver.kinds() == []
        now.put(b"go")
        _until(lambda: len(receiver.kinds()) == 6, "the deferred samples and the event were not all handled")
        assert receiver.kinds() == [("later", b"%d" % n) for n in range(5)] + [("now", b"go")]
        assert {name for kind, _, name in receiver.handled} != {"watcher"}  # on the delivering thread
    finally:
        receiver.close()
        close(sender)


def test_a_step_that_waits_for_a_deferred_sample_has_the_watching_thread_take_it():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sender = open_session(listen=[endpoint])
    receiver = Receiver(endpoint)
    try:
        later = declare_publisher(sender, "test/later/2")
        _matched(later)
        with receiver.dispatcher.lock:
            receiver.need = 1
        receiver.dispatcher.wake()
        later.put(b"awaited")
        _until(lambda: receiver.kinds() == [("later", b"awaited")], "the awaited sample was never taken")
        assert receiver.handled[0][2] == "watcher"
        with receiver.dispatcher.lock:
            assert receiver.need == 0
        later.put(b"unwanted")  # nothing waits: the watcher takes it at its next look, at most poll_s later
        _until(lambda: len(receiver.kinds()) == 2, "the watcher's look did not take what waited")
    finally:
        receiver.close()
        close(sender)


def test_more_samples_than_the_channel_holds_are_all_taken_in_order_and_nothing_is_lost():
    from sff.bus.inbox import DEFERRED_CAPACITY

    count = DEFERRED_CAPACITY + 2000  # Zenoh waits for room while the channel is full; the watcher's looks make it
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sender = open_session(listen=[endpoint])
    receiver = Receiver(endpoint)
    try:
        later, now = declare_publisher(sender, "test/later/3"), declare_publisher(sender, "test/now")
        _matched(later, now)
        for n in range(count):
            later.put(b"%d" % n)
        now.put(b"after")
        _until(lambda: len(receiver.kinds()) == count + 1, "samples were lost or never taken")
        assert receiver.kinds() == [("later", b"%d" % n) for n in range(count)] + [("now", b"after")]
    finally:
        receiver.close()
        close(sender)
