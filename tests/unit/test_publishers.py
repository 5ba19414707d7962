"""The lockstep's publishers: an agent's s_i reaches its neighbours' sessions and not its own."""

import threading
import time

from sff.bus.session import close, declare_publisher, open_session
from sff.scenarios.launch.launcher import free_port


def test_a_remote_only_put_reaches_another_session_and_not_its_own():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sender, receiver = open_session(listen=[endpoint]), open_session(connect=[endpoint])
    heard = {"sender": [], "receiver": []}
    arrived = threading.Event()
    try:
        subs = [sender.declare_subscriber("test/s/*", lambda s: heard["sender"].append(str(s.key_expr))),
                receiver.declare_subscriber("test/s/*", lambda s: (heard["receiver"].append(str(s.key_expr)),
                                                                    arrived.set()))]
        remote_only = declare_publisher(sender, "test/s/1", remote_only=True)
        everywhere = declare_publisher(sender, "test/s/2")
        deadline = time.monotonic() + 20.0  # until the receiver's subscription has reached the sender
        while not (remote_only.matching_status.matching and everywhere.matching_status.matching):
            assert time.monotonic() < deadline, "the receiver's subscription never reached the sender"
            time.sleep(0.02)
        remote_only.put(b"1")
        everywhere.put(b"2")
        deadline = time.monotonic() + 20.0
        while len(heard["receiver"]) < 2 and time.monotonic() < deadline:
            arrived.wait(0.05)
        time.sleep(0.2)  # anything else that would come back to the sender
        assert sorted(heard["receiver"]) == ["test/s/1", "test/s/2"]
        assert heard["sender"] == ["test/s/2"]  # its own remote-only put never came back to it
        for sub in subs:
            sub.undeclare()
    finally:
        close(sender)
        close(receiver)
