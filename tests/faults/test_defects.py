"""Regression tests for the defects a hostile test of the landed main found (issue 10). Each
test names its defect; each failed before its fix."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import pytest

from sff.plant.results import digest_of, finite_json
from sff.scenarios.launch.launcher import free_port
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import SFF, LiveRun, foreign_peer_script, pause, sff, summary_of, wait_for


def test_defect_1_a_stall_of_the_plant_itself_is_waited_out_and_recorded(tmp_path):
    """SIGSTOP of the plant for 1.5 s. Issue 10: every follower dropped out meanwhile and the run
    claimed a clean completion with another digest. Issue 16: nobody drops out (the links outlive
    the stall, the agents wait for the plant), the digest is the clean run's, the stall an event."""
    out = tmp_path / "stalled"
    with LiveRun(out, "--set", "sim.duration_s=8", "--set", "sim.real_time_factor=2") as run:
        run.wait_until_stepping()
        time.sleep(1.0)
        pause(run.pids()["plant"], 1.5)
        code, _, stderr = run.communicate(timeout_s=120)
    summary = summary_of(out)
    assert code == 0, stderr
    assert summary["status"] == "completed" and summary["digest"] == clean_digest("sim.duration_s=8")
    (stall,) = [e for e in summary["events"] if e["event"] == "plant_stalled"]
    assert 1.4 < stall["stall_s"] < 3.0 and summary["plant_stalls"]["max_s"] >= stall["stall_s"]
    assert not [e for e in summary["events"] if e["event"] == "gone"] and summary["absence"] == {}


def clean_digest(*overrides: str) -> str:
    return digest_of(simulate(load_scenario("paper", list(overrides))))


def test_defect_3_sff_plant_never_overwrites_an_earlier_run(tmp_path):
    out = tmp_path / "earlier"
    assert sff("run", "paper", "--out", str(out), "--set", "sim.duration_s=0.2", "--quiet", "--no-figures").returncode == 0
    before = {name: (out / name).read_bytes() for name in ("results.h5", "summary.json")}
    result = sff("plant", "paper", "--run-id", "x", "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_port()}",
                 "--set", "sim.startup_timeout_s=2")
    assert result.returncode == 2 and "already holds a run" in result.stderr, result.stderr
    assert {name: (out / name).read_bytes() for name in before} == before


def test_defect_6_an_absurd_initial_state_is_bad_input_and_a_blown_up_value_still_gets_a_summary(tmp_path):
    result = sff("run", "paper", "--out", str(tmp_path / "far"), "--quiet",
                 "--set", "follower.1.initial_state=[1e200,0.0,0.0,0.0,0.0,0.0]")
    assert result.returncode == 2 and "not less than the orbit radius" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    # What made the summary writer raise (inf in a JSON document) is written as null instead.
    assert json.loads(json.dumps(finite_json({"e": float("inf"), "v": [1.0, float("nan")]}))) == {"e": None,
                                                                                                 "v": [1.0, None]}


def test_defect_6_a_law_that_yields_a_non_finite_value_fails_naming_it():
    from sff.agents.stepping import require_finite as _require_finite
    from sff.bus.messages import State
    from sff.bus.process import RunFailed

    state = State(7, 0.07, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    _require_finite(2, 7, "thrust u_i", (1.0, 2.0, 3.0), state)  # finite: nothing happens
    with pytest.raises(RunFailed, match="follower 2: the thrust u_i is not finite at step 7"):
        _require_finite(2, 7, "thrust u_i", (1.0, float("inf"), 3.0), state)


def test_defect_7_a_plant_whose_agents_never_come_writes_a_summary_naming_the_run(tmp_path):
    out = tmp_path / "alone"
    result = sff("plant", "paper", "--run-id", "lonely", "--listen", f"tcp/127.0.0.1:{free_port()}", "--out", str(out),
                 "--set", "sim.startup_timeout_s=2", timeout=60)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    summary = summary_of(out)
    assert summary["status"] == "failed" and "--run-id lonely" in summary["error"]
    assert "follower(s) 1..3 not live" in summary["error"]  # (1..3: a 1,000-follower run's message stays one line)


@pytest.mark.parametrize("case", ["an existing file", "under a file", "deep toml", "deep --set"])
def test_defect_10_bad_paths_and_absurd_nesting_exit_2_in_one_line(tmp_path, case):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a directory")
    deep = tmp_path / "deep.toml"
    deep.write_text("[" + ".".join(["a"] * 20000) + "]\n")
    args = {"an existing file": ["paper", "--out", str(a_file)],
            "under a file": ["paper", "--out", str(a_file / "run")],
            "deep toml": [str(deep), "--out", str(tmp_path / "r")],
            "deep --set": ["paper", "--out", str(tmp_path / "r"), "--set", ".".join(["a"] * 20000) + "=1"]}[case]
    result = sff("run", *args, "--quiet")
    lines = [line for line in result.stderr.splitlines() if line.strip() and "warning" not in line]
    assert result.returncode == 2 and len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert ("not a directory" in lines[0] or "Not a directory" in lines[0]) if "file" in case \
        else "nested more than" in lines[0]


def test_defect_11_a_coarse_step_and_a_diverging_run_are_warned_about(tmp_path):
    out = tmp_path / "coarse"
    result = sff("run", "paper", "--out", str(out), "--set", "sim.dt_s=10", "--set", "sim.duration_s=100", "--no-figures")
    assert result.returncode == 0
    assert "sim.dt_s = 10 s is 1000 times the paper's 0.01 s" in result.stderr
    assert "follower 1 diverged" in result.stderr
    warnings = summary_of(out)["warnings"]
    assert any("diverged" in w for w in warnings) and any("sim.dt_s = 10 s" in w for w in warnings)
    far = sff("run", "paper", "--out", str(tmp_path / "far"), "--set", "sim.duration_s=1", "--quiet", "--no-figures",
              "--set", "follower.1.initial_state=[1e6,0.0,0.0,0.0,0.0,0.0]")
    # --quiet: nothing but the result on the terminal; the start-up warning is the summary's
    assert "starts 1e+06 m" not in far.stderr and "nu = 1.111" not in far.stderr, far.stderr
    assert any("follower 1 starts 1e+06 m from its desired motion" in w for w in summary_of(tmp_path / "far")["warnings"])


def test_defect_12_an_agent_terminated_from_outside_marks_the_summary_degraded(tmp_path):
    out = tmp_path / "terminated"
    with LiveRun(out, "--set", "sim.duration_s=6", "--set", "sim.real_time_factor=2") as run:
        run.wait_until_stepping()
        time.sleep(1.0)  # well into the run (a follower lost before step 0 fails the start instead)
        os.kill(run.pids()["agent-2"], signal.SIGTERM)
        code, _, stderr = run.communicate(timeout_s=60)
    summary = summary_of(out)
    assert code == 1 and "agent-2" in stderr
    assert summary["status"] == "degraded" and "agent-2" in summary["error"], summary["error"]


def test_defect_13_a_killed_launcher_leaves_no_traceback_in_any_log(tmp_path):
    out = tmp_path / "orphaned"
    launcher = subprocess.Popen([*SFF, "run", "paper", "--out", str(out), "--quiet", "--no-figures", "--set", "sim.duration_s=60",
                                 "--set", "sim.real_time_factor=1"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: (out / "results.h5").exists(), 60, "step 0")
        time.sleep(1.0)  # well into the run (followers lost before step 0 fail the start instead)
        pids = json.loads((out / "processes.json").read_text())["processes"]
        launcher.send_signal(signal.SIGKILL)
        launcher.wait(timeout=10)
        wait_for(lambda: not any(os.path.exists(f"/proc/{pid}") and
                                 open(f"/proc/{pid}/stat").read().split()[2] != "Z" for pid in pids.values()),
                 30, "the children to go")
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
        launcher.wait(timeout=10)
    for log in (out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(), log.read_text()[-2000:]
    summary = summary_of(out)
    assert summary["status"] == "interrupted" and summary["steps"] > 0
    with h5py.File(out / "results.h5", "r") as f:
        assert f["t"].shape[0] > 0


@pytest.fixture
def tiny_disk(tmp_path):
    """A 2 MiB tmpfs (root only); unmounted afterwards."""
    mount_point = tmp_path / "tiny"
    mount_point.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount_point)], capture_output=True,
                          text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {made.stderr.strip()}")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)


def test_defect_2_a_full_disk_stops_the_run_with_every_written_row_valid_and_a_summary(tiny_disk):
    import numpy as np

    out = tiny_disk / "run"
    result = sff("run", "paper", "--out", str(out), "--quiet", timeout=120)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert "less than the" in result.stderr and "MiB the next block of results needs" in result.stderr
    summary = summary_of(out)
    assert summary["status"] == "failed" and "results.h5 holds the" in summary["error"]
    with h5py.File(out / "results.h5", "r") as f:
        t = f["t"][()]
        assert f.attrs["steps_written"] == len(t) == summary["steps"] > 0  # no row claimed that is not there
        assert np.allclose(t, np.arange(len(t)) * 0.01)  # and no row of zeros among them
        assert np.all(np.isfinite(f["q"][()])) and not np.all(f["q"][-1] == 0.0)
    # ... and the rows the journal keeps are said (issue 17: "498 steps" while sff plot recovered 747)
    assert summary["steps_completed"] == summary["steps"] + summary["steps_in_journal"]
    assert summary["steps_in_journal"] > 0 and "in the journal: `sff plot` appends them" in result.stdout
    for log in (out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text()


def test_defect_8_a_links_memory_per_step_is_its_packed_records_only_and_long_runs_fit_the_report():
    """An agent grew by ~0.37 KB per step (a Python set of delivered sequences), and reports
    over 64 MiB were refused (link data lost from ~830 k steps on)."""
    import tracemalloc

    from sff.bus.messages import MAX_REPORT_BYTES, LinkReport
    from sff.bus.network import LinkReceiver
    from sff.scenarios.spec.loader import load_scenario
    from sff.scenarios.spec.model import build_link_model

    scenario = load_scenario("paper-delay", [])
    receiver = LinkReceiver(build_link_model(scenario, 2, 1), 0.01)
    for k in range(2000):  # warm up the arrays' growth
        receiver.receive(k, k, k * 0.01, (0.0, 0.0, 0.0), 1e-4)
        receiver.advance_to(k)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    steps = 20_000
    for k in range(2000, 2000 + steps):
        receiver.receive(k, k, k * 0.01, (0.0, 0.0, 0.0), 1e-4)
        receiver.advance_to(k)
    grown = sum(stat.size_diff for stat in tracemalloc.take_snapshot().compare_to(before, "filename"))
    tracemalloc.stop()
    assert grown / steps < 64, f"{grown / steps:.0f} bytes per step"  # 41 bytes of packed records, and slack
    assert LinkReport.size_limit(1_000_000, 2) > 82_000_000 > MAX_REPORT_BYTES  # a long run's report fits


def test_defect_5_two_sessions_answering_as_the_plant_are_refused_by_the_agent(tmp_path):
    """A foreign peer answering `scenario` could hand an agent its own scenario; an agent that
    hears two plants for its run now joins neither and says so."""
    first, second = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    plants = [subprocess.Popen([*SFF, "plant", "paper", "--run-id", "twin", "--listen", endpoint, "--out",
                                str(tmp_path / f"plant-{n}"), "--set", "sim.startup_timeout_s=30"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
              for n, endpoint in enumerate((first, second))]
    try:
        wait_for(lambda: all((tmp_path / f"plant-{n}" / "scenario.toml").exists() for n in (0, 1)), 60, "the plants")
        # a peer that reaches both (a client connects to one router only)
        agent = sff("agent", "--id", "1", "--run-id", "twin", "--connect", first, "--connect", second, "--mode", "peer",
                    "--startup-timeout-s", "20", timeout=60)
    finally:
        for plant in plants:
            os.killpg(plant.pid, signal.SIGKILL)
            plant.wait(timeout=10)
    assert agent.returncode == 2, agent.stderr
    assert "2 sessions answer as the plant of this run" in agent.stderr and "Traceback" not in agent.stderr


SENDER = foreign_peer_script("client", """
payload = bytes(100 * 2**20)
for _ in range(3):
    session.put(sys.argv[2], payload)
print("sent", flush=True)
time.sleep(30.0)  # stays connected, as the hostile peer did, while the plant is measured
session.close()
""")


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def test_defect_14_huge_payloads_on_a_live_key_are_dropped_before_they_cost_the_plant_memory(tmp_path):
    """Three 100 MB puts on a plant's control key grew its RSS by 100-290 MB, never released;
    the plant's session now takes in no message larger than its run's reports can be."""
    endpoint, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "plant"
    plant = subprocess.Popen([*SFF, "plant", "paper", "--run-id", "big", "--listen", endpoint, "--out", str(out),
                              "--set", "sim.startup_timeout_s=60"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
    try:
        wait_for(lambda: (out / "scenario.toml").exists(), 60, "the plant")
        time.sleep(2.0)  # past its start-up allocations
        before = _rss_mb(plant.pid)
        sender = subprocess.Popen([sys.executable, "-c", SENDER, endpoint, "sff/big/control/1"],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
        try:
            assert sender.stdout.readline().strip() == "sent"
            time.sleep(2.0)
            grown = _rss_mb(plant.pid) - before
        finally:
            os.killpg(sender.pid, signal.SIGKILL)
            sender.wait(timeout=10)
        assert plant.poll() is None  # still waiting for its agents, unharmed
    finally:
        os.killpg(plant.pid, signal.SIGKILL)
        plant.wait(timeout=10)
    assert grown < 40, f"the plant grew by {grown:.0f} MB"


def test_a_far_sequence_number_costs_a_set_entry_not_a_bitmap_of_its_size():
    """Sequences are the sender's (PROTOCOL.md: strictly increasing); one like a millisecond
    timestamp must not make the receiver allocate sequence / 8 bytes."""
    from sff.bus.network import LinkReceiver
    from sff.scenarios.spec.loader import load_scenario
    from sff.scenarios.spec.model import build_link_model

    receiver = LinkReceiver(build_link_model(load_scenario("paper", []), 2, 1), 0.01)
    far = 1_700_000_000_000
    for seq in (far, far + 1):
        receiver.receive(seq, 5, 0.05, (1.0, 2.0, 3.0), 1e-4)
    receiver.receive(far, 5, 0.05, (1.0, 2.0, 3.0), 1e-4)  # a duplicate of the first
    assert receiver.advance_to(5) == (1.0, 2.0, 3.0)
    assert len(receiver.delivered_seqs) == 0 and receiver.duplicates_discarded == 1


def test_a_resolved_scenario_too_large_for_the_agents_is_bad_input(tmp_path):
    from sff.scenarios.launch.launcher import SCENARIO_MAX_BYTES, claim_run_dir
    from sff.scenarios.spec.loader import ScenarioError

    with pytest.raises(ScenarioError, match="the agents take at most"):
        claim_run_dir(tmp_path / "run", "x" * (SCENARIO_MAX_BYTES + 1))
    assert not (tmp_path / "run").exists()
