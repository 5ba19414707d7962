"""sff's Python API: run, open_run, sweep; results as labeled xarray datasets; the docs example."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray

import sff
from sff.plant.results import DIGEST_DATASETS, digest_of

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "figure2.py"


def test_run_returns_a_run_whose_dataset_is_labeled_and_holds_the_digested_data(tmp_path):
    # Overrides as Python values (issue 17: a dict failed with "--set 'sim.duration_s': expected KEY=VALUE")
    run = sff.run("paper", {"sim.duration_s": 2, "follower.1.mass_kg": 1.0}, out=tmp_path / "run", figures=False)
    assert (run.status, run.exit_code, run.message) == ("completed", 0, "")
    assert run.scenario.sim.duration_s == 2.0
    ds = run.dataset
    assert dict(ds.sizes) == {"time": 200, "follower": 3, "axis": 3}
    assert ds.follower.values.tolist() == [1, 2, 3] and ds.axis.values.tolist() == ["x", "y", "z"]
    assert ds.q.dims == ("time", "follower", "axis") and ds.weights_norm.dims == ("time", "follower")
    assert ds.q.attrs["units"] == "m" and "relative position" in ds.q.attrs["long_name"]
    assert ds.time.attrs["standard_name"] == "time" and np.allclose(ds.time, np.arange(200) * 0.01)
    # the labels change nothing in the data: the digest of what xarray reads is the run's digest
    assert digest_of({name: ds[name].values for name in DIGEST_DATASETS if name in ds}) == run.summary["digest"]
    # and a plain xarray call, with no code of ours, opens the same file
    plain = xarray.open_dataset(run.run_dir / "results.h5", engine="h5netcdf")
    assert float(plain.q.sel(follower=2, axis="y")[0]) == float(ds.q.sel(follower=2, axis="y")[0])
    plain.close()
    paths = run.plot()
    assert {p.name for p in paths} >= {"position_error.png", "network.png"}
    run.close()


def test_open_run_reads_an_earlier_run_and_its_links(tmp_path):
    first = sff.run("paper-delay", ["sim.duration_s=1"], out=tmp_path / "delayed", figures=False)
    again = sff.open_run(first.run_dir)
    link = again.link(1, 2)
    assert set(link.dims) == {"message", "delivery"} and link.imposed_delay_s.attrs["units"] == "s"
    assert link.sizes["message"] == 100 and float(link.imposed_delay_s.max()) > 0.5  # the (51) delays
    assert again.dataset.sizes["time"] == 100
    again.close()
    with pytest.raises(sff.RunDataError, match="results.h5: no such file"):
        sff.open_run(tmp_path)


def test_sweep_returns_a_dataframe_with_a_row_per_point(tmp_path):
    table = sff.sweep("paper", {"controller.kappa1": [2.0, 10.0]}, {"sim.duration_s": 0.5}, out=tmp_path / "sweep",
                      figures=False)  # the heat maps: test_network.py::test_sweep_writes_a_table_and_heat_maps
    assert len(table) == 2 and list(table["controller.kappa1"]) == [2.0, 10.0]
    assert set(table["status"]) == {"completed"} and (table["steps_per_s"] > 0).all()


def test_bad_input_raises_scenario_error_naming_it(tmp_path):
    with pytest.raises(sff.ScenarioError, match="sim.dt_s"):
        sff.run("paper", {"sim.dt_s": -1.0}, out=tmp_path / "bad")
    with pytest.raises(sff.ScenarioError, match="sim.dt_s"):  # the --set texts are the second form
        sff.run("paper", ["sim.dt_s=-1"], out=tmp_path / "bad2")
    with pytest.raises(sff.ScenarioError, match="expected a mapping"):
        sff.run("paper", "sim.dt_s=-1", out=tmp_path / "bad3")
    with pytest.raises(sff.ScenarioError, match="at least one grid axis"):
        sff.sweep("paper", {})


def test_the_docs_example_reproduces_figure_2_from_python(tmp_path):
    out = tmp_path / "figure2"
    result = subprocess.run([sys.executable, str(EXAMPLE), "--duration-s", "10", "--out", str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert (out / "figure2.png").stat().st_size > 20_000
    settled = [line for line in result.stdout.splitlines() if line.startswith("follower") and "settled" in line]
    assert len(settled) == 3 and all(" at 8." in line for line in settled), result.stdout  # the paper: ~8.7 s
