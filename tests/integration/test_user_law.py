"""A user's law in its own file (docs/examples/hcw_pd.py) flies one follower of a real swarm."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import h5py
import numpy as np

from sff.plant.desired import DesiredMotion
from tests.helpers import SFF

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"


def test_a_users_law_from_a_file_flies_one_follower_beside_the_papers_law(tmp_path):
    env = {**os.environ, "PYTHONPATH": f"{EXAMPLES}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = tmp_path / "run"
    result = subprocess.run([*SFF, "run", "paper", "--out", str(out), "--quiet", "--no-figures",
                             "--set", "sim.duration_s=2", "--set", 'follower.1.law="hcw_pd:HcwPdLaw"',
                             "--set", "follower.1.options={kp_per_s2 = 0.3, kd_per_s = 0.8, kc = 0.5}"],
                            capture_output=True, text=True, timeout=240, env=env)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["steps"] == 200
    with h5py.File(out / "results.h5") as f:
        t, q, v, s, u_cmd, weights = (f[k][()] for k in ("t", "q", "v", "s", "u_cmd", "weights_norm"))
    # follower 1 flew the example's formula, from its state and its neighbours' s_j of the same step
    n = np.sqrt(3.986004418e14 / 6728e3**3)
    desired = DesiredMotion.from_spec({"kind": "pco", "rho_m": 100.0, "phase_deg": 0.0})
    for k in (0, 57, 199):
        ref = np.array(desired.motion(t[k], n))
        e1, e2 = q[k, 0] - ref[:3], v[k, 0] - ref[3:6]
        x, y, z = q[k, 0]
        vx, vy, vz = v[k, 0]
        model = np.array([2 * n * vy, -2 * n * vx + 3 * n * n * y, -n * n * z])
        consensus = 1.1 * (s[k, 0] - s[k, 1]) + 1.1 * (s[k, 0] - s[k, 2])  # the paper's graph (50), a_ij = 1.1
        expected = 1.0 * (ref[6:9] - model - 0.3 * e1 - 0.8 * e2 - 0.5 * consensus)
        assert np.allclose(u_cmd[k, 0], expected, rtol=1e-9, atol=1e-12)
    assert not weights[:, 0].any() and weights[-1, 1:].min() > 0  # followers 2 and 3 flew nftsm-cnn, and learnt


def test_a_user_law_that_does_not_import_is_refused_before_anything_starts(tmp_path):
    result = subprocess.run([*SFF, "run", "paper", "--out", str(tmp_path / "run"), "--quiet",
                             "--set", 'controller.law="no_such_package.laws:Mine"'],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "cannot import no_such_package.laws" in result.stderr and "PYTHONPATH" in result.stderr
    assert not (tmp_path / "run" / "results.h5").exists()


RAISING_LAW = '''
from hcw_pd import HcwPdLaw


class FailsAtStep50(HcwPdLaw):
    """The example's law, with a bug that shows at its 51st step (t = 0.5 s)."""

    calls = 0

    def finish(self, neighbour_sliding, neighbour_weights):
        self.calls += 1
        if self.calls > 50:
            return neighbour_sliding[5]  # an IndexError, as a user's bug would be
        return super().finish(neighbour_sliding, neighbour_weights)
'''


def test_a_user_law_that_raises_stops_the_run_at_once_naming_the_follower_and_the_step(tmp_path):
    """It flew the whole run with that follower at zero thrust, then 'degraded', the traceback twice."""
    (tmp_path / "failing_law.py").write_text(RAISING_LAW)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(EXAMPLES), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "run"
    result = subprocess.run([*SFF, "run", "paper", "--out", str(out), "--quiet", "--no-figures",
                             "--set", "sim.duration_s=60", "--set", 'follower.2.law="failing_law:FailsAtStep50"'],
                            capture_output=True, text=True, timeout=240, env=env)
    assert result.returncode == 1, result.stderr
    assert "follower 2: its law (FailsAtStep50) raised in finish at step 50: IndexError" in result.stderr
    assert result.stderr.count("Traceback (most recent call last)") == 1 and "failing_law.py" in result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "IndexError" in summary["error"]
    assert 50 <= summary["steps"] < 1000  # stopped at once, not after 6,000 steps at zero thrust
