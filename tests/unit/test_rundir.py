"""Issue 17: a damaged run directory gives one line naming the file and what is wrong
(RunDataError, an SffError), from the Python API as from `sff plot` and `sff compare`."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np
import pytest

import sff
from sff.plant.recorder import Recorder
from sff.scenarios.report.rundir import link_index, read_summary, results_file


@pytest.fixture
def run_dir(tmp_path):
    """A run directory with 600 recorded steps of 3 followers and no links."""
    recorder = Recorder(tmp_path / "results.h5", 3, {"follower_ids": np.array([1, 2, 3]), "dt_s": 0.01}, 250)
    for k in range(600):
        record = recorder.next_record()
        record[:] = 0.0
        record[0], record[1] = k, k * 0.01
        recorder.commit()
    recorder.close()
    (tmp_path / "summary.json").write_text(json.dumps({"status": "completed"}))
    return tmp_path


def test_a_truncated_results_file_names_where_it_was_cut(run_dir):
    size = os.path.getsize(run_dir / "results.h5")
    os.truncate(run_dir / "results.h5", size // 3)
    with pytest.raises(sff.RunDataError, match=rf"results.h5: cannot be read as HDF5 \(truncated at byte "
                                               rf"{size // 3:,} of [\d,]+\)"):
        sff.open_run(run_dir)
    with pytest.raises(sff.SffError):  # one type to catch, for every case
        results_file(run_dir)


def test_a_garbage_summary_and_a_missing_link_are_named(run_dir):
    assert read_summary(run_dir) == {"status": "completed"}
    (run_dir / "summary.json").write_text("{not json")
    with pytest.raises(sff.RunDataError, match="summary.json: not a run's summary"):
        assert sff.Run(run_dir).summary is None  # raises before
    (run_dir / "summary.json").write_text("[1, 2]")
    with pytest.raises(sff.RunDataError, match="a JSON list, not an object"):
        read_summary(run_dir)
    with pytest.raises(sff.RunDataError, match="no link 1 -> 2 recorded; links: none"):
        link_index(run_dir, 1, 2)
    with pytest.raises(sff.RunDataError, match="no links recorded; links: none"):
        assert sff.open_run(run_dir).links is None  # raises before
    with h5py.File(run_dir / "results.h5", "a") as f:
        f["links/from"], f["links/to"] = [1], [3]
    with pytest.raises(sff.RunDataError, match="links: 1-3"):
        sff.open_run(run_dir).link(1, 2)


def test_a_file_that_is_not_a_run_is_named(tmp_path):
    (tmp_path / "results.h5").write_bytes(b"garbage")
    with pytest.raises(sff.RunDataError, match=r"cannot be read as HDF5 \(7 bytes, damaged"):
        results_file(tmp_path)
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    os.replace(tmp_path / "other.h5", tmp_path / "results.h5")
    with pytest.raises(sff.RunDataError, match="not sff's results"):
        results_file(tmp_path)
    with pytest.raises(sff.RunDataError, match="no such file"):
        results_file(tmp_path / "nowhere")


def test_diverged_is_said_only_of_a_follower_that_ended_outside_the_tolerance_and_farther_than_it_began():
    """sff run cnn-helps said 'follower 1 diverged: |e_i1| grew from 0 m to 6.68e-06 m' beside
    'converged: yes'."""
    import numpy as np

    from sff.plant.results import divergence_warnings

    steps = np.linspace(0.0, 1.0, 5)
    q_des = np.zeros((5, 3, 3))
    q = np.zeros((5, 3, 3))
    q[:, 0, 0] = 6.68e-6 * steps  # from its desired motion to micrometres off: within 1 cm
    q[:, 1, 0] = 5.0 * steps  # from 0 to 5 m off: diverged
    q[:, 2, 0] = 10.0 - 9.0 * steps  # from 10 m to 1 m off: converging, if not yet in
    assert divergence_warnings({"q": q, "q_des": q_des}, [1, 2, 3], 0.01) == [
        "follower 2 diverged: |e_i1| grew from 0 m to 5 m"]


def test_a_runs_label_names_its_preset_its_law_and_what_it_sets_otherwise(tmp_path):
    """Every figure was titled "paper, nftsm-cnn" whatever the overrides (baseline, J2 + drag, eccentric)."""
    from sff.scenarios.report.rundir import run_label
    from sff.scenarios.spec.loader import dump_scenario, load_scenario

    plain, perturbed = tmp_path / "plain", tmp_path / "perturbed"
    for run_dir, overrides in ((plain, ["sim.duration_s=3"]),
                               (perturbed, ["plant.forces.drag=true", "follower.2.mass_kg=1.5", "controller.law=pd"])):
        run_dir.mkdir()
        (run_dir / "scenario.toml").write_text(dump_scenario(load_scenario("paper", overrides)))
    assert run_label(plain) == "paper, nftsm-cnn"  # its length is the time axis's to show
    label = run_label(perturbed)
    assert label.startswith("paper, pd, ") and "plant.forces.drag=true" in label and "follower.2.mass_kg=1.5" in label
    assert run_label(tmp_path) is None  # no scenario.toml: the figures fall back to the results' scenario name
    other_size = tmp_path / "ring"
    other_size.mkdir()
    (other_size / "scenario.toml").write_text(dump_scenario(load_scenario("ring100", ["formation.followers=12"])))
    assert run_label(other_size) == "ring100, nftsm-cnn, 12 followers"  # not the thousands of keys a formation makes
    labelled = tmp_path / "labelled"
    labelled.mkdir()
    text = 'J2 + drag, 1e3 "as flown"'  # sff run --label: any text, a number-like one too, stays the run's name
    (labelled / "scenario.toml").write_text(dump_scenario(load_scenario("paper", ["plant.forces.drag=true",
                                                                                  f"label={json.dumps(text)}"])))
    assert run_label(labelled) == text


def test_compare_refuses_a_run_given_twice(tmp_path, capsys):
    """`sff compare runs/paper-* runs/paper-delay-*`: the first glob matches the delay run too, which was drawn twice."""
    from sff.scenarios.cli import main

    run = tmp_path / "paper-delay-1"
    run.mkdir()
    assert main(["compare", str(tmp_path / "paper-delay-1"), str(run / ".." / "paper-delay-1")]) == 2
    assert "is given twice" in capsys.readouterr().err


def test_the_figures_mark_each_fault_and_each_unexplained_absence_on_the_time_axes():
    from sff.scenarios.report.figures import event_marks

    events = [{"event": "fault", "kind": "kill", "phase": "start", "follower": 2, "sim_time_s": 4.0},
              {"event": "gone", "cause": "fault", "follower": 2, "sim_time_s": 4.0},  # the kill's own: its mark says it
              {"event": "fault", "kind": "restart", "phase": "start", "follower": 2, "sim_time_s": 6.0},
              {"event": "back", "follower": 2, "sim_time_s": 6.0},
              {"event": "fault", "kind": "freeze", "phase": "end", "follower": 3, "sim_time_s": 9.0},
              {"event": "gone", "cause": "silent", "follower": 1, "sim_time_s": 11.0},
              {"event": "slow_step", "sim_time_s": 12.0}]
    assert event_marks({"events": events}) == [(4.0, "kill 2", 2), (6.0, "restart 2", 2), (6.0, "2 back", 2),
                                               (9.0, "thaw 3", 3), (11.0, "1 gone (silent)", 1)]
