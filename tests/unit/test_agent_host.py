"""The agent process's stepping logic (agents.process.AgentHost) driven by hand-made events: what
it publishes, and when. (The integration tests run it over real Zenoh sessions.)"""

import time

import pytest

from agents.config import follower_config, run_settings
from agents.core import AgentCore
from agents.process import STATES, AgentHost
from bus.inbox import Dispatcher, Event, Inbox
from bus.messages import Sliding, State
from scenarios.loader import load_scenario
from scenarios.model import resolved_data

PLANT = "plant-session"


class Recorded:
    """A publisher that keeps what is put."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes, timestamp=None) -> None:
        self.payloads.append(payload)


class Stamp:
    """Stands for a Zenoh HLC timestamp (time 0)."""

    def get_time_as_ntp64(self):
        return self

    def as_nanos(self) -> int:
        return 0


class NoClock:
    def new_timestamp(self):
        return None


@pytest.fixture
def host():
    scenario = load_scenario("paper", [])
    data = resolved_data(scenario)
    h = AgentHost([1], "test", connect=[])
    h.settings = run_settings(data)
    h.cores[1] = AgentCore(follower_config(data, 1), h.settings)
    h.session, h.inbox, h.live = NoClock(), Inbox(), True
    h.sliding_pubs, h.control_pubs, h.checkpoint_pubs = {1: Recorded()}, {1: Recorded()}, {1: Recorded()}
    h.watchers = {j: [h.cores[1]] for j in h.cores[1].neighbour_ids}
    h.senders.learn("plant", PLANT)
    h.phase, h.phase_since, h.first, h.expected = STATES, time.monotonic(), True, {}
    h.dispatcher = Dispatcher(h.inbox, h._handle, h._progress)
    return h


def state(k: int) -> Event:
    return Event("state", "sff/test/state/1", State(k, k * 0.01, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)).encode(),
                 object(), 0, PLANT)


def sliding(j: int, k: int) -> Event:
    return Event("sliding", f"sff/test/sliding/{j}", Sliding(j, k, k * 0.01, k, (0.1, 0.0, 0.0)).encode(), Stamp(),
                 0, f"agent-{j}-session")


def alive(j: int) -> Event:
    return Event("alive", f"sff/test/alive/agent/{j}")


def test_the_first_sliding_put_waits_until_every_neighbour_has_been_seen_live(host):
    deliver = host.dispatcher.deliver
    deliver(alive(1))
    deliver(state(0))
    assert host.sliding_pubs[1].payloads == []  # 2 and 3 might not have told us of their subscriptions yet
    deliver(alive(2))
    assert host.sliding_pubs[1].payloads == []
    deliver(alive(3))  # the last neighbour's token: its subscription to sliding/1 came before it
    (payload,) = host.sliding_pubs[1].payloads
    assert Sliding.decode(payload).step == 0


def test_a_step_completes_on_the_thread_of_the_last_neighbour_message(host):
    deliver = host.dispatcher.deliver
    for j in (1, 2, 3):
        deliver(alive(j))
    deliver(state(0))
    assert len(host.sliding_pubs[1].payloads) == 1 and host.control_pubs[1].payloads == []
    deliver(sliding(2, 0))
    assert host.control_pubs[1].payloads == []  # neighbour 3 still missing
    deliver(sliding(3, 0))
    assert len(host.control_pubs[1].payloads) == 1 and host.step == 1 and host.phase == STATES
    deliver(state(1))  # later steps do not wait for tokens again
    assert len(host.sliding_pubs[1].payloads) == 2


def gone(j: int) -> Event:
    return Event("gone", f"sff/test/alive/agent/{j}")


def test_a_neighbour_that_reappears_gets_the_latest_sliding_again_and_a_repeat_is_not_a_rejection(host):
    deliver = host.dispatcher.deliver
    for j in (1, 2, 3):
        deliver(alive(j))
    deliver(state(0))
    deliver(sliding(2, 0))
    (first,) = host.sliding_pubs[1].payloads
    deliver(gone(3))  # follower 3's process froze or restarted: our s_1(0) may not have reached it
    deliver(alive(3))
    assert host.sliding_pubs[1].payloads == [first, first]  # put again, same sequence number
    deliver(sliding(2, 0))  # follower 2 did the same for someone else: we have it already
    assert host.rejections.total == 0
    deliver(sliding(3, 0))
    assert len(host.control_pubs[1].payloads) == 1
