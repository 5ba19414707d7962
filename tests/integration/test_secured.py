"""A secured run on this machine: the configs of `sff certs` alone (mutual TLS, passwords, access
control) wire the plant, `sff router` and the agents; the run keeps the plain run's digest.
(The refusals of outsiders are tested across network namespaces: tests/multihost.)"""

from __future__ import annotations

import json
import signal
import subprocess

from plant.results import digest_of
from scenarios.launch.launcher import free_port
from scenarios.launch.reference import simulate
from scenarios.spec.loader import load_scenario
from tests.helpers import SFF, sff, stop_children, wait_for


def test_plant_router_and_agents_from_sff_certs_configs_alone_keep_the_digest(tmp_path):
    certs = tmp_path / "certs"
    plant_at, router_at = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    made = sff("certs", str(certs), "--plant-endpoint", plant_at, "--router-endpoint", router_at)
    assert made.returncode == 0, made.stderr
    children = []

    def start(*args: str, log: str) -> subprocess.Popen:
        child = subprocess.Popen([*SFF, *args], stdout=subprocess.DEVNULL, stderr=open(tmp_path / log, "w"),
                                 start_new_session=True)
        children.append(child)
        return child

    try:
        start("router", "--zenoh-config", str(certs / "router.json5"), log="router.log")
        plant = start("plant", "paper", "--run-id", "secured", "--zenoh-config", str(certs / "plant.json5"),
                      "--out", str(tmp_path / "plant"), "--set", "sim.duration_s=2", log="plant.log")
        agents = [start("agent", "--id", str(fid), "--run-id", "secured", "--zenoh-config",
                        str(certs / f"agent-{fid}.json5"), log=f"agent-{fid}.log") for fid in (1, 2, 3)]
        wait_for(lambda: plant.poll() is not None, 120, "the plant")
        assert plant.returncode == 0, (tmp_path / "plant.log").read_text()[-2000:]
        assert [agent.wait(timeout=30) for agent in agents] == [0, 0, 0]
    finally:
        stop_children(children, signal.SIGTERM)
    summary = json.loads((tmp_path / "plant" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["plant_messages_rejected"] == 0
    assert summary["digest"] == digest_of(simulate(load_scenario("paper", ["sim.duration_s=2"])))
