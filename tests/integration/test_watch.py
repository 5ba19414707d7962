"""`sff watch`: the live status of a run, read from the bus by a client of the plant: the followers
the plant counts as live, and only the Progress its plant signed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

from sff.scenarios.launch.launcher import free_port
from tests.helpers import (
    SFF,
    assert_realtime_outcome,
    foreign_peer_script,
    sff,
    stop_children,
    summary_of,
    wait_for,
)


def test_watch_shows_a_live_runs_followers_rate_error_and_misses(tmp_path):
    endpoint, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "run"
    run = subprocess.Popen([*SFF, "run", "paper", "--realtime", "--listen", endpoint, "--out", str(out), "--quiet",
                            "--no-figures", "--set", "sim.duration_s=8", "--fault", "kill:3@2"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    forger = None
    try:
        wait_for(lambda: (out / "results.h5").exists(), 60, "the run's first step")
        # A real Zenoh peer without the run's key puts a Progress of its own on the run's key.
        forger = subprocess.Popen([sys.executable, "-c", foreign_peer_script("client", FORGE), endpoint],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        first = sff("watch", "--connect", endpoint, "--once", "--interval-s", "1.5", timeout=60)
        forged = int(forger.communicate(timeout=30)[0].split()[-1])
        wait_for(lambda: (out / "logs").exists() and "event" in (out / "logs" / "plant.log").read_text()
                 and "'kind': 'kill'" in (out / "logs" / "plant.log").read_text(), 30, "the kill of follower 3")
        later = sff("watch", "--connect", endpoint, "--once", "--interval-s", "1.5", timeout=60)
        assert_realtime_outcome(run.wait(timeout=60), summary_of(out))
    finally:
        for child in (run, forger):
            if child is not None and child.poll() is None:
                os.killpg(child.pid, signal.SIGKILL)
            if child is not None:
                child.wait(timeout=10)
    assert first.returncode == 0, first.stderr
    text = first.stdout
    # The run is keyed (sff run signs): the watch holds no key, shows no Progress without a MAC and counts it.
    assert forged > 0 and "99999" not in text and "signed (not checked" in text, text
    assert int(text.split("forged progress ignored ")[1].split()[0]) > 0, text
    assert "plant live" in text and "followers live 3/3" in text, text
    assert "real-time factor 1.0" in text or "real-time factor 0.9" in text, text
    assert "deadline misses" in text and "worst |e1|" in text and "messages rejected by the plant 0" in text
    steps_per_s = float(text.split(" steps/s")[0].rsplit(" ", 1)[-1])
    assert 80 <= steps_per_s <= 120, text  # dt = 0.01 s at the wall clock's pace
    assert later.returncode == 0 and "followers live 2/3, gone: 3" in later.stdout, later.stdout


FORGE = """
import msgpack
keys = []
sub = session.declare_subscriber("sff/*/progress", lambda sample: keys.append(str(sample.key_expr)))
deadline = time.monotonic() + 20
while not keys and time.monotonic() < deadline:
    time.sleep(0.01)
forged, until = msgpack.packb([4, 99999, 100000, 999.9, 1.0, 0, 0, 0.0]), time.monotonic() + 2.5
puts = 0
while keys and time.monotonic() < until:
    session.put(keys[0], forged, timestamp=session.new_timestamp())
    puts += 1
    time.sleep(0.02)
session.close()
print("forged", puts)
"""


def test_watch_with_nothing_on_the_bus_says_so_and_exits_1():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([*SFF, "router", "--listen", endpoint], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    reader, writer = os.pipe()
    os.close(reader)  # `sff watch | head -1`: the reader has gone by the first status
    try:
        result = sff("watch", "--connect", endpoint, "--once", "--interval-s", "0.5", timeout=60)
        cut = subprocess.run([*SFF, "watch", "--connect", endpoint, "--interval-s", "0.2"], stdout=writer,
                             stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(writer)
        os.killpg(router.pid, signal.SIGTERM)
        router.wait(timeout=20)
    assert cut.returncode == 141 and "Traceback" not in cut.stderr, cut.stderr  # it stops, as on SIGPIPE
    assert result.returncode == 1 and "no run seen yet" in result.stdout, result.stdout
    assert "no plant has declared itself" in result.stdout, result.stdout
    # Nothing listening there at all (yet): said so, with the way on, not a bare Zenoh timeout.
    unreached = sff("watch", "--connect", f"tcp/127.0.0.1:{free_port()}", "--once", "--connect-timeout-s", "1",
                    timeout=60)
    assert unreached.returncode == 2 and "nothing listened on tcp/127.0.0.1:" in unreached.stderr, unreached.stderr


def test_watch_during_start_up_says_it_waits_for_step_0_and_who_has_joined(tmp_path):
    """It showed a starting run's followers as gone, as if the endpoint or the run were wrong (issue 26)."""
    from sff.bus.process import AGENT_READY_LINE, READY_LINE

    endpoint, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "starting"
    plant = subprocess.Popen([*SFF, "plant", "paper", "--run-id", "starting", "--listen", endpoint, "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    children = [plant]
    try:
        assert plant.stdout.readline().startswith(READY_LINE)
        # Follower 1 joins; 2 and 3 never come: the plant waits for them (sim.startup_timeout_s, 60 s).
        agent = subprocess.Popen([*SFF, "agent", "--id", "1", "--run-id", "starting", "--mode", "client", "--connect",
                                  endpoint], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                 start_new_session=True)
        children.append(agent)
        assert agent.stdout.readline().strip() == AGENT_READY_LINE
        # Its liveliness token reaches a new session a moment after the agent has declared: look
        # again until it shows (each look must say the run is starting, never that anyone is gone).
        for _ in range(20):
            result = sff("watch", "--connect", endpoint, "--once", "--interval-s", "0.5", timeout=60)
            assert result.returncode == 0, result.stdout
            assert "run starting: plant live, starting up: waiting for step 0" in result.stdout, result.stdout
            assert "gone" not in result.stdout, result.stdout
            if "followers live 1/3" in result.stdout:
                break
    finally:
        stop_children(children)
    assert "followers live 1/3, not joined yet: 2 3" in result.stdout, result.stdout
