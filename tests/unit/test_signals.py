"""SIGINT and SIGTERM end a process's run at its next wait, never in the middle of other work."""

import os
import signal
import time

import pytest

from sff.bus.inbox import Event, Inbox
from sff.bus.process import Terminated, deliver_signals_to, install_signal_handlers


@pytest.fixture
def handlers():
    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    install_signal_handlers()
    yield
    deliver_signals_to(None)
    signal.signal(signal.SIGINT, saved[0])
    signal.signal(signal.SIGTERM, saved[1])


def test_without_an_inbox_a_signal_raises_at_once(handlers):
    with pytest.raises(Terminated):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)  # the handler runs before this returns


@pytest.mark.parametrize("signum, raised", [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, Terminated)])
def test_with_an_inbox_a_signal_waits_for_the_next_serve(handlers, signum, raised):
    inbox = Inbox()
    inbox.take_signals()
    os.kill(os.getpid(), signum)
    time.sleep(0.05)  # the handler has run by now, and raised nothing here
    handled = []
    inbox.post(Event("control", "k"))
    with pytest.raises(raised):
        inbox.serve(handled.append, lambda: False, 5.0, lambda: None)
    assert handled == []  # the signal came first, so it ends the wait before the later event
