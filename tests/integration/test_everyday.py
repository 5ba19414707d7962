"""Issue 17: everyday use without surprises - each case a user met in the first week."""

from __future__ import annotations

import subprocess

import pytest

from scenarios.launcher import CLAIM_FILE, claim_run_dir
from scenarios.loader import ScenarioError
from tests.helpers import SFF, summary_of


def test_a_run_directory_is_claimed_once(tmp_path):
    claim_run_dir(tmp_path / "run", "name = 'x'\n")
    assert (tmp_path / "run" / CLAIM_FILE).read_text().strip().isdigit()
    with pytest.raises(ScenarioError, match="already holds a run"):
        claim_run_dir(tmp_path / "run", "name = 'x'\n")


def test_two_runs_into_one_out_at_once_one_gets_it_and_the_other_exits_2_naming_it(tmp_path):
    """Both claimed it (check, then mkdir(exist_ok=True)): one plant died with a BlockingIOError
    traceback, the logs interleaved, the last summary.json won."""
    out = tmp_path / "shared"
    runs = [subprocess.Popen([*SFF, "run", "--out", str(out), "--quiet", "--no-figures", "--set", "sim.duration_s=1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    finished = [(*p.communicate(timeout=120), p.returncode) for p in runs]
    assert sorted(code for _, _, code in finished) == [0, 2], finished
    (_, refused, _), = [f for f in finished if f[2] == 2]
    assert "already holds a run (or another run is starting there)" in refused and str(out) in refused
    errors = [line for line in refused.splitlines() if line.strip() and not line.startswith("sff: warning")]
    assert "Traceback" not in refused and len(errors) == 1, refused
    assert summary_of(out)["status"] == "completed" and len(list((out / "logs").glob("plant*.log"))) == 1
