"""``bus.query.ask``: a query asked until a valid answer comes - once a queryable is in reach, and
again after one that brought none - as the plant asks the launcher to carry out a fault. A fault
early in a run can come before the launcher's session has joined; a single query then came back at
once, empty, and the run failed with "no launcher answered" (seen once in CI). Real Zenoh sessions
on loopback."""

import threading
import time

import pytest

from sff.bus.query import ask
from sff.bus.session import close, open_session
from sff.scenarios.launch.launcher import free_port

KEY = "test/fault/0-start"


def _payload(reply) -> bytes | None:
    return reply.ok.payload.to_bytes() if reply.ok is not None else None


def _accept_ok():
    return None, lambda reply: _payload(reply) if _payload(reply) == b"ok" else None


def _answering(session, text: bytes):
    return session.declare_queryable("test/fault/*", lambda query: query.reply(query.key_expr, text))


@pytest.fixture
def pair():
    """An asking and an answering session on loopback, and the answerer's queryables (undeclared after)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    asker, answerer = open_session(listen=[endpoint]), open_session(connect=[endpoint])
    entities: list = []
    yield asker, answerer, entities
    for entity in entities:
        entity.undeclare()
    close(asker)
    close(answerer)


def _later(action) -> threading.Thread:
    def run():
        time.sleep(0.5)
        action()

    thread = threading.Thread(target=run)
    thread.start()
    return thread


def test_a_queryable_that_joins_late_is_waited_for_and_answers(pair):
    asker, answerer, entities = pair
    joiner = _later(lambda: entities.append(_answering(answerer, b"ok")))
    started = time.monotonic()
    assert ask(asker, "fault", KEY, _accept_ok, 20.0) == b"ok"
    assert time.monotonic() - started >= 0.4  # it was not there at first
    joiner.join()


def test_a_strangers_answers_are_passed_over_until_a_valid_one_comes(pair):
    asker, answerer, entities = pair
    entities.append(_answering(answerer, b"bad"))  # a stranger that answers at once, and wrongly
    joiner = _later(lambda: entities.append(_answering(answerer, b"ok")))
    assert ask(asker, "fault", KEY, _accept_ok, 20.0) == b"ok"
    joiner.join()


def test_with_no_answer_it_waits_out_its_time_and_says_none(pair):
    asker = pair[0]
    asked = []

    def attempt():
        asked.append(time.monotonic())
        return _accept_ok()

    started = time.monotonic()
    assert ask(asker, "fault", KEY, attempt, 0.6) is None
    assert time.monotonic() - started >= 0.55 and len(asked) >= 1
