"""The plant process ``sff run`` starts before it reads the scenario (scenarios.launch.early): it
ends when it is not needed, when its launcher dies, and a dead one is replaced by a cold start.
(Real processes; that a run through it gives the paper's digest is tests/integration/test_swarm.py's
``sff run``.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sff.bus.process import EXIT_BAD_INPUT, PARENT_ENV
from sff.scenarios.cli import parse, plant_inputs, plant_inputs_of
from sff.scenarios.launch.children import child_environment, python_command
from sff.scenarios.launch.early import EarlyPlant
from sff.scenarios.spec.loader import dump_scenario, load_scenario


def children_of(launcher_pid: int) -> list[int]:
    """The processes whose environment names ``launcher_pid`` as their launcher (SFF_PARENT_PID)."""
    mark = f"{PARENT_ENV}={launcher_pid}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if mark in (entry / "environ").read_bytes().split(b"\0") and b"Z" not in \
                        (entry / "stat").read_bytes().rsplit(b")", 1)[1][:3]:
                    found.append(int(entry.name))
            except OSError:
                pass
    return found


def gone_within(pid_of_launcher: int, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while children_of(pid_of_launcher):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_sff_run_with_a_bad_scenario_leaves_no_plant_behind(tmp_path):
    process = subprocess.Popen(python_command("sff.scenarios.cli", "run", "paper", "--set", "sim.dt_sx=0.01",
                                              "--out", str(tmp_path / "run")),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=child_environment(), text=True)
    _, err = process.communicate(timeout=60)
    assert process.returncode == EXIT_BAD_INPUT
    assert "dt_sx" in err
    assert gone_within(process.pid)
    assert not (tmp_path / "run").exists()


def test_an_early_plant_ends_when_its_launcher_dies_before_its_command():
    code = ("from sff.scenarios.launch.early import EarlyPlant\nimport os, sys, time\n"
            "e = EarlyPlant()\nprint(e.process.pid, flush=True)\ntime.sleep(0.3)\nos._exit(0)\n")
    launcher = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=child_environment(),
                              timeout=60, check=True)
    pid = int(launcher.stdout.split()[0])
    try:
        deadline = time.monotonic() + 10.0
        while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not Path(f"/proc/{pid}").exists(), "the early plant outlived its launcher"
    finally:
        if Path(f"/proc/{pid}").exists():
            os.killpg(pid, signal.SIGKILL)


def test_a_dead_early_plant_is_not_handed_a_command(tmp_path):
    early = EarlyPlant()
    pid = early.process.pid
    os.killpg(pid, signal.SIGKILL)
    early.process.wait()
    assert early.become(["plant", str(tmp_path / "scenario.toml")], {}, tmp_path / "plant.log") is None
    assert early.process is None
    early.discard()  # nothing left to end


def test_a_discarded_early_plant_ends_and_its_pipes_close():
    early = EarlyPlant()
    process = early.process
    early.discard()
    assert process.returncode is not None
    assert process.stdout.closed and process.stdin.closed
    assert early.process is None


def test_an_early_plant_whose_scenario_the_launcher_cannot_read_reads_it_itself(tmp_path):
    """The launcher hands the plant what it made of the scenario (cli.plant_inputs); where that fails
    the command carries none, and the plant's own reading says what is wrong, as a cold plant's."""
    (tmp_path / "scenario.toml").write_text("[sim]\ndt_sx = 0.01\n")
    early = EarlyPlant()
    process = early.become(["plant", str(tmp_path / "scenario.toml"), "--run-id", "r", "--out", str(tmp_path / "run")],
                           child_environment(), tmp_path / "plant.log")
    try:
        assert process.wait(timeout=30) == EXIT_BAD_INPUT
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        process.stdout.close()
    assert "dt_sx" in (tmp_path / "plant.log").read_text()


PRESETS = sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "scenarios" / "spec" / "presets").glob("*.toml"))
VARIANTS = [(name, []) for name in PRESETS] + [
    ("paper", ["plant.dynamics=inertial", "plant.forces.j2=true", "plant.forces.drag=true"]),
    ("paper", ["network.default.delay.kind=uniform", "network.default.delay.low_s=0.01", "network.default.delay.high_s=0.03",
               "network.default.loss.kind=bernoulli", "network.default.loss.p=0.1"]),
    ("ring100", ["formation.followers=300"]),
]


@pytest.mark.parametrize(("name", "sets"), VARIANTS, ids=lambda v: v if isinstance(v, str) else ",".join(v) or "-")
def test_what_sff_run_hands_its_plant_is_what_the_plant_makes_of_the_file(tmp_path, name, sets):
    """The launcher makes the early plant's inputs from the scenario it validated (cli.plant_inputs_of);
    a cold plant makes them from the file that scenario was written to (cli.plant_inputs): the same."""
    scenario = load_scenario(name, sets)
    path = tmp_path / "scenario.toml"
    path.write_text(dump_scenario(scenario))
    assert plant_inputs_of(scenario) == plant_inputs(parse(["plant", str(path), "--run-id", "r"]))
