"""A secured run on this machine: the configs of `sff certs` alone (mutual TLS, passwords, access
control) wire the plant, `sff router` and the agents; the run keeps the plain run's digest, with
one process per follower and with one process of several. A process cannot speak for a follower
its certificate does not name. (The refusals of outsiders are tested across network namespaces:
tests/multihost.)"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from sff.bus.process import READY_LINE
from sff.plant.results import digest_of
from sff.scenarios.launch.launcher import free_port
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import SFF, sff, stop_children, wait_for

PROBE = Path(__file__).resolve().parents[1] / "multihost" / "probe.py"
DIGEST = digest_of(simulate(load_scenario("paper", ["sim.duration_s=2"])))
DELAYED_DIGEST = digest_of(simulate(load_scenario("paper-delay", ["sim.duration_s=2"])))


class Deployment:
    """The processes of one secured run, each in a session of its own, stopped whatever happens."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path, self.children = tmp_path, []

    def start(self, *args: str, log: str, stdout=subprocess.DEVNULL) -> subprocess.Popen:
        child = subprocess.Popen([*SFF, *args], stdout=stdout, stderr=open(self.tmp_path / log, "w"),
                                 start_new_session=True)
        self.children.append(child)
        return child

    def plant(self, config: Path, scenario: str = "paper") -> subprocess.Popen:
        """`sff plant` from its config alone, once it listens."""
        out = self.tmp_path / "plant.out"
        plant = self.start("plant", scenario, "--run-id", "secured", "--zenoh-config", str(config), "--out",
                           str(self.tmp_path / "plant"), "--set", "sim.duration_s=2", log="plant.log",
                           stdout=open(out, "w"))
        wait_for(lambda: READY_LINE in out.read_text() or plant.poll() is not None, 120, "the plant to listen")
        return plant

    def finish(self, plant: subprocess.Popen, agents: list[subprocess.Popen]) -> dict:
        wait_for(lambda: plant.poll() is not None, 120, "the plant")
        assert plant.returncode == 0, (self.tmp_path / "plant.log").read_text()[-2000:]
        assert [agent.wait(timeout=30) for agent in agents] == [0] * len(agents)
        return json.loads((self.tmp_path / "plant" / "summary.json").read_text())


def test_plant_router_and_agents_from_sff_certs_configs_alone_keep_the_digest(tmp_path):
    """paper-delay: each agent, a client of the router, holds its s_i for its neighbours (its word on
    held/I is let through for its own follower) and keeps the digest."""
    certs = tmp_path / "certs"
    plant_at, router_at = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    made = sff("certs", str(certs), "--plant-endpoint", plant_at, "--router-endpoint", router_at)
    assert made.returncode == 0, made.stderr
    run = Deployment(tmp_path)
    try:
        run.start("router", "--zenoh-config", str(certs / "router.json5"), log="router.log")
        plant = run.plant(certs / "plant.json5", "paper-delay")
        # Follower 1's credentials, speaking for follower 2 (its Control, its s_2, a Batch naming it)
        # while the agents start and step; and, the yardstick, on follower 1's own checkpoint key.
        key = "sff/secured"
        forger = subprocess.Popen([sys.executable, str(PROBE), "--connect", plant_at, "--config",
                                   str(certs / "agent-1.json5"), "--put", f"{key}/control/2", "--put",
                                   f"{key}/sliding/2", "--put", f"{key}/controls/{'ab' * 16}", "--put",
                                   f"{key}/checkpoint/1", "--listen-s", "3"], stdout=subprocess.PIPE, text=True)
        run.children.append(forger)
        agents = [run.start("agent", "--id", str(fid), "--run-id", "secured", "--zenoh-config",
                            str(certs / f"agent-{fid}.json5"), log=f"agent-{fid}.log") for fid in (1, 2, 3)]
        forged = json.loads(forger.communicate(timeout=60)[0])
        summary = run.finish(plant, agents)
    finally:
        stop_children(run.children, signal.SIGTERM)
    assert forged["opened"] and forged["put"] > 100, forged
    assert summary["status"] == "completed" and summary["digest"] == DELAYED_DIGEST
    for fid in (1, 2, 3):  # 200 steps, s_i held for ten: s_i(0) alone, then Batches of steps 1-9, 10-19, ...
        assert "199 s_i went in 20 held Batches" in (tmp_path / f"agent-{fid}.log").read_text()
    # What the access control lets through reaches the plant and is refused there; nothing on
    # follower 2's keys came through (the plant counted no control, no batch; the agents no sliding).
    assert set(summary["rejected_by_kind"]) == {"checkpoint"}, summary["rejected_by_kind"]
    assert all(f["messages_rejected"] == 0 for f in summary["followers"]), summary["followers"]


def test_one_process_of_three_followers_from_its_certificate_keeps_the_digest(tmp_path):
    """`sff certs --followers-per-process 3`: agent-1.json5 is the process of followers 1..3 (one
    certificate naming them, its own session's Batch key in the policy); it takes its States and
    sends its Controls in Batches."""
    certs = tmp_path / "certs"
    plant_at = f"tls/127.0.0.1:{free_port()}"
    made = sff("certs", str(certs), "--plant-endpoint", plant_at, "--followers-per-process", "3")
    assert made.returncode == 0, made.stderr
    assert sorted(p.name for p in certs.glob("agent-*.json5")) == ["agent-1.json5"]
    run = Deployment(tmp_path)
    try:
        plant = run.plant(certs / "plant.json5")
        agent = run.start("agent", "--id", "1", "--id", "2", "--id", "3", "--run-id", "secured", "--zenoh-config",
                          str(certs / "agent-1.json5"), log="agent.log")
        summary = run.finish(plant, [agent])
    finally:
        stop_children(run.children, signal.SIGTERM)
    assert summary["status"] == "completed" and summary["plant_messages_rejected"] == 0
    assert summary["digest"] == DIGEST
    assert summary["fan_out"]["processes_batched"] == 1 and summary["fan_out"]["state_batches"] > 0, summary["fan_out"]
