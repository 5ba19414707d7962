"""Issue 10, defects 4 and 5: a foreign peer on a run's endpoints, without the run key, that copies
the run's HLC timestamp ids, replays its samples and answers its queries changes nothing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from sff.bus.auth import RunKey
from sff.plant.results import digest_of
from sff.scenarios.launch.launcher import free_port
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import (
    SFF,
    LiveRun,
    assert_all_gone,
    foreign_peer_script,
    sff,
    steps_written,
    stop_children,
    summary_of,
    wait_for,
)

FORGER = Path(__file__).resolve().parents[1] / "forge_bus.py"


def forge(run_dir: Path, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(FORGER), str(run_dir), str(seconds)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def forger_report(forger: subprocess.Popen) -> dict:
    out, err = forger.communicate(timeout=180)
    assert forger.returncode == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    assert report["copied_ids"], report  # it had the plant's and follower 1's timestamp ids to copy
    return report


def forged_run(out: Path, forge_s: float, *args: str) -> dict:
    """`sff run` with the forger at work for forge_s from its first steps; the forger's report."""
    with LiveRun(out, *args) as run:
        run.wait_until_stepping()
        wait_for(lambda: steps_written(out) >= 1, 60, "a first block of results")
        forger = forge(out, forge_s)
        try:
            code, _, stderr = run.communicate(timeout_s=300)
            report = forger_report(forger)
        finally:
            stop_children([forger])
        pids = run.pids()
    assert_all_gone(pids)
    assert code == 0, stderr
    return report


def test_forged_messages_under_copied_ids_and_replays_change_nothing_and_are_counted(tmp_path):
    out = tmp_path / "forged"
    report = forged_run(out, 3.0, "--set", "sim.duration_s=30")
    sent = report["sent"]
    assert min(sent[kind] for kind in ("control", "state", "sliding", "replay")) >= 20, sent
    summary = summary_of(out)
    assert summary["status"] == "completed" and summary["converged"]
    assert summary["digest"] == digest_of(simulate(load_scenario("paper", ["sim.duration_s=30"])))
    # Unkeyed (before the run key) the same forger left the followers 15-19 m off with exit 0
    # and replaced every link record: here each forgery is refused and counted.
    rejected = summary["rejected_by_kind"]
    # a forged answer to each report query: 3 followers x (the request at step 2000 and the one at the end;
    # the end's is read only until the follower's own answer, so a forgery that came after it is not counted)
    assert rejected["control"] >= sent["control"] / 2 and 3 <= rejected["link_report"] <= 3 * 2, rejected
    assert sum(f["messages_rejected"] for f in summary["followers"]) >= sent["sliding"], summary["followers"]
    assert len(summary["links"]) == 6  # the real link records, not the forged empty ones


def test_a_foreign_fault_query_and_forged_checkpoints_are_not_taken(tmp_path):
    """Asked by a foreign peer at the start, the launcher used to kill follower 2 at once; a
    restarted follower must take its weights from the plant, not from whoever answers first."""
    out = tmp_path / "faults"
    report = forged_run(out, 1.0, "--set", "sim.duration_s=40", "--fault", "kill:2@6", "--fault", "restart:2@7")
    assert report["fault_replies"] == 0
    summary = summary_of(out)
    kill, restart = summary["faults"]
    assert kill["step"] == 600 and kill["detected_at_step"] == 600, kill  # when scheduled, not when asked
    assert restart["rejoined_at_step"] is not None, restart
    log = (out / "logs" / "agent-2.restart-1.log").read_text()
    restored = [line for line in log.splitlines() if "restored W from the checkpoint of step" in line]
    assert restored and int(restored[0].rsplit(" ", 1)[-1]) >= 500, log  # the plant's, not the forger's step 0
    assert all(f["final_position_error_m"] < 0.01 for f in summary["followers"])


IMPOSTOR = foreign_peer_script("peer", """
text = open(sys.argv[3]).read()
queryable = session.declare_queryable(sys.argv[2], lambda q: q.reply(sys.argv[2], text, attachment=b"sff-protocol=1"))
print("answering", flush=True)
time.sleep(120)
""")


def test_standalone_processes_share_a_key_file_and_ignore_a_foreign_scenario(tmp_path):
    key_file = tmp_path / "run.key"
    RunKey.generate().write(key_file)
    assert key_file.stat().st_mode & 0o777 == 0o600
    endpoint, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "plant"
    other = tmp_path / "other.toml"
    other.write_text((Path(__file__).resolve().parents[2] / "scenarios" / "spec" / "presets" / "paper.toml").read_text()
                     .replace("duration_s = 60.0", "duration_s = 1.0"))
    plant = subprocess.Popen([*SFF, "plant", "paper", "--run-id", "keyed", "--listen", endpoint, "--out", str(out),
                              "--run-key-file", str(key_file), "--set", "sim.duration_s=3"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    impostor = subprocess.Popen([sys.executable, "-c", IMPOSTOR, endpoint, "sff/keyed/scenario", str(other)],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    children = [plant, impostor]
    try:
        assert impostor.stdout.readline().strip() == "answering"
        unkeyed = sff("agent", "--id", "1", "--run-id", "keyed", "--connect", endpoint, "--startup-timeout-s", "20",
                      timeout=60)
        assert unkeyed.returncode == 2 and "give it the plant's --run-key-file" in unkeyed.stderr, unkeyed.stderr
        agents = [subprocess.Popen([*SFF, "agent", "--id", str(i), "--run-id", "keyed", "--connect", endpoint,
                                    "--mode", "client", "--run-key-file", str(key_file)], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.PIPE, text=True, start_new_session=True) for i in (1, 2, 3)]
        children += agents
        for agent in agents:
            _, err = agent.communicate(timeout=120)
            assert agent.returncode == 0, err
        plant.communicate(timeout=60)
        assert plant.returncode == 0
    finally:
        stop_children(children)
    summary = summary_of(out)
    assert summary["steps"] == 300 and summary["rejected_by_kind"] == {}
    assert summary["digest"] == digest_of(simulate(load_scenario("paper", ["sim.duration_s=3"])))
    bad = sff("agent", "--id", "1", "--run-id", "keyed", "--connect", endpoint, "--run-key-file",
              str(tmp_path / "missing.key"), timeout=60)
    assert bad.returncode == 2 and "--run-key-file" in bad.stderr and "missing.key" in bad.stderr
