"""Hostile input on a live run's keys, and two runs side by side: nothing changes the result."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from sff.bus.auth import ENV, RunKey
from sff.plant.results import digest_of
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import SFF, LiveRun, assert_all_gone, steps_written, wait_for

FUZZER = Path(__file__).resolve().parents[1] / "fuzz_bus.py"
DURATION = ["--set", "sim.duration_s=40"]


def test_ten_thousand_hostile_payloads_change_nothing_and_are_counted(tmp_path, monkeypatch):
    # The run and the fuzzer share a key: half of the garbage is signed (an insider's, which must
    # get through the decoders and sender checks unharmed), half is not (an outsider's).
    monkeypatch.setenv(ENV, RunKey.generate().environment()[ENV])
    out = tmp_path / "fuzzed"
    with LiveRun(out, *DURATION) as run:
        run.wait_until_stepping()
        # Every sender has been heard once: before that a key holder's forged first message could
        # claim a sender's identity (an outsider cannot: tests/faults/test_forgery.py).
        wait_for(lambda: steps_written(out) >= 250, 60, "a first block of results")
        fuzz = subprocess.run([sys.executable, str(FUZZER), str(out), "10000", "7"], capture_output=True, text=True,
                              timeout=180)
        assert fuzz.returncode == 0, fuzz.stderr
        sent = json.loads(fuzz.stdout.strip().splitlines()[-1])
        assert sum(sent.values()) == 10000
        code, _, stderr = run.communicate(timeout_s=240)
        assert code == 0, stderr
        pids = run.pids()
    assert_all_gone(pids)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    clean = simulate(load_scenario("paper", ["sim.duration_s=40"]))
    assert summary["digest"] == digest_of(clean)
    rejected_by_agents = sum(f["messages_rejected"] for f in summary["followers"])
    rejected_by_plant = summary["plant_messages_rejected"]
    assert rejected_by_plant >= 0.9 * sent["control"] * 3 / 4  # keys control/1..3 of the 4 the fuzzer uses
    # state/1..3 (3 of 5 keys); sliding/1..3 (3 of 4 keys, each heard by the two neighbours); stop (all three)
    assert rejected_by_agents >= 0.9 * (sent["state"] * 3 / 5 + sent["sliding"] * 3 / 4 * 2 + 3 * sent["stop"])


def test_two_concurrent_runs_do_not_see_each_other(tmp_path):
    runs = [subprocess.Popen([*SFF, "run", "--out", str(tmp_path / name), "--quiet", "--no-figures",
                              "--set", "sim.duration_s=10"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for name in ("a", "b")]
    try:
        for p in runs:
            _, err = p.communicate(timeout=240)
            assert p.returncode == 0, err
    finally:
        for p in runs:
            if p.poll() is None:
                p.kill()
    solo = digest_of(simulate(load_scenario("paper", ["sim.duration_s=10"])))
    for name in ("a", "b"):
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["digest"] == solo
        assert summary["plant_messages_rejected"] == 0
        assert all(f["messages_rejected"] == 0 for f in summary["followers"])
    tables = [json.loads((tmp_path / n / "processes.json").read_text()) for n in ("a", "b")]
    assert tables[0]["run_id"] != tables[1]["run_id"] and tables[0]["endpoint"] != tables[1]["endpoint"]
