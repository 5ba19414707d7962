"""Issue 16: a result is the clean lockstep result or says loudly why not. Each case below once
ended "completed", exit 0, with another digest; each now gives the clean digest and exit 0, or
exit 1 with the cause named. The strangers here are plain Zenoh peers without the run's key
(tests/stranger.py)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sff.bus.auth import RunKey
from sff.plant.results import digest_of
from sff.scenarios.launch.launcher import free_port
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import SFF, LiveRun, pause, process_table, stop_children, summary_of, wait_for

STRANGER = Path(__file__).resolve().parents[1] / "stranger.py"


def clean_digest(*overrides: str, scenario: str = "paper") -> str:
    return digest_of(simulate(load_scenario(scenario, list(overrides))))


def stranger(*args: str, client: bool = False) -> subprocess.Popen:
    env = {**os.environ, "STRANGER_MODE": "client" if client else "peer"}
    return subprocess.Popen([sys.executable, str(STRANGER), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env=env)


def report(process: subprocess.Popen, timeout_s: float = 60) -> dict:
    out, err = process.communicate(timeout=timeout_s)
    assert process.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def endpoints(run_dir: Path) -> list[str]:
    """The plant's endpoint and every agent process's (a stranger must reach them all)."""
    table = process_table(run_dir)
    return [table["endpoint"], *table.get("endpoints", {}).values()]


def start(args: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=open(log, "w"), start_new_session=True,
                            env={**os.environ, **(env or {})})


class HandRun:
    """``sff plant`` and three ``sff agent``s (clients of the plant) started by hand, as on several
    machines; every process ends with the test."""

    def __init__(self, tmp_path: Path, name: str, run_id: str, sets: list[str], key_file: Path | None = None,
                 endpoint: str | None = None) -> None:
        self.tmp, self.name, self.run_id = tmp_path, name, run_id
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.out = tmp_path / name
        self.key = ["--run-key-file", str(key_file)] if key_file else []
        self.sets = [a for s in sets for a in ("--set", s)]
        self.children: list[subprocess.Popen] = []

    def plant(self) -> subprocess.Popen:
        plant = start([*SFF, "plant", "paper", "--run-id", self.run_id, "--listen", self.endpoint, "--out",
                       str(self.out), *self.sets, *self.key], self.tmp / f"{self.name}-plant.log")
        self.children.append(plant)
        return plant

    def agents(self, ids=(1, 2, 3)) -> list[subprocess.Popen]:
        agents = [start([*SFF, "agent", "--id", str(fid), "--run-id", self.run_id, "--mode", "client", "--connect",
                         self.endpoint, *self.key], self.tmp / f"{self.name}-agent-{fid}.log") for fid in ids]
        self.children += agents
        return agents

    def plant_log(self) -> str:
        return (self.tmp / f"{self.name}-plant.log").read_text()[-3000:]

    def close(self) -> None:
        stop_children(self.children)


def test_a_strangers_tokens_a_sigstop_and_tcp_resets_change_nothing(tmp_path):
    """Case 1: a token on sff/*/alive/agent/02 made follower 2 gone at step 50 and never back (zero
    thrust on 1,138 of 3,000 steps, settle 16.2 s instead of 8.7 s, "converged: yes"). Case 2:
    SIGSTOP of agent 2 for 1.5 s made it gone for 300 steps at zero thrust; one `ss -K` of its link
    to the plant changed the digest; repeated resets stalled a step for 10 s and failed the run
    blaming another follower. All ended exit 0. Now: one paced run through all of it, the clean
    digest, the pauses recorded, the stranger's tokens counted."""
    out = tmp_path / "perturbed"
    sets = ["sim.duration_s=28", "sim.real_time_factor=4"]  # 7 s of wall time
    resets = 0
    can_reset = shutil.which("ss") is not None and os.geteuid() == 0
    with LiveRun(out, *[a for s in sets for a in ("--set", s)]) as run:
        run.wait_until_stepping()
        tokens = stranger("tokens", process_table(out)["run_id"], "2.5", *endpoints(out))
        time.sleep(0.5)
        pause(run.pids()["agent-2"], 1.5)  # while the stranger plays with tokens
        declared = report(tokens)["declared"]
        if can_reset:
            plant_port = int(process_table(out)["endpoint"].rsplit(":", 1)[1])
            agent = run.pids()["agent-2"]
            for _ in range(3):
                port = wait_for(lambda: connection_port(agent, plant_port), 10, "agent 2's (re)opened link to the plant")
                resets += reset(port, plant_port)
                time.sleep(0.6)
        code, _, stderr = run.communicate(timeout_s=120)
    summary = summary_of(out)
    assert code == 0 and summary["status"] == "completed", stderr
    assert summary["digest"] == clean_digest(*sets)
    assert not [e for e in summary["events"] if e["event"] == "gone"] and summary["absence"] == {}
    assert declared > 100 and summary["rejected_by_kind"]["liveliness"] >= 10
    waits = [e for e in summary["events"] if e["event"] == "slow_step"]
    assert any(2 in e["waited_for"] and e["waited_s"] > 1.2 for e in waits), waits  # the pause, recorded
    if not can_reset:
        pytest.skip("the run passed; the TCP resets need root and iproute2's ss")
    if resets == 0:
        pytest.skip("the run passed; ss -K could not destroy a connection (a kernel without CONFIG_INET_DIAG_DESTROY)")
    assert resets == 3


@pytest.mark.parametrize("keyed", [False, True], ids=["unkeyed", "keyed"])
def test_a_strangers_answers_to_the_scenario_query_do_not_keep_agents_out(tmp_path, keyed):
    """Medium: a foreign reply to the scenario query without a protocol attachment made every agent
    exit 2 (the version check ran before the signature check), and a foreign token for agent/2
    declared before agent 2 started kept it out ("already live"). Now a keyed agent reads nothing
    of an answer before its MAC, an unsigned refusal is believed only if no valid answer comes, and
    a token is only a hint."""
    key_file = None
    if keyed:
        key_file = tmp_path / "run.key"
        RunKey.generate().write(key_file)
    run = HandRun(tmp_path, "answers", "answered", ["sim.duration_s=2"], key_file)
    try:
        run.plant()
        answering = stranger("answer", "sff/answered/scenario", "30", run.endpoint, client=True)
        holder = stranger("hold-token", "sff/answered/alive/agent/2", "30", run.endpoint)
        run.children += [answering, holder]
        assert answering.stdout.readline().strip() == "answering" and holder.stdout.readline().strip() == "holding"
        agents = run.agents()
        assert wait_for(lambda: run.children[0].poll() is not None, 120, "the plant") and run.children[0].returncode \
            == 0, run.plant_log()
        assert [a.wait(timeout=30) for a in agents] == [0, 0, 0]
    finally:
        run.close()
    assert summary_of(run.out)["digest"] == clean_digest("sim.duration_s=2")


def connection_port(pid: int, remote_port: int) -> int | None:
    """The local port of process pid's TCP connection to 127.0.0.1:remote_port (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        target = os.readlink(f"/proc/{pid}/fd/{fd}") if os.path.exists(f"/proc/{pid}/fd/{fd}") else ""
        match = re.fullmatch(r"socket:\[(\d+)\]", target)
        if match:
            inodes.add(match[1])
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local, remote, inode = fields[1], fields[2], fields[9]
        if inode in inodes and int(remote.split(":")[1], 16) == remote_port:
            return int(local.split(":")[1], 16)
    return None


def reset(local_port: int, remote_port: int) -> bool:
    """Destroy that TCP connection (ss -K: needs root and a kernel with CONFIG_INET_DIAG_DESTROY)."""
    result = subprocess.run(["ss", "-K", "-t", "src", f"127.0.0.1:{local_port}", "dst", f"127.0.0.1:{remote_port}"],
                            capture_output=True, text=True)
    return result.returncode == 0 and f":{local_port}" in result.stdout


def test_a_hand_started_plant_marks_an_unscheduled_absence_degraded_naming_it(tmp_path):
    """Case 2: a plant started by hand never marked a run degraded (a secured run lost all three
    followers for 130 steps and ended "completed", exit 0). The plant decides, whoever started it."""
    run = HandRun(tmp_path, "alone", "by-hand", ["sim.duration_s=20", "sim.real_time_factor=4"])
    try:
        plant = run.plant()
        agents = run.agents()
        wait_for(lambda: (run.out / "results.h5").exists(), 60, "step 0")
        time.sleep(1.5)
        agents[2].send_signal(signal.SIGKILL)
        assert wait_for(lambda: plant.poll() is not None, 120, "the plant") and plant.returncode == 1, run.plant_log()
    finally:
        run.close()
    summary = summary_of(run.out)
    assert summary["status"] == "degraded" and "follower 3:" in summary["error"] and "left" in summary["error"]
    assert summary["absence"]["3"]["unexplained_steps"] > 0 and set(summary["absence"]) == {"3"}


def test_a_stop_states_and_checkpoints_of_an_earlier_run_with_the_same_id_and_key_are_refused(tmp_path):
    """Case 3: a signed Stop recorded from an earlier run with the same run id and key file stopped
    every agent of a later run at step 600; the plant flew on with nobody, "completed", exit 0."""
    key_file = tmp_path / "run.key"
    RunKey.generate().write(key_file)
    sets = ["sim.duration_s=8", "sim.real_time_factor=5"]
    recording = tmp_path / "earlier.json"
    earlier = HandRun(tmp_path, "earlier", "demo", sets, key_file)
    try:
        plant = earlier.plant()
        recorder = stranger("record", str(recording), "5", "sff/demo/stop,sff/demo/state/*,sff/demo/checkpoint/*",
                            earlier.endpoint, client=True)
        assert recorder.stdout.readline().strip() == "recording"
        earlier.agents()
        assert wait_for(lambda: plant.poll() is not None, 120, "the earlier run") and plant.returncode == 0
        recorded = report(recorder)
    finally:
        earlier.close()
    assert "sff/demo/stop" in recorded["keys"] and recorded["recorded"] > 100
    later = HandRun(tmp_path, "later", "demo", sets, key_file, endpoint=earlier.endpoint)
    try:
        plant = later.plant()
        agents = later.agents()
        wait_for(lambda: (later.out / "results.h5").exists(), 60, "the later run's step 0")
        replayed = report(stranger("replay", str(recording), "1.0", later.endpoint, client=True))
        assert wait_for(lambda: plant.poll() is not None, 120, "the later run") and plant.returncode == 0, \
            later.plant_log()
        assert [a.wait(timeout=30) for a in agents] == [0, 0, 0]
    finally:
        later.close()
    summary = summary_of(later.out)
    assert summary["status"] == "completed" and summary["digest"] == clean_digest(*sets)
    assert replayed["replayed"] > 100
    rejected_by_agents = sum(f["messages_rejected"] for f in summary["followers"])
    assert rejected_by_agents > 0 and summary["rejected_by_kind"].get("checkpoint", 0) > 0


def test_a_replayed_old_checkpoint_is_not_handed_to_a_restarted_follower(tmp_path):
    """Case 4: a checkpoint of step 1, captured and replayed after a kill, was what the restarted
    follower restored ("restore W from the checkpoint of step 1"; step 301 without it)."""
    out = tmp_path / "learning"
    recording = tmp_path / "checkpoints.json"
    args = ["paper-learning", "--set", "sim.duration_s=8", "--set", "sim.real_time_factor=2",
            "--fault", "kill:2@4", "--fault", "restart:2@5"]  # the kill 2 s after step 0, the restart 0.5 s later
    with LiveRun(out, *args) as run:
        run.wait_until_stepping()
        recorded = report(stranger("record", str(recording), "1.5", "sff/*/checkpoint/2", *endpoints(out)))
        wait_for(lambda: "'kind': 'kill'" in (out / "logs" / "plant.log").read_text(), 30, "the kill")
        replayed = report(stranger("replay", str(recording), "1.5", *endpoints(out)))
        code, _, stderr = run.communicate(timeout_s=120)
    assert recorded["recorded"] >= 2 and replayed["replayed"] > 10
    summary = summary_of(out)
    assert code == 0, stderr
    restored = re.search(r"restored W from the checkpoint of step (\d+)",
                         (out / "logs" / "agent-2.restart-1.log").read_text())
    assert restored and int(restored[1]) >= 301, restored
    assert summary["rejected_by_kind"]["checkpoint"] > 0  # the old ones, refused: checkpoints only move forward


def test_replayed_batches_of_states_and_controls_change_nothing(tmp_path):
    """Issue 19: a process of several followers takes its States and sends its Controls in one
    Batch per step, on keys named by its session. Recorded and put again by a stranger into the
    same run - their MACs still valid - they come from the stranger's session, not the plant's or
    the process's: refused, counted, and the result is the clean one."""
    out = tmp_path / "batched"
    sets = ["sim.duration_s=6", "sim.real_time_factor=2"]
    with LiveRun(out, "ring10", "--followers-per-process", "5", *[a for kv in sets for a in ("--set", kv)]) as run:
        run.wait_until_stepping()
        recorded = report(stranger("record", str(tmp_path / "batches.json"), "1.0", "sff/*/states/*,sff/*/controls/*",
                                   *endpoints(out)))
        replayed = report(stranger("replay", str(tmp_path / "batches.json"), "1.0", *endpoints(out)))
        code, _, stderr = run.communicate(timeout_s=120)
    assert code == 0, stderr
    assert {k.split("/")[2] for k in recorded["keys"]} == {"states", "controls"} and replayed["replayed"] > 50
    summary = summary_of(out)
    assert summary["status"] == "completed" and summary["digest"] == clean_digest(*sets, scenario="ring10")
    assert summary["rejected_by_kind"].get("batch", 0) > 0  # the Controls, at the plant
    assert sum(f["messages_rejected"] for f in summary["followers"]) > 0  # the States, at the agents


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def test_a_flood_of_large_forged_puts_costs_the_plant_no_memory(tmp_path):
    """Medium: 15 MiB puts with a fake signature on control/1 at 40 per second took the plant from
    201 MB to 2.1 GB in 8 s (an unbounded queue of samples): now dropped before they are copied."""
    out = tmp_path / "flood"
    sets = ["sim.duration_s=10", "sim.real_time_factor=3"]
    with LiveRun(out, *[a for s in sets for a in ("--set", s)]) as run:
        run.wait_until_stepping()
        plant = run.pids()["plant"]
        time.sleep(0.3)
        before = rss_mb(plant)
        flooder = stranger("flood", f"sff/{process_table(out)['run_id']}/control/1", "15", "40", "2", *endpoints(out))
        peak = before
        while flooder.poll() is None:
            peak = max(peak, rss_mb(plant))
            time.sleep(0.1)
        flooded = report(flooder)
        code, _, stderr = run.communicate(timeout_s=180)
    summary = summary_of(out)
    assert code == 0 and summary["digest"] == clean_digest(*sets), stderr
    assert flooded["flooded"] >= 40  # of 80 asked for: 600 MiB or more of forged puts (a busy machine sends fewer)
    assert peak - before < 50, (before, peak)
    assert summary["rejected_by_kind"]["control"] >= 0.9 * flooded["flooded"]


def test_the_paper_example_next_to_eight_busy_processes_gives_the_clean_result(tmp_path):
    """Load changed results (ring10 failed, ring30 and the paper example degraded at load 7-15):
    eight CPU-bound processes beside the stepping run on two cores (start-up under load is
    sff bench --trust's ring30 case)."""
    out = tmp_path / "loaded"
    busy = []
    try:
        with LiveRun(out, "--set", "sim.duration_s=4") as run:
            run.wait_until_stepping()
            busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
                    for _ in range(8)]
            code, _, stderr = run.communicate(timeout_s=300)
    finally:
        stop_children(busy)
    summary = summary_of(out)
    assert code == 0 and summary["status"] == "completed", stderr
    assert summary["digest"] == clean_digest("sim.duration_s=4")
