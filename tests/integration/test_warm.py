"""Warm processes for campaigns (issue 27): a point forked from the zygote is bit for bit a cold
`sff run` of the same scenario, nothing of one point reaches the next, and no process of a point
- completed, failed or degraded - takes part in another."""

from __future__ import annotations

import json
import os
import subprocess
import tempfile

from sff.scenarios.launch.children import child_environment
from sff.scenarios.launch.zygote import Zygote
from tests.helpers import SFF, pid_alive
from tests.integration.test_user_law import EXAMPLES, RAISING_LAW

PLAIN = ["--set", "sim.duration_s=2"]
FAULTED = ["--set", "sim.duration_s=2", "--set", "follower.2.mass_kg=1.3", "--fault", "freeze:3@0.5-1",
           "--fault", "kill:1@1.2", "--fault", "restart:1@1.5"]
FAILING = ["--set", "sim.duration_s=5", "--set", 'follower.2.law="failing_law:FailsAtStep50"']
# the leader's keep-out is larger than its closest approach to follower 1 (88.9 m): a degraded result
# (a restart that misses sim.startup_timeout_s = 0.05 s did too, until warm agents got back within it)
DEGRADED = ["--set", "sim.duration_s=2", "--set", "safety.keep_out_m=100", "--set", 'safety.on_violation="degrade"']


def warm_point(zygote: Zygote, out, args: list[str], env: dict) -> tuple[int, str]:
    with tempfile.TemporaryFile() as output:
        process = zygote.fork(["run", "paper", "--out", str(out), "--quiet", "--no-figures", *args], env,
                              stdout=output, stderr=output)
        code = process.wait(timeout=240)
        output.seek(0)
        return code, output.read().decode(errors="replace")


def digest(run_dir) -> str:
    return json.loads((run_dir / "summary.json").read_text())["digest"]


def point_pids(run_dir) -> set[int]:
    return set(json.loads((run_dir / "processes.json").read_text())["all"])


def test_warm_points_alternating_scenarios_and_faults_equal_cold_runs_and_share_no_process(tmp_path):
    (tmp_path / "failing_law.py").write_text(RAISING_LAW)
    env = {**child_environment(),
           "PYTHONPATH": os.pathsep.join([str(tmp_path), str(EXAMPLES), child_environment().get("PYTHONPATH", "")])}
    cold = {}
    for name, args in (("plain", PLAIN), ("faulted", FAULTED)):
        run = subprocess.run([*SFF, "run", "paper", "--out", str(tmp_path / f"cold-{name}"), "--quiet", "--no-figures",
                              *args], capture_output=True, text=True, timeout=240)
        assert run.returncode == 0, run.stderr
        cold[name] = digest(tmp_path / f"cold-{name}")
    assert cold["plain"] != cold["faulted"]
    with Zygote() as zygote:
        seen: set[int] = set()
        for n, (name, args) in enumerate((("plain", PLAIN), ("faulted", FAULTED), ("failing", FAILING),
                                          ("plain", PLAIN), ("degraded", DEGRADED))):
            out = tmp_path / f"warm-{n}-{name}"
            code, output = warm_point(zygote, out, args, env)
            pids = point_pids(out)
            assert not pids & seen, f"point {n} ({name}) reused a process of an earlier point"
            seen |= pids
            assert not any(pid_alive(pid) for pid in pids), f"point {n} ({name}) left a process running"
            if name == "failing":  # a user's law (found on the request's PYTHONPATH) raised: the point failed
                assert code == 1 and "FailsAtStep50) raised in finish at step 50" in output, output
                assert json.loads((out / "summary.json").read_text())["status"] == "failed"
                continue
            if name == "degraded":
                assert code == 1 and json.loads((out / "summary.json").read_text())["status"] == "degraded", output
                continue
            assert code == 0, output
            assert digest(out) == cold[name], f"point {n} ({name}): warm digest differs from the cold run's"
            assert "sff: warning: nu" not in output  # --quiet, as a cold run


def test_a_forked_process_reports_its_exit_and_ends_when_its_launcher_goes(tmp_path):
    """The handle a launcher holds behaves as subprocess.Popen's: the exit code (negative for a
    signal), a pipe for stdout; a launcher that dies (its connection closes) takes its process along."""
    import signal
    import socket
    import subprocess as sp

    from sff.scenarios.launch.launcher import free_port
    from tests.helpers import wait_for

    env = child_environment()
    with Zygote() as zygote:
        refused = zygote.fork(["run", "no-such-preset"], env, stdout=sp.PIPE, stderr=sp.DEVNULL)
        assert refused.wait(timeout=60) == 2  # bad input, as a cold `sff run no-such-preset`
        assert refused.stdout.read() == b""
        router = zygote.fork(["router", "--listen", f"tcp/127.0.0.1:{free_port()}"], env, stdout=sp.PIPE)
        assert b"router listening on" in router.stdout.readline()
        assert router.poll() is None
        os.killpg(router.pid, signal.SIGKILL)  # its own process group, as a cold child's
        assert router.wait(timeout=30) == -signal.SIGKILL
        orphan = zygote.fork(["router", "--listen", f"tcp/127.0.0.1:{free_port()}"], env, stdout=sp.PIPE)
        assert b"router listening on" in orphan.stdout.readline()
        pid = orphan.pid  # (the zygote's answer, read before the connection goes)
        orphan._sock.shutdown(socket.SHUT_RDWR)  # its launcher is gone
        wait_for(lambda: not pid_alive(pid), 30, "the orphaned process to end")


def test_a_forked_plant_given_its_launchers_reading_of_the_scenario_does_not_read_the_file(tmp_path):
    """A point's launcher hands its plant the scenario it read (cli.PlantInputs), as sff run does its
    early plant: the plant forked with them never opens its scenario file (a missing one stops only
    the plant forked without them), and waits for its agents (none come: the start-up timeout)."""
    from sff.scenarios.cli import plant_inputs_of
    from sff.scenarios.launch.launcher import free_port
    from sff.scenarios.spec.loader import load_scenario

    inputs = plant_inputs_of(load_scenario("paper", ["sim.startup_timeout_s=0.3"]))
    codes = {}
    with Zygote() as zygote:
        for name, given in (("without", None), ("with", inputs)):
            args = ["plant", str(tmp_path / "no-such-scenario.toml"), "--run-id", f"inputs-{name}",
                    "--listen", f"tcp/127.0.0.1:{free_port()}", "--out", str(tmp_path / name)]
            with open(tmp_path / f"{name}.log", "wb") as log:
                codes[name] = zygote.fork(args, child_environment(), stdout=log, stderr=log,
                                          inputs=given).wait(timeout=60)
    assert codes["without"] == 2 and "no-such-scenario.toml" in (tmp_path / "without.log").read_text()
    summary = json.loads((tmp_path / "with" / "summary.json").read_text())
    assert codes["with"] == 1 and summary["status"] == "failed", (tmp_path / "with.log").read_text()
    assert "not live within 0.3 s" in summary["error"]


def open_files(pid: int) -> set[str]:
    """What the descriptors of a running process point to (those closed while looking: left out)."""
    found = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            found.add(os.readlink(f"/proc/{pid}/fd/{fd}"))
        except FileNotFoundError:
            pass
    return found


def test_the_zygote_outlives_a_launcher_gone_unanswered_keeps_requests_apart_and_forks_a_large_plant(tmp_path):
    """Found on review of the pipelined requests: a launcher gone before the zygote's answer made
    the answer's EPIPE end the zygote, and every process it had forked; a request still arriving
    left its descriptors in a process forked meanwhile; a plant's inputs over the request limit
    (a 1,000-follower scenario) made the zygote drop the request unanswered; and a process forked
    pinned (``cpu``) is pinned by the zygote, so that its launcher need not wait for its pid."""
    import json
    import signal
    import socket

    from sff.scenarios.cli import plant_inputs_of
    from sff.scenarios.launch.launcher import free_port
    from sff.scenarios.launch.zygote import fork
    from sff.scenarios.spec.loader import load_scenario

    env = child_environment()
    cpu = sorted(os.sched_getaffinity(0))[-1]
    with Zygote() as zygote:
        other = fork(zygote.socket_path, ["router", "--listen", f"tcp/127.0.0.1:{free_port()}"], {**env,
                     **zygote.environment()}, stdout=subprocess.PIPE, cpu=cpu)  # pinned, as processes.pin_cpus does
        assert b"router listening on" in other.stdout.readline()  # another point's process, running
        assert {frozenset(os.sched_getaffinity(int(tid))) for tid in os.listdir(f"/proc/{other.pid}/task")} == \
            {frozenset({cpu})}, "every thread of a pinned forked process on its CPU"
        gone = fork(zygote.socket_path, ["--help"], env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        gone._sock.close()  # its launcher died with the request unanswered
        # half a request, with its descriptors, while another process is forked
        read_end, write_end = os.pipe()
        half = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        half.connect(zygote.socket_path)
        data = json.dumps({"argv": ["--help"], "env": env, "cwd": os.getcwd(), "inputs": None}).encode()
        payload = len(data).to_bytes(4, "big") + data
        devnull = os.open(os.devnull, os.O_RDONLY)
        socket.send_fds(half, [payload[:100]], [devnull, write_end, 2])
        os.close(write_end)
        os.close(devnull)
        try:
            meanwhile = zygote.fork(["router", "--listen", f"tcp/127.0.0.1:{free_port()}"], env, stdout=subprocess.PIPE)
            assert b"router listening on" in meanwhile.stdout.readline()
            pipe = os.readlink(f"/proc/self/fd/{read_end}")
            assert pipe not in open_files(meanwhile.pid), "a process forked meanwhile holds another request's stdout"
            os.killpg(meanwhile.pid, signal.SIGKILL)
            meanwhile.wait(timeout=30)
        finally:
            half.close()
            os.close(read_end)
        assert zygote.process.poll() is None and other.poll() is None, "the zygote (or its processes) ended"
        # a plant whose inputs are over the request's limit reads its scenario file itself (here: missing)
        inputs = plant_inputs_of(load_scenario("ring100", ["formation.followers=1000"]))
        with open(tmp_path / "large.log", "wb") as log:
            large = zygote.fork(["plant", str(tmp_path / "no-such-scenario.toml"), "--run-id", "large", "--listen",
                                 f"tcp/127.0.0.1:{free_port()}", "--out", str(tmp_path / "large")], env,
                                stdout=log, stderr=log, inputs=inputs)
            assert large.wait(timeout=60) == 2, (tmp_path / "large.log").read_text()
        assert "no-such-scenario.toml" in (tmp_path / "large.log").read_text()
        os.killpg(other.pid, signal.SIGKILL)
        assert other.wait(timeout=30) == -signal.SIGKILL


def test_a_forked_process_waited_for_by_two_threads_reports_its_own_exit_code():
    """The launcher polls its plant from one thread while another waits for its exit: the thread
    that did not read the exit saw a closed socket and took it for a dead zygote, and a completed
    run was reported as its plant killed by SIGKILL (1 point in 5 of a sweep, once)."""
    import threading

    with Zygote() as zygote:
        for _ in range(10):
            process = zygote.fork(["--help"], child_environment(), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
            waiter = threading.Thread(target=process.wait)
            waiter.start()
            while process.poll() is None:
                pass
            waiter.join(timeout=30)
            assert not waiter.is_alive()
            assert process.returncode == 0
