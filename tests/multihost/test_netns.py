"""Several machines, for real: the plant and each agent in a Linux network namespace of its own,
joined by veth links to a bridge in a namespace of its own, addresses on those links only.

Needs root (CAP_NET_ADMIN) and `ip netns`; skips with the reason where either is missing. Every
namespace (and so every veth end) is removed afterwards, also when a test fails, and every
process a test starts is killed by its process group.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
import uuid
from pathlib import Path

import pytest

from plant.results import digest_of
from scenarios.loader import load_scenario
from scenarios.reference import simulate
from tests.helpers import SFF, pid_alive

SUBNET = "10.77.{}.{}"
PORT = 7447
AGENT_PORT = 7450


def _netns_unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "the `ip` command is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"sff-probe-{os.getpid()}"
    result = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if result.returncode != 0:
        return f"`ip netns add` is not permitted here: {result.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


REASON = _netns_unavailable()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


def ip(*args: str, ns: str | None = None) -> None:
    command = ["ip", *(["-n", ns] if ns else []), *args]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)}: {result.stderr.strip()}")


class Lab:
    """Namespaces host0 (the plant), host1..hostN (agents), all on one bridge."""

    def __init__(self, hosts: int) -> None:
        tag = uuid.uuid4().hex[:6]
        self.subnet = 77
        self.bridge_ns = f"sff-{tag}-br"
        self.hosts = [f"sff-{tag}-h{h}" for h in range(hosts)]
        self.veth = {}
        self.processes: list[subprocess.Popen] = []
        ip("netns", "add", self.bridge_ns)
        ip("link", "add", "br0", "type", "bridge", ns=self.bridge_ns)
        ip("link", "set", "br0", "up", ns=self.bridge_ns)
        for h, ns in enumerate(self.hosts):
            ip("netns", "add", ns)
            ip("link", "set", "lo", "up", ns=ns)
            outer, inner = f"v{tag}{h}b", f"v{tag}{h}h"
            ip("link", "add", outer, "type", "veth", "peer", "name", inner)
            ip("link", "set", outer, "netns", self.bridge_ns)
            ip("link", "set", inner, "netns", ns)
            ip("link", "set", outer, "master", "br0", ns=self.bridge_ns)
            ip("link", "set", outer, "up", ns=self.bridge_ns)
            ip("addr", "add", f"{self.address(h)}/24", "dev", inner, ns=ns)
            ip("link", "set", inner, "up", ns=ns)
            self.veth[h] = outer

    def address(self, host: int) -> str:
        return SUBNET.format(self.subnet, host + 1)

    def start(self, host: int, *args: str, log: Path) -> subprocess.Popen:
        process = subprocess.Popen(["ip", "netns", "exec", self.hosts[host], *SFF, *args], stdout=subprocess.PIPE,
                                   stderr=open(log, "w"), text=True, start_new_session=True)
        self.processes.append(process)
        return process

    def link(self, host: int, up: bool) -> None:
        ip("link", "set", self.veth[host], "up" if up else "down", ns=self.bridge_ns)

    def close(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                try:
                    os.killpg(process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            process.wait(timeout=10)
        for ns in [*self.hosts, self.bridge_ns]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def lab():
    lab = Lab(4)
    try:
        yield lab
    finally:
        lab.close()
        leftover = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(ns in leftover for ns in [*lab.hosts, lab.bridge_ns])
        assert not any(pid_alive(p.pid) for p in lab.processes)


def plant_args(lab: Lab, run_id: str, out: Path, *sets: str) -> list[str]:
    return ["plant", "paper", "--run-id", run_id, "--listen", f"tcp/{lab.address(0)}:{PORT}", "--out", str(out),
            *[arg for s in sets for arg in ("--set", s)]]


def agent_args(lab: Lab, fid: int, run_id: str) -> list[str]:
    """Follower fid on host fid: connects to the plant and to the earlier followers (complete graph)."""
    args = ["agent", "--id", str(fid), "--run-id", run_id, "--connect", f"tcp/{lab.address(0)}:{PORT}",
            "--listen", f"tcp/{lab.address(fid)}:{AGENT_PORT}"]
    for j in range(1, fid):
        args += ["--connect", f"tcp/{lab.address(j)}:{AGENT_PORT}"]
    return args


def wait_exit(process: subprocess.Popen, timeout_s: float) -> int:
    try:
        return process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{process.args[3:6]} did not exit within {timeout_s} s")


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def reference_digest():
    return digest_of(simulate(load_scenario("paper", ["sim.duration_s=5"])))


@pytest.mark.parametrize("agents_first", [False, True], ids=["plant-first", "agents-first"])
def test_the_paper_example_across_namespaces_has_the_single_host_digest(lab, tmp_path, reference_digest, agents_first):
    out = tmp_path / "plant"
    run_id = f"netns-{agents_first}"
    agents = []
    if not agents_first:
        plant = lab.start(0, *plant_args(lab, run_id, out, "sim.duration_s=5"), log=tmp_path / "plant.log")
        time.sleep(1.0)
    for fid in (1, 2, 3):
        agents.append(lab.start(fid, *agent_args(lab, fid, run_id), log=tmp_path / f"agent-{fid}.log"))
    if agents_first:
        time.sleep(2.0)  # the agents wait for a plant that is not there yet
        plant = lab.start(0, *plant_args(lab, run_id, out, "sim.duration_s=5"), log=tmp_path / "plant.log")
    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    for agent in agents:
        assert wait_exit(agent, 30) == 0
    result = summary(out)
    assert result["status"] == "completed" and result["steps"] == 500
    assert result["digest"] == reference_digest


def test_a_link_down_for_3_s_is_detected_degraded_and_rejoined(lab, tmp_path):
    out = tmp_path / "plant"
    plant = lab.start(0, *plant_args(lab, "netns-link", out, "sim.duration_s=20", "sim.real_time_factor=1",
                                     "degraded.plant_grace_s=20"), log=tmp_path / "plant.log")
    agents = [lab.start(fid, *agent_args(lab, fid, "netns-link"), log=tmp_path / f"agent-{fid}.log") for fid in (1, 2, 3)]
    deadline = time.monotonic() + 60
    while not (out / "results.h5").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(4.0)
    lab.link(2, up=False)  # follower 2's host loses the network
    time.sleep(3.0)
    lab.link(2, up=True)
    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    for agent in agents:
        wait_exit(agent, 30)
    result = summary(out)
    assert result["status"] == "completed"
    events = [(e["event"], e.get("follower")) for e in result["events"]]
    assert ("gone", 2) in events and ("back", 2) in events, events  # detected, degraded, rejoined, recorded
    gone = next(e for e in result["events"] if e["event"] == "gone")
    back = next(e for e in result["events"] if e["event"] == "back")
    assert 1.0 <= back["wall_time"] - gone["wall_time"] <= 8.0
    for fid in (1, 3):  # the others never left
        assert ("gone", fid) not in events
    final = {f["id"]: f["final_position_error_m"] for f in result["followers"]}
    assert all(error < 0.01 for error in final.values()), final


def test_wrong_run_id_unknown_follower_and_a_second_copy_of_a_live_follower_exit_2(lab, tmp_path, reference_digest):
    out = tmp_path / "plant"
    run_id = "netns-ids"
    plant = lab.start(0, *plant_args(lab, run_id, out, "sim.duration_s=5", "sim.real_time_factor=1"),
                      log=tmp_path / "plant.log")
    agents = [lab.start(fid, *agent_args(lab, fid, run_id), log=tmp_path / f"agent-{fid}.log") for fid in (1, 2, 3)]
    deadline = time.monotonic() + 60
    while not (out / "results.h5").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    connect = ["--connect", f"tcp/{lab.address(0)}:{PORT}"]
    cases = [
        (["agent", "--id", "2", "--run-id", run_id, *connect, "--listen", f"tcp/{lab.address(2)}:{AGENT_PORT + 1}"],
         [f"follower 2 is already live in run {run_id}"]),
        (["agent", "--id", "9", "--run-id", run_id, *connect], ["follower 9", run_id, "not in the scenario"]),
        (["agent", "--id", "1", "--run-id", "no-such-run", *connect, "--startup-timeout-s", "3"],
         ["follower 1", "no-such-run", "no plant answered"]),
    ]
    for n, (args, says) in enumerate(cases):
        log = tmp_path / f"intruder-{n}.log"
        intruder = lab.start(2, *args, log=log)
        assert wait_exit(intruder, 30) == 2, log.read_text()
        text = log.read_text()
        assert all(part in text for part in says) and "Traceback" not in text, text
    assert wait_exit(plant, 120) == 0, (tmp_path / "plant.log").read_text()[-2000:]
    for agent in agents:
        assert wait_exit(agent, 30) == 0
    result = summary(out)
    assert result["status"] == "completed" and result["digest"] == reference_digest  # the run was not disturbed
    assert not [e for e in result["events"] if e["event"] in ("gone", "back")]
