"""Figures of a sweep (``sff sweep``), written into the sweep's directory beside sweep.csv:

* ``sweep_final_position_error_m.png``, ``sweep_settle_time_s.png``, ``sweep_delta_v_m_s.png`` -
  heat maps of the worst follower's value over the first two grid keys (a panel per value of any
  further keys); each cell carries its value, in black on light colours and white on dark ones;
* ``sweep_stats.png`` - with a ``sim.seed`` axis or the samples of a Monte Carlo, per point of the
  other axes: the statistics over the seeds (samples) of the worst settle time and delta-v (linear
  axes: bars of the mean and standard deviation, the median and the 5-95 % range beside them) and
  of the worst final |e_i1| (it spans decades: a log axis, points and error bars); the runs that
  never settled are counted on the settle-time panel ("2/5 never settled"), the runs that did not
  complete in the tick labels;
* ``sweep_error_bands.png`` - with the same groups: the worst follower's |e_i1| against time, the
  median and the 5-95 % band over the seeds (samples) of each point, read from each run's
  results.h5.

Every figure is noted in the sweep directory's figures.json (``figures.describe``).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from sff.scenarios.report.figures import LOG_FLOOR, new_figure, read_results, save_figure

STATISTICS = (("settle_time_s", "worst settle time [s]"), ("final_position_error_m", "worst final |e_i1| [m]"),
              ("delta_v_m_s", "worst follower's delta-v [m/s]"))
HEAT_MAPS = (("final_position_error_m", "worst final |e_i1| [m] (colour: log10)", True),
             ("settle_time_s", "worst settle time [s]", False),
             ("delta_v_m_s", "worst follower's delta-v [m/s]", False))
MAX_BANDS_PER_PANEL = 6  # beyond this many grid points, a panel each (overlaid bands hide each other)
MAX_BAND_PANELS = 48
MAX_BAND_SAMPLES = 4000  # time samples drawn per band (a 1-hour run at 10 ms has 360,000)


def point_label(keys: list[str], values) -> str:
    """A grid point by name: ``controller.kappa2=2, controller.law=nftsm``; ``all runs`` without keys."""
    return ", ".join(f"{k}={v}" for k, v in zip(keys, values)) or "all runs"


# --------------------------------------------------------------------------
# heat maps
# --------------------------------------------------------------------------

def relative_luminance(rgba) -> float:
    """WCAG's relative luminance of an sRGB colour: 0 black, 1 white."""
    channels = np.asarray(rgba[:3], dtype=float)
    linear = np.where(channels <= 0.04045, channels / 12.92, ((channels + 0.055) / 1.055) ** 2.4)
    return float(linear @ np.array([0.2126, 0.7152, 0.0722]))


def text_colour_on(rgba) -> str:
    """Black or white, whichever contrasts more with the background (WCAG's contrast ratio: black
    wins above a luminance of about 0.18, the middle of viridis' green already)."""
    luminance = relative_luminance(rgba)
    return "black" if (luminance + 0.05) / 0.05 > 1.05 / (luminance + 0.05) else "white"


def heat_map_figure(rows: list[dict], keys: list[str], metric: str, label: str, log: bool) -> Figure:
    """The worst follower's ``metric`` over the first two grid keys, a panel per value of the rest.
    A cell whose run has no value says why: "never" (settled: it completed without settling) or
    the run's status."""
    x_key = keys[0]
    y_key = keys[1] if len(keys) > 1 else None
    rest = keys[2:]
    x_values = list(dict.fromkeys(r[x_key] for r in rows))
    y_values = list(dict.fromkeys(r[y_key] for r in rows)) if y_key else [""]
    panels = list(dict.fromkeys(tuple(r[k] for k in rest) for r in rows))
    fig = new_figure((4.5 * len(panels) + 1.5, 4.2))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, panel in zip(axes, panels):
        grid = np.full((len(y_values), len(x_values)), np.nan)  # the colour (log10 of the value if log)
        shown = {}  # cell -> its value as written in it
        missing = {}  # cell -> why it has no value
        for r in rows:
            if tuple(r[k] for k in rest) != panel:
                continue
            cell = (y_values.index(r[y_key]) if y_key else 0, x_values.index(r[x_key]))
            if r.get(metric, "") == "":
                completed = r.get("status") == "completed"
                missing[cell] = "never" if completed and metric == "settle_time_s" else str(r.get("status", "no run"))
                continue
            value = float(r[metric])
            grid[cell] = np.log10(max(value, 1e-12)) if log else value
            shown[cell] = f"{value:.2g}"
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        for (yi, xi), value in np.ndenumerate(grid):
            if np.isfinite(value):
                ax.text(xi, yi, shown[(yi, xi)], ha="center", va="center", fontsize=8,
                        color=text_colour_on(image.cmap(image.norm(value))))
            elif (yi, xi) in missing:  # blank cells on a white background
                ax.text(xi, yi, missing[(yi, xi)], ha="center", va="center", fontsize=7, color="0.3")
        ax.set_xticks(range(len(x_values)), x_values, rotation=30, fontsize=7)
        ax.set_yticks(range(len(y_values)), y_values, fontsize=7)
        ax.set_xlabel(x_key)
        if y_key:
            ax.set_ylabel(y_key)
        if rest:
            ax.set_title(point_label(rest, panel), fontsize=8)
        fig.colorbar(image, ax=ax, shrink=0.8)
    fig.suptitle(label)
    return fig


def heat_maps(rows: list[dict], keys: list[str], out: Path) -> list[Path]:
    """sweep_<metric>.png for the worst final error, settle time and delta-v."""
    return [save_figure(heat_map_figure(rows, keys, metric, label, log), out / f"sweep_{metric}.png")
            for metric, label, log in HEAT_MAPS]


# --------------------------------------------------------------------------
# statistics over the seeds (samples) of each grid point
# --------------------------------------------------------------------------

def statistics_figure(table: list[dict], keys: list[str], over: str) -> Figure:
    """A panel per metric of sweep_stats.csv's ``table`` (one entry per grid point)."""
    fig = new_figure((13, 4.6))
    labels = []
    for e in table:
        failed = e["runs"] - e["completed"]
        labels.append(f"{point_label(keys, [e[k] for k in keys])}\n({e['runs']} run{'s' * (e['runs'] != 1)}"
                      + (f", {failed} not completed)" if failed else ")"))

    def column(metric: str, name: str, missing: float = np.nan) -> np.ndarray:
        return np.array([e[f"{metric}_{name}"] if e[f"{metric}_{name}"] != "" else missing for e in table], dtype=float)

    x = np.arange(len(table))
    for ax, (metric, label) in zip(fig.subplots(1, len(STATISTICS)), STATISTICS):
        mean, sd = column(metric, "mean"), column(metric, "sd", 0.0)
        low, median, high = (column(metric, name) for name in ("p05", "p50", "p95"))
        if metric == "final_position_error_m" and np.nanmin(low, initial=np.inf) > 0:
            # decades apart: bars on a log axis start nowhere; the median and the 5-95 % range as an error bar
            ax.errorbar(x, median, yerr=[median - low, high - median], fmt="o", color="black", markersize=4,
                        capsize=3, linewidth=1.2, label="median, 5-95 %")
            ax.plot(x, mean, "x", color="tab:blue", markersize=6, label="mean")
            ax.set_yscale("log")
        else:
            ax.bar(x, mean, yerr=sd, capsize=3, color="tab:blue", alpha=0.6, label="mean, sd")
            ax.vlines(x + 0.25, low, high, color="black", linewidth=1.2, label="5-95 %")
            ax.plot(x + 0.25, median, "o", color="black", markersize=3, label="median")
            ax.set_ylim(bottom=0.0)
            ax.margins(y=0.2)  # room for the counts above the bars
        if metric == "settle_time_s":
            top = np.fmax(np.nan_to_num(mean + sd), np.nan_to_num(high))
            for xi, e, y in zip(x, table, top):
                if e["never_settled"]:
                    ax.annotate(f"{e['never_settled']}/{e['runs']} never settled", (xi, y), xytext=(0, 4),
                                textcoords="offset points", ha="center", va="bottom", fontsize=7, color="tab:red",
                                rotation=90 if len(table) > 6 else 0)
        ax.set_xticks(x, labels, rotation=60 if len(table) > 3 else 0, ha="right" if len(table) > 3 else "center",
                      fontsize=6)
        ax.set_xlim(-0.6, len(table) - 0.4)
        ax.set_title(f"{label} over the {over}", fontsize=9)
        ax.grid(True, axis="y", which="major", alpha=0.3)
        ax.legend(fontsize=6, loc="upper right")
    fig.suptitle(" x ".join(keys) or f"over the {over}")
    return fig


def statistics(table: list[dict], keys: list[str], path: Path, over: str) -> Path:
    return save_figure(statistics_figure(table, keys, over), path)


# --------------------------------------------------------------------------
# |e_i1| against time: the median and 5-95 % band over the samples of each grid point
# --------------------------------------------------------------------------

def worst_position_error(results_path: Path) -> tuple[np.ndarray, np.ndarray, float | None]:
    """(t [s], max over the followers of |q_i - q_id| [m] at each step, the run's tolerance [m])."""
    data = read_results(results_path)
    error_m = np.linalg.norm(data["q"] - data["q_des"], axis=2)
    worst_m = error_m.max(axis=1) if error_m.shape[1] else np.full(len(data["t"]), np.nan)
    return data["t"], worst_m, data["tolerance_m"]


def band_of(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, 5 %, median, 95 %) over the curves, on the time axis of the longest (the others
    interpolated onto it; beyond a shorter run's end only the runs that got there count)."""
    time_s = max((t for t, _ in curves), key=len)
    if len(time_s) > MAX_BAND_SAMPLES:
        time_s = time_s[:: int(np.ceil(len(time_s) / MAX_BAND_SAMPLES))]
    stacked = np.array([np.interp(time_s, t, e, left=np.nan, right=np.nan) if len(t) else np.full(len(time_s), np.nan)
                        for t, e in curves])
    with warnings.catch_warnings():  # a time no run reached: NaN, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        low, median, high = np.nanpercentile(stacked, (5, 50, 95), axis=0)
    return time_s, low, median, high


def error_bands_figure(groups: list[tuple[str, list[Path], int]], over: str) -> Figure:
    """``groups``: (grid point's name, its runs' results.h5 files, its number of runs). One band
    per grid point: on one axes up to MAX_BANDS_PER_PANEL points, else a panel each."""
    shown = groups[:MAX_BAND_PANELS]
    overlaid = len(shown) <= MAX_BANDS_PER_PANEL
    columns = 1 if overlaid else min(4, len(shown))
    rows = 1 if overlaid else int(np.ceil(len(shown) / columns))
    fig = new_figure((11.0, 4.8) if overlaid else (3.4 * columns + 0.5, 2.6 * rows + 0.8))
    axes = fig.subplots(rows, columns, squeeze=False, sharex=True, sharey=True).ravel()
    tolerance_m = None
    for n, (name, paths, runs) in enumerate(shown):
        ax = axes[0 if overlaid else n]
        curves = []
        for path in paths:
            time_s, worst_m, tolerance = worst_position_error(path)
            curves.append((time_s, np.maximum(worst_m, LOG_FLOOR)))
            tolerance_m = tolerance_m or tolerance
        colour = f"C{n % 10}" if overlaid else "C0"
        counted = f"{len(paths)} {over}" if len(paths) == runs else f"{len(paths)} of {runs} {over} (the rest: no results)"
        if curves:
            time_s, low, median, high = band_of(curves)
            named = f"{name}: " if overlaid else ""  # a panel each: its title names it
            ax.fill_between(time_s, low, high, color=colour, alpha=0.25, linewidth=0,
                            label=f"{named}5-95 % of {counted}" if overlaid else "5-95 %")
            ax.plot(time_s, median, color=colour, linewidth=1.3, label=f"{named}median")
        if not overlaid:
            ax.set_title(f"{name} ({counted})", fontsize=7, loc="left")
    for ax in axes[: 1 if overlaid else len(shown)]:
        if tolerance_m:
            ax.axhline(tolerance_m, color="k", linestyle="--", linewidth=0.9, label=f"tolerance {tolerance_m:g} m")
        ax.set_yscale("log")
        ax.grid(True, which="major", alpha=0.4)
    for ax in axes[len(shown) if not overlaid else 1:]:
        ax.set_visible(False)
    for ax in axes[-columns:] if not overlaid else axes[:1]:
        ax.set_xlabel("time [s]")
    for ax in axes[::columns]:
        ax.set_ylabel("max_i |e_i1| [m]")
    if overlaid:
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)
    else:  # beside the data, once
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize="small")
    more = f"; the first {len(shown)} of {len(groups)} grid points" if len(groups) > len(shown) else ""
    fig.suptitle(f"worst follower's position error |e_i1| = max_i |q_i - q_id| over the {over} of each grid point: "
                 f"median and 5-95 % band{more}", fontsize=10)
    return fig


def error_bands(groups: list[tuple[str, list[Path], int]], path: Path, over: str) -> Path | None:
    """sweep_error_bands.png, unless no run of any group left a results.h5."""
    if not any(paths for _, paths, _ in groups):
        return None
    return save_figure(error_bands_figure(groups, over), path)
