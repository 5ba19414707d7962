"""docs/PROTOCOL.md is enough to take a follower's place: tests/conformance_agent.py, written from
it alone (zenoh, msgpack, numpy; no sff package), flies follower 2 of the paper's example with the
protocol's reference law "pd" beside two sff agents; and a peer of another version is refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from sff.scenarios.launch.launcher import free_port
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import SFF, stop_children, wait_for

AGENT = Path(__file__).resolve().parents[1] / "conformance_agent.py"
PD_FOLLOWER = ['follower.2.law="pd"', "sim.duration_s=5"]  # follower 2 (the second [[follower]])


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=open(log, "w"), start_new_session=True)


@pytest.mark.parametrize("scenario, law, grouped", [("paper", "pd", False), ("paper", "none", True),
                                                    ("paper-delay", "pd", False)])
def test_a_foreign_agent_written_from_the_protocol_flies_a_follower(tmp_path, scenario, law, grouped):
    """grouped: followers 1 and 3 in one sff process, which takes its States and sends its Controls
    in Batches (docs/PROTOCOL.md) while the foreign agent's go one by one. paper-delay: the sff
    agents' step is two-phase (each s_i(k) with u_i(k), s_j(k - 1) awaited) and the foreign agent's
    three-phase (its s_i(k) before its u_i(k)), which the sff agents' laws use."""
    endpoint, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "plant"
    steps = 300 if scenario == "paper-delay" else 500
    sets = [f'follower.2.law="{law}"', f"sim.duration_s={steps / 100}"]
    children = []
    try:
        plant = _start([*SFF, "plant", scenario, "--run-id", "foreign", "--listen", endpoint, "--out", str(out),
                        *[a for s in sets for a in ("--set", s)]], tmp_path / "plant.log")
        children.append(plant)
        hosted = [["--id", "1", "--id", "3"]] if grouped else [["--id", "1"], ["--id", "3"]]
        children += [_start([*SFF, "agent", *ids, "--run-id", "foreign", "--mode", "client", "--connect", endpoint],
                            tmp_path / f"agent-{n}.log") for n, ids in enumerate(hosted)]
        foreign = _start([sys.executable, str(AGENT), "--id", "2", "--run-id", "foreign", "--connect", endpoint],
                         tmp_path / "foreign.log")
        children.append(foreign)
        wait_for(lambda: plant.poll() is not None, 120, "the plant")
        assert plant.returncode == 0, (tmp_path / "plant.log").read_text()[-2000:]
        assert foreign.wait(timeout=30) == 0, (tmp_path / "foreign.log").read_text()
        assert [child.wait(timeout=30) for child in children[1:-1]] == [0] * len(hosted)
    finally:
        stop_children(children)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["steps"] == steps
    assert summary["phases"] == (2 if scenario == "paper-delay" else 3), summary["phases_reason"]
    fan_out = summary["fan_out"]
    assert fan_out["processes_batched"] == (1 if grouped else 0), fan_out
    assert fan_out["states_one_by_one"] == steps * (1 if grouped else 3), fan_out  # follower 2's (or everyone's)
    assert summary["plant_messages_rejected"] == 0, summary["rejected_by_kind"]  # none of its messages rejected
    assert all(f["messages_rejected"] == 0 for f in summary["followers"]), summary["followers"]  # by the sff agents
    reference = simulate(load_scenario(scenario, sets))
    with h5py.File(out / "results.h5", "r") as f:
        q, v = f["q"][:], f["v"][:]
    deviation_m = float(np.max(np.abs(q - reference["q"])))
    assert deviation_m <= 1e-9, deviation_m
    assert float(np.max(np.abs(v - reference["v"]))) <= 1e-9
    (tmp_path / "deviation.txt").write_text(f"{deviation_m:.3e}\n")
    print(f"law {law}: the foreign agent's run deviates from the in-process run by at most {deviation_m:.3e} m")


def test_an_agent_of_another_protocol_version_is_refused_naming_both(tmp_path):
    endpoint, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "plant"
    plant = _start([*SFF, "plant", "paper", "--run-id", "versions", "--listen", endpoint, "--out", str(out),
                    "--set", "sim.startup_timeout_s=20"], tmp_path / "plant.log")
    try:
        wait_for(lambda: (out / "scenario.toml").exists(), 60, "the plant")
        foreign = subprocess.run([sys.executable, str(AGENT), "--id", "2", "--run-id", "versions", "--connect",
                                  endpoint, "--protocol", "3"], capture_output=True, text=True, timeout=60)
    finally:
        stop_children([plant])
    assert foreign.returncode == 2, foreign.stderr
    assert "this plant speaks sff protocol 2; the query named protocol 3" in foreign.stderr
    assert "the query named protocol 3" in (tmp_path / "plant.log").read_text()
