"""The Dispatcher's outbox: what a process puts while it holds its lock goes out after the lock, in
order, and a process that puts many messages to its own subscribers does not wait for itself."""

from __future__ import annotations

import threading
import time

import pytest

from bus.inbox import Dispatcher, Event, Inbox, later, send
from bus.session import close, declare_publisher, open_session


class _Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple[int, bool]] = []
        self.dispatcher: Dispatcher | None = None

    def put(self, n: int) -> None:
        self.calls.append((n, self.dispatcher.lock._is_owned()))


def test_what_is_sent_under_the_lock_goes_out_after_it_in_order():
    recorder = _Recorder()
    dispatcher = Dispatcher(Inbox(None, None), lambda event: None, lambda: None)
    recorder.dispatcher = dispatcher
    with dispatcher.locked():
        for n in range(5):
            send(dispatcher, recorder.put, n)
        with dispatcher.locked():  # a nested hold: nothing leaves at its end
            send(dispatcher, recorder.put, 5)
        assert recorder.calls == []
    assert recorder.calls == [(n, False) for n in range(6)]
    send(dispatcher, recorder.put, 6)  # outside the lock: at once
    assert recorder.calls[-1] == (6, False)


def test_later_work_runs_under_the_lock_once_the_puts_are_out():
    recorder = _Recorder()
    dispatcher = Dispatcher(Inbox(None, None), lambda event: None, lambda: None)
    recorder.dispatcher = dispatcher
    order = []
    with dispatcher.locked():
        send(dispatcher, recorder.put, 1)
        later(dispatcher, lambda: order.append(("later", len(recorder.calls), dispatcher.lock._is_owned())))
        later(dispatcher, lambda: send(dispatcher, recorder.put, 2))  # later work may put: it goes out after it
        assert order == []
    assert order == [("later", 1, True)]
    assert recorder.calls == [(1, False), (2, False)]


def test_a_thread_that_finds_another_flushing_does_not_wait_for_it():
    dispatcher = Dispatcher(Inbox(None, None), lambda event: None, lambda: None)
    entered, release, order = threading.Event(), threading.Event(), []

    def slow(n: int) -> None:  # the first put blocks, as a put to a full channel does
        entered.set()
        release.wait(5.0)
        order.append(n)

    def first() -> None:
        with dispatcher.locked():
            send(dispatcher, slow, 0)

    thread = threading.Thread(target=first)
    thread.start()
    assert entered.wait(5.0)
    started = time.monotonic()
    with dispatcher.locked():  # the lock is free while the first thread is stuck in its put
        send(dispatcher, order.append, 1)
    assert time.monotonic() - started < 1.0  # left its put to the flushing thread
    assert order == []
    release.set()
    thread.join(5.0)
    assert order == [0, 1]  # in the order sent


@pytest.mark.timeout(60)
def test_a_process_putting_hundreds_of_messages_to_its_own_subscriber_under_its_lock_gets_them_all():
    """zenoh-python hands a callback's samples to its thread over a bounded channel; a put reaches
    the session's own subscriber through it. Put under the lock, 500 puts filled that channel while
    its thread waited for the lock (the 100-followers-per-process deadlock); sent, they all arrive."""
    session = open_session(listen=["tcp/127.0.0.1:0"])
    try:
        got: list[int] = []
        inbox = Inbox(session, None)
        publisher = declare_publisher(session, "sff/test-outbox/sliding/1")

        def handle(event: Event) -> None:
            got.append(int(event.payload))

        dispatcher = Dispatcher(inbox, handle, lambda: None)
        inbox.deliver = dispatcher.deliver
        subscriber = session.declare_subscriber("sff/test-outbox/sliding/*", inbox.messages("sliding"))
        time.sleep(0.2)
        with dispatcher.locked():
            for n in range(500):
                send(dispatcher, publisher.put, str(n).encode(), timestamp=session.new_timestamp())
        deadline = time.monotonic() + 20.0
        while len(got) < 500 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got == list(range(500))
        subscriber.undeclare()
    finally:
        close(session)
