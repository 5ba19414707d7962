"""The sweep's figures on small synthetic rows and results.h5 files: heat-map labels readable on
every cell, the statistics' never-settled runs counted and their linear quantities on linear
axes, and the position error's median and 5-95 % band over the samples of each grid point."""

from __future__ import annotations

import csv
import json

import h5py
import numpy as np
import pytest
from matplotlib import colormaps

from sff.scenarios.launch.sweep import run_statistics
from sff.scenarios.report.figures import describe
from sff.scenarios.report.sweep_figures import band_of, error_bands, error_bands_figure, heat_map_figure, text_colour_on


def test_label_colour_follows_the_cells_luminance():
    viridis = colormaps["viridis"]
    assert text_colour_on(viridis(1.0)) == "black"  # yellow: white text was unreadable there
    assert text_colour_on(viridis(0.0)) == "white"  # dark purple
    assert text_colour_on((1.0, 1.0, 1.0, 1.0)) == "black" and text_colour_on((0.0, 0.0, 0.0, 1.0)) == "white"


def test_heat_map_cells_carry_their_values_in_a_readable_colour_and_say_never_where_unsettled():
    rows = [dict(a=a, b=b, status="completed", settle_time_s=t, final_position_error_m=e)
            for (a, b), t, e in zip([("1", "x"), ("2", "x"), ("1", "y"), ("2", "y")], (8.0, 9.0, 30.0, ""),
                                    (1e-9, 1e-6, 1e-3, 2.0))]
    settle = heat_map_figure(rows, ["a", "b"], "settle_time_s", "settle", log=False)
    texts = {t.get_text(): t.get_color() for t in settle.axes[0].texts}
    assert texts == {"8": "white", "9": "white", "30": "black", "never": "0.3"}  # 30 s: the brightest cell
    error = heat_map_figure(rows, ["a", "b"], "final_position_error_m", "error", log=True)
    texts = {t.get_text(): t.get_color() for t in error.axes[0].texts}
    assert texts["2"] == "black" and texts["1e-09"] == "white"  # the value written, its log10 the colour


def synthetic_rows() -> list[dict]:
    rows = [dict(law="a", sample=str(n), status="completed", settle_time_s=t, final_position_error_m=e, delta_v_m_s=dv)
            for n, (t, e, dv) in enumerate(((8.0, 1e-9, 10.0), (10.0, 3e-6, 14.0), ("", 2e-2, 12.0)))]
    rows += [dict(law="b", sample=str(n), status="completed", settle_time_s="", final_position_error_m=e, delta_v_m_s=9.0)
             for n, e in enumerate((0.5, 0.6))]
    rows.append(dict(law="b", sample="2", status="failed (exit 1)", settle_time_s="", final_position_error_m="",
                     delta_v_m_s=""))
    return rows


def write_results(path, time_s, worst_m, tolerance_m=0.01) -> None:
    """A run of two followers whose larger position error is worst_m (the other half of it)."""
    steps = len(time_s)
    q_des = np.zeros((steps, 2, 3))
    q = q_des.copy()
    q[:, 0, 0], q[:, 1, 1] = worst_m, 0.5 * worst_m
    path.parent.mkdir(parents=True)
    with h5py.File(path, "w") as h5:
        for name, value in dict(t=time_s, q=q, v=q_des, q_des=q_des, v_des=q_des, u=q_des, s=q_des).items():
            h5.create_dataset(name, data=value)
        h5.attrs["follower_ids"] = [1, 2]
        h5.attrs["tolerance_m"] = tolerance_m


def test_the_statistics_and_error_bands_over_the_samples_of_each_grid_point(tmp_path):
    """sweep_stats: never-settled runs counted, linear quantities on linear axes; sweep_error_bands:
    per grid point the median and 5-95 % band of the worst |e_i1| over its samples' results.h5."""
    time_s = np.linspace(0.0, 10.0, 11)
    rows = synthetic_rows()
    for n, row in enumerate(rows):
        if row["status"] == "completed":
            scale = 1.0 + n % 3 + (10 if row["law"] == "b" else 0)
            write_results(tmp_path / f"run-{n:03d}" / "results.h5", time_s, scale * np.exp(-time_s))
            row["run_dir"] = str(tmp_path / f"run-{n:03d}")
    run_statistics(rows, ["law"], tmp_path, over="samples")
    a, b = csv.DictReader((tmp_path / "sweep_stats.csv").open())
    assert (a["never_settled"], b["never_settled"], b["completed"]) == ("1", "2", "2")  # not the run that failed
    figures = json.loads((tmp_path / "figures.json").read_text())
    settle, error, delta_v = figures["sweep_stats.png"]["axes"]
    assert settle["texts"] == ["1/3 never settled", "2/3 never settled"]  # group b has no bar: it says why
    assert (settle["yscale"], delta_v["yscale"], error["yscale"]) == ("linear", "linear", "log")
    assert error["legend"] == ["mean", "median, 5-95 %"]  # points with error bars on the log axis, not bars
    assert "mean, sd" in settle["legend"] and "mean, sd" in delta_v["legend"]

    (axes,) = figures["sweep_error_bands.png"]["axes"]
    assert axes["bands"] == ["law=a: 5-95 % of 3 samples", "law=b: 5-95 % of 2 of 3 samples (the rest: no results)"]
    assert axes["series"] == ["law=a: median", "law=b: median", "tolerance 0.01 m"]
    assert axes["yscale"] == "log" and axes["ylabel"] == "max_i |e_i1| [m]"
    assert (tmp_path / "sweep_error_bands.png").stat().st_size > 5000
    # the band itself: over curves 1, 2, 3 x exp(-t), and a shorter run counted only as far as it went
    t, low, median, high = band_of([(time_s, k * np.exp(-time_s)) for k in (1.0, 2.0, 3.0)] + [(time_s[:5], np.ones(5))])
    assert median[-1] == pytest.approx(2.0 * np.exp(-10.0)) and low[-1] < median[-1] < high[-1] <= 3.0 * np.exp(-10.0)
    assert median[0] == pytest.approx(1.5)  # at t = 0 all four: 1, 1, 2, 3
    assert error_bands([("law=a", [], 3)], tmp_path / "none.png", "samples") is None  # no results: no figure


def test_many_grid_points_get_a_panel_each(tmp_path):
    time_s = np.linspace(0.0, 1.0, 5)
    groups = []
    for g in range(8):
        paths = [tmp_path / f"g{g}-{n}" / "results.h5" for n in range(2)]
        for n, path in enumerate(paths):
            write_results(path, time_s, (g + n + 1.0) * np.ones(5))
        groups.append((f"k={g}", paths, 2))
    shown = describe(error_bands_figure(groups, "samples"))["axes"]
    assert [a["title"] for a in shown] == [f"k={g} (2 samples)" for g in range(8)]
    assert all(len(a["bands"]) == 1 for a in shown)
