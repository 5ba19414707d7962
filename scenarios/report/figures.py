"""Post-run figures for an sff simulation (analogues of the paper's Figs 2-6).

``make_figures(run_dir)`` reads ``run_dir/results.h5`` (read-only) and writes
five PNGs into ``run_dir/figures/``, and two more when the file holds link series:

* ``position_error.png`` - |q - q_des| per follower (log) and per-axis errors
* ``velocity_error.png`` - |v - v_des| per follower (log) and per-axis errors
* ``thrust.png``         - applied thrust per follower with the thrust limit
* ``formation_3d.png``   - follower trajectories in the leader's frame
* ``sliding.png``        - |s| per follower, NN weight norm and NN activity
* ``effort.png``         - the delta-v each follower has spent (integral of |u| / m dt) over time
* ``min_distance.png``   - the distance between spacecraft (the leader included), the formation-wide
  minimum and the keep-out (``scenarios.report.safety_figure``)
* ``network.png``        - |F_i|, the network's estimate |W_i zeta|, the error |F_i - W_i zeta|, mu_i
* ``network_delays.png`` - imposed T_ij(t) against the measured delay, per link
* ``transport_latency.png`` - histogram of the wire latency of the messages
* ``realtime.png``       - real-time mode (summary.json): control latencies against the deadline,
  deadline misses per second (or longer span), per follower

``compare_runs`` draws |e_i1| of several runs together (the analogue of Fig. 2).

Frame convention (the paper's): y radial (up), z orbit normal, x = y cross z, which points against
the motion (a follower ahead of the leader has x < 0); formation_3d.png adds the radial /
along-track / normal view (R = y, T = -x, N = z). SI units.
Figures are drawn on ``matplotlib.figure.Figure`` objects with the Agg
canvas, so no pyplot global state is touched.  A run that was interrupted
early (zero or one recorded step) still yields all five files; empty plots
carry a "no samples recorded" note.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from sff.bus.phases import TAKEN
from sff.plant.results import thrust_norm, write_json_atomic
from sff.scenarios.report.rundir import run_label

LABEL_WIDTH = 72  # characters of a run's label per line of a figure's title

LOG_FLOOR = 1e-9
FIGSIZE_IN = (9.0, 6.0)
DPI = 120
AXIS_NAMES = ("x", "y", "z")
AXIS_LABELS_M = ("x [m] (+: against the motion)", "y [m] (+: radial, up)", "z [m] (+: orbit normal)")
RTN_LABELS_M = ("radial R = y [m] (+: up)", "along-track T = -x [m] (+: ahead)", "normal N = z [m]")
DESIRED_ORBIT_POINTS = 241  # samples of one orbit period of a desired relative orbit
MAX_DESIRED_ORBITS = 24  # distinct desired orbits drawn (a ring of one radius draws one)
TRACK_POINTS = 400  # samples of each trajectory drawn (the first and last kept)
REQUIRED_DATASETS = ("t", "q", "v", "q_des", "v_des", "u", "s")
OPTIONAL_DATASETS = ("weights_norm", "nn_active", "mass_kg", "thrust_norm_n")
NETWORK_DATASETS = ("f_true", "f_hat")  # [K, N, 3]; older results files lack them
ESTIMATE_DATASETS = ("q_est", "v_est", "nees")  # a run with a navigation filter ([K, N, 3], [K, N])
MEASURED_DATASETS = ("q_nav", "v_nav")  # a run with navigation errors
# Figures with a panel per follower or per link draw at most this many panels; a larger swarm
# gets one panel per axis (or one for every link) with every follower overlaid (a 100-follower
# ring's 200 link panels took 35 s to draw into a picture 380 inches tall).
MAX_PANELS = 12  # beyond this many followers a figure shows their spread (bands), not a line each
MAX_LEGEND_ENTRIES = MAX_PANELS + 6  # a legend beyond this is dropped (its series named in figures.json)
COMMAND_SHOWN = 3.0  # a commanded thrust is drawn up to this many times the limit (the paper's law asks 40-54 N of 2)


# --------------------------------------------------------------------------
# input
# --------------------------------------------------------------------------

def _attr_str(value, default: str) -> str:
    if value is None:
        return default
    if isinstance(value, (bytes, np.bytes_)):
        return value.decode("utf-8", errors="replace")
    return str(value)


def _attr_float(value) -> float | None:
    if value is None:
        return None
    value = float(np.asarray(value).reshape(-1)[0])
    return value if np.isfinite(value) else None


def read_results(results_path: pathlib.Path) -> dict:
    """Load the datasets and attributes needed for the figures.

    All per-step arrays are truncated to the shortest recorded length, so a
    run interrupted between dataset writes is still plotted consistently.
    """
    with h5py.File(results_path, "r") as h5:
        attrs = dict(h5.attrs)
        arrays = {name: np.asarray(h5[name][()]) for name in REQUIRED_DATASETS}
        for name in OPTIONAL_DATASETS + NETWORK_DATASETS + ESTIMATE_DATASETS + MEASURED_DATASETS + ("u_cmd",):
            if name in h5:
                arrays[name] = np.asarray(h5[name][()])

    if "follower_ids" in attrs:
        follower_ids = [int(i) for i in np.asarray(attrs["follower_ids"]).reshape(-1)]
    else:
        n_followers = arrays["q"].shape[1] if arrays["q"].ndim == 3 else 0
        follower_ids = list(range(1, n_followers + 1))
    n_followers = len(follower_ids)

    # Give empty datasets their nominal shape so indexing below works.
    arrays["t"] = arrays["t"].reshape(-1).astype(float)
    for name in ("q", "v", "q_des", "v_des", "u", "s", "u_cmd", "q_est", "v_est") + NETWORK_DATASETS + MEASURED_DATASETS:
        if name in arrays:
            arrays[name] = arrays[name].astype(float).reshape(-1, n_followers, 3)
    for name in OPTIONAL_DATASETS + ("nees",):
        if name in arrays:
            arrays[name] = arrays[name].astype(float).reshape(-1, n_followers)

    n_steps = min(len(a) for a in arrays.values())
    data = {name: a[:n_steps] for name, a in arrays.items()}
    data.update(
        follower_ids=follower_ids,
        n_steps=n_steps,
        scenario=_attr_str(attrs.get("scenario"), "unnamed scenario"),
        thrust_limit_n=_attr_float(attrs.get("thrust_limit_n")),
        thrust_limit_mode=_attr_str(attrs.get("thrust_limit_mode"), "per_axis"),
        tolerance_m=_attr_float(attrs.get("tolerance_m")),
        law=_attr_str(attrs.get("law"), "?"),
        dt_s=_attr_float(attrs.get("dt_s")),
        true_mass_kg=np.asarray(attrs["true_mass_kg"], dtype=float) if "true_mass_kg" in attrs else None,
    )
    return data


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------

def _bands(ax, time_s, value, follower_ids, unit: str, color: str = "C0", worst_color: str = "C3",
           what: str = "") -> None:
    """The median and the 5-95 % band over the followers, and the worst one (largest at the end) by
    name; ``what`` names the quantity in the labels (for two sets of bands in one panel)."""
    low, mid, high = np.percentile(value, (5, 50, 95), axis=1)
    ax.fill_between(time_s, low, high, color=color, alpha=0.25, linewidth=0,
                    label=f"{what}5-95 % of {len(follower_ids)} followers")
    ax.plot(time_s, mid, color=color, linewidth=1.2, label=f"{what}median")
    worst = int(np.argmax(np.nan_to_num(value[-1], nan=-np.inf)))
    ax.plot(time_s, value[:, worst], color=worst_color, linewidth=0.9, label=f"{what}worst: follower "
            f"{follower_ids[worst]} ({value[-1, worst]:.3g}{' ' + unit if unit else ''} at the end)")


def _follower_rows(ax, follower_ids) -> None:
    """A row per follower named on the y axis; beyond MAX_PANELS a few rows named, not a wall of labels."""
    rows = np.arange(len(follower_ids))
    if len(follower_ids) > MAX_PANELS:
        rows = np.unique(np.linspace(0, len(follower_ids) - 1, MAX_PANELS // 2).round().astype(int))
    ax.set_yticks(rows + 0.35, [f"follower {follower_ids[r]}" for r in rows], fontsize="small")


def _activity(ax, time_s, active, follower_ids, banded: bool, style: dict) -> None:
    """When each follower's network was on (mu_i of (15)): a lane per follower, the step at the
    lane's base when off and 0.7 above it when on; for a swarm, the share of followers on."""
    if banded:
        ax.plot(time_s, 100.0 * np.mean(active > 0.5, axis=1), color="C0", linewidth=1.0)
        ax.set_ylim(-5.0, 105.0)
        ax.set_yticks([0, 50, 100], ["0 %", "50 %", "100 %"], fontsize="small")
        ax.grid(True, alpha=0.4)
        return
    for i in range(len(follower_ids)):
        ax.step(time_s, i + 0.7 * active[:, i], where="post", color=_follower_color(i), **style)
    _follower_rows(ax, follower_ids)
    ax.set_ylim(-0.3, len(follower_ids))
    ax.grid(True, axis="x", alpha=0.4)


def _mark_events(ax, marks, text: bool = True) -> None:
    """Faults and absences on a time axis: a dotted line at each time, named (those at one time together)."""
    at: dict[float, list[str]] = {}
    for time_s, label, _follower in marks:
        at.setdefault(time_s, []).append(label)
    for time_s, labels in at.items():
        ax.axvline(time_s, color="0.35", linestyle=":", linewidth=0.9)
        if text:
            ax.annotate(", ".join(labels), (time_s, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -2),
                        textcoords="offset points", fontsize=7, color="0.25", rotation=90, va="top", ha="left")


def event_marks(summary: dict) -> list[tuple[float, str, int | None]]:
    """(sim time, label, follower) of what happened to the run: each scheduled fault, and each
    follower out of the run (gone) and back, from summary.json's events."""
    marks = []
    for e in summary.get("events") or []:
        kind, fid, t = e.get("event"), e.get("follower"), e.get("sim_time_s")
        if t is None:
            continue
        if kind == "fault":
            name = {"freeze": "freeze" if e.get("phase") == "start" else "thaw"}.get(e.get("kind"), e.get("kind"))
            marks.append((float(t), f"{name} {fid}" if fid is not None else str(name), fid))
        elif kind == "gone" and e.get("cause") != "fault":
            marks.append((float(t), f"{fid} gone ({e.get('cause')})", fid))
        elif kind == "back":
            marks.append((float(t), f"{fid} back", fid))
    return marks


def new_figure(figsize_in=FIGSIZE_IN) -> Figure:
    fig = Figure(figsize=figsize_in, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def describe(fig: Figure) -> dict:
    """What a figure shows, as data: its title, and per axes the labels, scales, the labelled
    series (lines, steps, histograms), the labelled bands (fill_between) and the texts written in
    it. Written beside the PNGs as figures.json, for readers and programs that cannot look at a
    picture."""
    title = fig._suptitle.get_text() if fig._suptitle is not None else ""
    axes = []
    for ax in fig.axes:
        legend = ax.get_legend()
        series = [line.get_label() for line in ax.get_lines() if not line.get_label().startswith("_")]
        series += [p.get_label() for p in ax.patches if not p.get_label().startswith("_")]
        bands = [c.get_label() for c in ax.collections if not c.get_label().startswith("_")]
        title_text = ax.get_title() or ax.get_title(loc="left") or ax.get_title(loc="right")
        axes.append({"title": title_text, "xlabel": ax.get_xlabel(), "ylabel": ax.get_ylabel(),
                     "xscale": ax.get_xscale(), "yscale": ax.get_yscale(), "series": series,
                     "bands": bands, "texts": [t.get_text() for t in ax.texts], "lines": len(ax.get_lines()),
                     "legend": [t.get_text() for t in legend.get_texts()] if legend else []})
    return {"title": title, "axes": axes}


def save_figure(fig: Figure, path: pathlib.Path) -> pathlib.Path:
    """Write the PNG, note what it shows (``describe``: figures.json beside it) and release the
    figure (it is not registered with pyplot)."""
    for ax in fig.axes:  # a legend of a thousand followers covers the figure (and collapses its layout)
        legend = ax.get_legend()
        if legend is not None and len(legend.get_texts()) > MAX_LEGEND_ENTRIES:
            legend.remove()
            text = getattr(ax, "text2D", ax.text)  # a 3-D axes places text in its 2-D frame so
            text(0.99, 0.98, f"{len(legend.get_texts())} series; each follower's: summary.json", transform=ax.transAxes,
                 ha="right", va="top", fontsize=7, color="0.3")
    partial = path.with_name(f".{path.name}.partial")  # whole or not at all: a Ctrl-C leaves no broken PNG
    try:
        fig.savefig(partial, dpi=DPI, format="png")
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    index = path.parent / "figures.json"
    try:
        described = json.loads(index.read_text()) if index.exists() else {}
    except ValueError:
        described = {}
    described[path.name] = describe(fig)
    write_json_atomic(index, described)
    fig.clear()
    return path


def _follower_color(index: int) -> str:
    return f"C{index % 10}"


def _line_style(n_steps: int) -> dict:
    """Show a marker when there are too few samples to draw a line."""
    return {"marker": "o", "markersize": 4} if n_steps < 2 else {}


def _note_if_empty(ax, n_steps: int) -> None:
    if n_steps == 0:
        ax.text(0.5, 0.5, "no samples recorded", transform=ax.transAxes,
                ha="center", va="center", color="0.4")


def _symlog_threshold(values: np.ndarray, preferred: float | None = None) -> float:
    """Linear range of a symlog axis, rounded down to a power of ten.

    At least 1e-2 of the peak (``preferred`` may raise it, e.g. the tolerance),
    so the log part spans a few readable decades; a power of ten keeps the
    ticks evenly spaced and clear of the zero label.
    """
    finite = np.abs(values[np.isfinite(values)])
    peak = float(finite.max()) if finite.size else 0.0
    threshold = max(peak * 1e-2, preferred or 0.0, LOG_FLOOR)
    return float(10.0 ** np.floor(np.log10(threshold)))


def _error_figure(time_s, error_xyz, follower_ids, title, symbol, unit,
                  tolerance=None, marks=()) -> Figure:
    """Norm of the error (log) on top, one per-axis panel per axis below."""
    n_steps = len(time_s)
    error_norm = np.maximum(np.linalg.norm(error_xyz, axis=2), LOG_FLOOR)
    style = _line_style(n_steps)

    fig = new_figure()
    grid = fig.add_gridspec(2, 3, height_ratios=(1.3, 1.0))
    ax_norm = fig.add_subplot(grid[0, :])
    banded = len(follower_ids) > MAX_PANELS and n_steps > 0
    if banded:  # a line per follower is a smear beyond a dozen: the spread, and who is worst
        _bands(ax_norm, time_s, error_norm, follower_ids, unit)
    else:
        for i, follower_id in enumerate(follower_ids):
            ax_norm.plot(time_s, error_norm[:, i], color=_follower_color(i),
                         label=f"follower {follower_id}", **style)
    if tolerance is not None and tolerance > 0:
        ax_norm.axhline(tolerance, color="k", linestyle="--", linewidth=1.0,
                        label=f"tolerance {tolerance:g} {unit}")
    if n_steps:
        ax_norm.set_yscale("log")
    ax_norm.set_ylabel(f"|{symbol}| [{unit}]")
    ax_norm.set_xlabel("time [s]")
    ax_norm.grid(True, which="major", alpha=0.4)
    _mark_events(ax_norm, marks)
    ax_norm.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)  # beside the data
    _note_if_empty(ax_norm, n_steps)

    linthresh = _symlog_threshold(error_xyz, tolerance)
    axes_xyz = []
    for k, axis_name in enumerate(AXIS_NAMES):
        share_y = axes_xyz[0] if axes_xyz else None
        ax = fig.add_subplot(grid[1, k], sharex=ax_norm, sharey=share_y)
        axes_xyz.append(ax)
        if banded:
            low, mid, high = np.percentile(error_xyz[:, :, k], (5, 50, 95), axis=1)
            ax.fill_between(time_s, low, high, color="C0", alpha=0.25, linewidth=0)
            ax.plot(time_s, mid, color="C0", linewidth=1.0)
        else:
            for i in range(len(follower_ids)):
                ax.plot(time_s, error_xyz[:, i, k], color=_follower_color(i),
                        linewidth=1.0, **style)
        ax.axhline(0.0, color="0.5", linewidth=0.6)
        _mark_events(ax, marks, text=False)
        if n_steps:
            ax.set_yscale("symlog", linthresh=linthresh)
        ax.set_title(f"{symbol}_{axis_name}", fontsize="medium")
        ax.set_xlabel("time [s]")
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.grid(True, alpha=0.4)
        if k == 0:
            ax.set_ylabel(f"[{unit}] (symlog)")
        else:
            ax.tick_params(labelleft=False)
    fig.suptitle(title)
    return fig


# --------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------

def plot_position_error(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    position_error_m = data["q"] - data["q_des"]
    title = f"{data['scenario']}: position error e1 = q - q_des"
    fig = _error_figure(data["t"], position_error_m, data["follower_ids"],
                        title, "e1", "m",
                        tolerance=data["tolerance_m"], marks=data.get("marks", ()))
    return save_figure(fig, out_path)


def plot_velocity_error(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    velocity_error_mps = data["v"] - data["v_des"]
    title = f"{data['scenario']}: velocity error e2 = v - v_des"
    fig = _error_figure(data["t"], velocity_error_mps, data["follower_ids"],
                        title, "e2", "m/s", marks=data.get("marks", ()))
    return save_figure(fig, out_path)


def plot_thrust(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    time_s = data["t"]
    thrust_n = data["u"]
    follower_ids = data["follower_ids"]
    thrust_limit_n = data["thrust_limit_n"]
    norm_mode = data["thrust_limit_mode"] == "norm"
    n_steps = len(time_s)
    style = _line_style(n_steps)

    if len(follower_ids) > MAX_PANELS:
        return _plot_thrust_overlaid(data, out_path)
    n_rows = max(len(follower_ids), 1)
    height_in = max(FIGSIZE_IN[1], 2.0 * n_rows)
    fig = new_figure((FIGSIZE_IN[0], height_in))
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    for i, follower_id in enumerate(follower_ids):
        ax = axes[i]
        for k, axis_name in enumerate(AXIS_NAMES):
            ax.plot(time_s, thrust_n[:, i, k], color=f"C{k}", linewidth=1.0,
                    label=f"u_{axis_name} applied" if "u_cmd" in data else f"u_{axis_name}", **style)
            if "u_cmd" in data:  # what the law asked for, before the thrust limit and the actuator
                ax.plot(time_s, np.clip(data["u_cmd"][:, i, k], -COMMAND_SHOWN * (thrust_limit_n or np.inf),
                                        COMMAND_SHOWN * (thrust_limit_n or np.inf)),
                        color=f"C{k}", linewidth=0.8, linestyle=":", label=f"u_{axis_name} commanded", **style)
        if norm_mode:
            ax.plot(time_s, np.linalg.norm(thrust_n[:, i], axis=1), color="k",
                    linewidth=1.0, label="|u|", **style)
        if thrust_limit_n is not None:
            limit_label = f"limit ±{thrust_limit_n:g} N ({data['thrust_limit_mode']})"
            ax.axhline(thrust_limit_n, color="0.3", linestyle="--", linewidth=1.0,
                       label=limit_label)
            ax.axhline(-thrust_limit_n, color="0.3", linestyle="--", linewidth=1.0)
        ax.set_ylabel("thrust [N]")
        ax.set_title(f"follower {follower_id}", fontsize="medium", loc="left")
        ax.grid(True, alpha=0.4)
        _mark_events(ax, [m for m in data.get("marks", ()) if m[2] in (None, follower_id)])  # its own faults
        if thrust_limit_n is not None and "u_cmd" in data:
            ax.set_ylim(-COMMAND_SHOWN * 1.05 * thrust_limit_n, COMMAND_SHOWN * 1.05 * thrust_limit_n)
        _note_if_empty(ax, n_steps)
    if follower_ids:
        # Outside the axes: saturated thrust would hide under an inner legend.
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center",
                   fontsize="small", ncol=5)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{data['scenario']}: applied and commanded thrust")
    return save_figure(fig, out_path)


def _plot_thrust_overlaid(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    """Thrust of a large swarm: one panel per axis, the followers' spread in it (median, 5-95 %,
    the extremes) - a line each was a smear of colours, and slow to draw at 1,000."""
    time_s, thrust_n, follower_ids = data["t"], data["u"], data["follower_ids"]
    limit_n, mode = data["thrust_limit_n"], data["thrust_limit_mode"]
    fig = new_figure()
    axes = fig.subplots(3, 1, sharex=True, squeeze=False)[:, 0]
    for k, (ax, axis_name) in enumerate(zip(axes, AXIS_NAMES)):
        if len(time_s):
            values = thrust_n[:, :, k]
            low, mid, high = np.nanpercentile(values, (5, 50, 95), axis=1)
            ax.fill_between(time_s, np.nanmin(values, axis=1), np.nanmax(values, axis=1), color="C0", alpha=0.12,
                            linewidth=0, label="all followers")
            ax.fill_between(time_s, low, high, color="C0", alpha=0.3, linewidth=0, label="5-95 %")
            ax.plot(time_s, mid, color="C0", linewidth=1.0, label="median")
        if limit_n is not None:
            ax.axhline(limit_n, color="0.3", linestyle="--", linewidth=1.0, label=f"limit ±{limit_n:g} N ({mode})")
            ax.axhline(-limit_n, color="0.3", linestyle="--", linewidth=1.0)
            ax.legend(loc="upper right", fontsize="small")
        ax.set_ylabel(f"u_{axis_name} [N]")
        ax.grid(True, alpha=0.4)
        _note_if_empty(ax, len(time_s))
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{data['scenario']}: applied thrust, all {len(follower_ids)} followers")
    return save_figure(fig, out_path)


def desired_orbits(run_dir: pathlib.Path) -> list[np.ndarray] | None:
    """The desired relative orbits of a run, one [M, 3] closed curve (one period of the leader's
    orbit, the paper's frame) per distinct desired motion, from its scenario.toml (fully resolved:
    every follower's ``desired`` table and the orbit). None without a readable one."""
    import tomllib

    from sff.plant.desired import DesiredMotion, desired_spec, mean_motion_rad_s

    try:
        ran = tomllib.loads((pathlib.Path(run_dir) / "scenario.toml").read_text())
        n_rad_s = mean_motion_rad_s(float(ran["orbit"]["mu_m3_s2"]), float(ran["orbit"]["radius_m"]))
        motions = {DesiredMotion.from_spec(desired_spec(f, ran["orbit"])) for f in ran["follower"]}
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
        return None
    # A pco's phase only moves the follower along its curve: one curve per radius (a ring draws one).
    distinct = {(m.kind, m.rho_m if m.kind_is_pco else m.roe_m if m.is_roe else m.offset_m): m for m in motions}
    time_s = np.linspace(0.0, 2.0 * np.pi / n_rad_s, DESIRED_ORBIT_POINTS)
    return [np.array([motion.motion(t, n_rad_s)[:3] for t in time_s])
            for _, motion in sorted(distinct.items())[:MAX_DESIRED_ORBITS]]


def _rtn(points_m: np.ndarray) -> np.ndarray:
    """[..., 3] in the paper's frame (x = y cross z against the motion, y radial, z normal) to
    radial, along-track (the direction of motion), normal: R = y, T = -x, N = z."""
    return np.stack([points_m[..., 1], -points_m[..., 0], points_m[..., 2]], axis=-1)


def _thinned(track_m: np.ndarray, most: int = TRACK_POINTS) -> np.ndarray:
    """[K, N, 3] trajectories at no more than ``most`` instants (the first and last kept)."""
    if len(track_m) <= most:
        return track_m
    return track_m[np.unique(np.linspace(0, len(track_m) - 1, most).round().astype(int))]


def plot_formation_3d(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    """The formation in the leader's frame: a 3-D view in the paper's axes, and the three planes of
    the radial / along-track / normal frame (R = y, T = -x, N = z) that formation design works in.
    Each follower's path (start o, end x), where it should be at the end (hollow), and the desired
    relative orbits over a whole orbit (dashed; the run itself is often a small arc of one)."""
    from matplotlib.collections import LineCollection
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    position_m, desired_m = data["q"], data["q_des"]
    follower_ids, n_steps = data["follower_ids"], data["n_steps"]
    orbits = data.get("desired_orbits") or []
    many = len(follower_ids) > MAX_PANELS
    colors = ["C0"] * len(follower_ids) if many else [_follower_color(i) for i in range(len(follower_ids))]
    start_colors = "0.65" if many else colors  # a swarm's cloud of starts must not hide where it ends
    orbit_style = {"color": "k" if many else "0.35", "linestyle": "--", "linewidth": 0.9, "zorder": 5}
    track_m = _thinned(position_m)
    end_m = position_m[-1] if n_steps else np.zeros((0, 3))
    start_m = position_m[0] if n_steps else np.zeros((0, 3))
    desired_end_m = desired_m[-1] if n_steps else np.zeros((0, 3))

    fig = new_figure((12.0, 9.5))
    grid = fig.add_gridspec(2, 2)
    ax3 = fig.add_subplot(grid[0, 0], projection="3d")
    track_width = 0.4 if many else 1.2
    if n_steps:
        ax3.add_collection3d(Line3DCollection(np.swapaxes(track_m, 0, 1), colors=colors, linewidths=track_width,
                                              alpha=0.5 if many else 1.0))
        ax3.scatter(*start_m.T, c=start_colors, marker="o", s=6 if many else 24, depthshade=False)
        ax3.scatter(*end_m.T, c=colors, marker="x", s=8 if many else 36, depthshade=False)
        ax3.scatter(*desired_end_m.T, facecolors="none", edgecolors=colors, marker="o", s=8 if many else 60,
                    depthshade=False)
    for curve in orbits:
        ax3.plot(*curve.T, **orbit_style)
    if not orbits and n_steps:  # no scenario.toml: the desired path the run recorded
        ax3.add_collection3d(Line3DCollection(np.swapaxes(_thinned(desired_m), 0, 1), colors="0.35",
                                              linestyles="--", linewidths=0.8))
    ax3.scatter(0.0, 0.0, 0.0, color="gold", edgecolor="k", marker="*", s=140, depthshade=False)
    points_m = np.concatenate([position_m.reshape(-1, 3), desired_m.reshape(-1, 3), np.zeros((1, 3))]
                              + [c for c in orbits])
    points_m = points_m[np.all(np.isfinite(points_m), axis=1)]
    low_m, high_m = points_m.min(axis=0), points_m.max(axis=0)
    center_m = 0.5 * (low_m + high_m)
    half_span_m = max(0.5 * float(np.max(high_m - low_m)) * 1.05, 1.0)  # equal scales: the geometry matters
    ax3.set_xlim(center_m[0] - half_span_m, center_m[0] + half_span_m)
    ax3.set_ylim(center_m[1] - half_span_m, center_m[1] + half_span_m)
    ax3.set_zlim(center_m[2] - half_span_m, center_m[2] + half_span_m)
    ax3.set_box_aspect((1, 1, 1))
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    for set_label, text in zip((ax3.set_xlabel, ax3.set_ylabel, ax3.set_zlabel), AXIS_LABELS_M):
        set_label(text, fontsize="small")
    ax3.set_title("the paper's frame", fontsize="medium", loc="left")
    if n_steps == 0:
        ax3.text2D(0.5, 0.5, "no samples recorded", transform=ax3.transAxes, ha="center", va="center", color="0.4")

    rtn = {name: _rtn(value) for name, value in (("track", track_m), ("start", start_m), ("end", end_m),
                                                 ("desired_end", desired_end_m))}
    for place, (h, v), title in (((0, 1), (1, 0), "in plane"), ((1, 0), (1, 2), "along-track and normal"),
                                 ((1, 1), (2, 0), "cross-track plane")):
        ax = fig.add_subplot(grid[place])
        if n_steps:
            ax.add_collection(LineCollection(np.swapaxes(rtn["track"][:, :, [h, v]], 0, 1), colors=colors,
                                             linewidths=track_width, alpha=0.5 if many else 1.0))
            ax.scatter(rtn["start"][:, h], rtn["start"][:, v], c=start_colors, marker="o", s=6 if many else 24)
            ax.scatter(rtn["end"][:, h], rtn["end"][:, v], c=colors, marker="x", s=8 if many else 36)
            ax.scatter(rtn["desired_end"][:, h], rtn["desired_end"][:, v], facecolors="none", edgecolors=colors,
                       marker="o", s=8 if many else 60)
        for curve in orbits:
            c = _rtn(curve)
            ax.plot(c[:, h], c[:, v], **orbit_style)
        ax.plot(0.0, 0.0, marker="*", color="gold", markeredgecolor="k", markersize=12, linestyle="")
        ax.set_xlabel(RTN_LABELS_M[h])
        ax.set_ylabel(RTN_LABELS_M[v])
        ax.set_title(title, fontsize="medium", loc="left")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.grid(True, alpha=0.4)

    handles = [Line2D([], [], color=orbit_style["color"], linestyle="--",
                      label="desired relative orbit" if orbits else "desired"),
               Line2D([], [], color="0.3", marker="o", linestyle="", markersize=5, label="start"),
               Line2D([], [], color="0.3", marker="x", linestyle="", markersize=6, label="end"),
               Line2D([], [], color="0.3", marker="o", markerfacecolor="none", linestyle="", markersize=7,
                      label="desired at the end"),
               Line2D([], [], color="gold", markeredgecolor="k", marker="*", markersize=11, linestyle="",
                      label="leader")]
    if many:
        handles.insert(0, Line2D([], [], color="C0", label=f"all {len(follower_ids)} followers"))
    else:
        handles = [Line2D([], [], color=c, label=f"follower {fid}") for c, fid in zip(colors, follower_ids)] + handles
    fig.legend(handles=handles, loc="outside lower center", fontsize="small", ncol=min(len(handles), 6))
    fig.suptitle(f"{data['scenario']}: formation in the leader's frame")
    return save_figure(fig, out_path)


def plot_sliding(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    time_s = data["t"]
    follower_ids = data["follower_ids"]
    n_steps = len(time_s)
    style = _line_style(n_steps)
    sliding_norm_m = np.maximum(np.linalg.norm(data["s"], axis=2), LOG_FLOOR)
    weights_norm = data.get("weights_norm")
    nn_active = data.get("nn_active")

    banded = len(follower_ids) > MAX_PANELS and n_steps > 0  # the spread, not a line each
    n_panels = 1 + (weights_norm is not None) + (nn_active is not None)
    height_ratios = [1.5, 1.0, 1.0][:n_panels]
    if nn_active is not None:
        height_ratios[-1] = 1.0 if banded else 0.4 + 0.25 * len(follower_ids)
    fig = new_figure()
    axes = fig.subplots(n_panels, 1, sharex=True, squeeze=False,
                        height_ratios=height_ratios)[:, 0]

    ax = axes[0]
    if banded:
        _bands(ax, time_s, sliding_norm_m, follower_ids, "m")
    else:
        for i, follower_id in enumerate(follower_ids):
            ax.plot(time_s, sliding_norm_m[:, i], color=_follower_color(i),
                    label=f"follower {follower_id}", **style)
    if n_steps:
        ax.set_yscale("log")
    ax.set_ylabel("|s| [m]")
    ax.grid(True, alpha=0.4)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)
    _mark_events(ax, data.get("marks", ()))
    _note_if_empty(ax, n_steps)

    panel = 1
    if weights_norm is not None:
        ax = axes[panel]
        panel += 1
        if banded:
            _bands(ax, time_s, weights_norm, follower_ids, "")
        else:
            for i in range(len(follower_ids)):
                ax.plot(time_s, weights_norm[:, i], color=_follower_color(i), **style)
        ax.set_ylabel(r"NN weights $\|W\|_F$")
        ax.grid(True, alpha=0.4)

    if nn_active is not None:
        ax = axes[panel]
        _activity(ax, time_s, nn_active, follower_ids, banded, style)
        ax.set_ylabel("NN active")

    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{data['scenario']}: sliding variable and neural network")
    return save_figure(fig, out_path)


def _has_effort(data: dict) -> bool:
    return bool(data.get("dt_s")) and ("mass_kg" in data or data.get("true_mass_kg") is not None)


def _delta_v_spent(data: dict) -> np.ndarray:
    """[K, N]: each follower's delta-v spent up to each step, sum_k |u_k| / m_k dt."""
    mass = data.get("mass_kg")
    if mass is None:
        mass = np.broadcast_to(data["true_mass_kg"], (data["n_steps"], len(data["follower_ids"])))
    return np.cumsum(thrust_norm(data["u"], data.get("thrust_norm_n")) / mass, axis=0) * data["dt_s"]


def plot_effort(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    """The delta-v each follower has spent, sum_k |u_k| / m_k dt, against time."""
    fig = new_figure()
    ax = fig.subplots()
    t, n = data["t"], data["n_steps"]
    spent = _delta_v_spent(data)
    if len(data["follower_ids"]) > MAX_PANELS and n:
        _bands(ax, t, spent, data["follower_ids"], "m/s")
        ax.plot([], [], " ", label=f"all followers: {float(np.sum(spent[-1])):.4g} m/s")
    else:
        for i, fid in enumerate(data["follower_ids"]):
            ax.plot(t, spent[:, i], color=_follower_color(i), label=f"follower {fid}: {spent[-1, i]:.4g} m/s"
                    if n else f"follower {fid}", **_line_style(n))
    _note_if_empty(ax, n)
    _mark_events(ax, data.get("marks", ()))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("delta-v spent [m/s]")
    ax.set_title(f"{data['scenario']}: effort (integral of |u_i| / m_i dt)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
    return save_figure(fig, out_path)


def plot_navigation(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    """The navigation filter against the truth: the estimate's position and velocity errors
    |q_est - q|, |v_est - v| beside the measurement's |q_nav - q|, |v_nav - v| (log scale), and the
    NEES with its chi-square 95 % bounds for 6 dof. Beyond MAX_PANELS followers: bands."""
    from sff.plant.results import NEES_BOUNDS_95

    time_s, follower_ids, n_steps = data["t"], data["follower_ids"], data["n_steps"]
    banded = len(follower_ids) > MAX_PANELS and n_steps > 0
    style = _line_style(n_steps)
    fig = new_figure()
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": (1.3, 1.0, 1.0)})
    for ax, estimate, measured, truth, unit in ((axes[0], "q_est", "q_nav", "q", "m"),
                                                (axes[1], "v_est", "v_nav", "v", "m/s")):
        symbol = "q" if truth == "q" else "q'"
        series = [(f"estimate |{symbol}_est - {symbol}|", np.linalg.norm(data[estimate] - data[truth], axis=2),
                   "C0", "C3")]
        if measured in data:
            error = np.linalg.norm(data[measured] - data[truth], axis=2)
            if np.nanmax(error, initial=0.0) > 0.0:  # a noise-free measurement has nothing to show on a log scale
                series.insert(0, (f"measurement |{symbol}_nav - {symbol}|", error, "0.55", "C1"))
        for label, error, color, worst_color in series:
            error = np.maximum(error, LOG_FLOOR)
            if banded:
                _bands(ax, time_s, error, follower_ids, unit, color, worst_color, what=f"{label.split()[0]}: ")
            else:
                for i, fid in enumerate(follower_ids):
                    ax.plot(time_s, error[:, i], color=color if len(follower_ids) == 1 else _follower_color(i),
                            alpha=0.35 if label.startswith("measurement") else 1.0,
                            label=f"{label}, follower {fid}: RMS {np.sqrt(np.nanmean(error[:, i] ** 2)):.3g} {unit}",
                            **style)
        if n_steps:
            ax.set_yscale("log")
        ax.set_ylabel(f"[{unit}]")
        ax.grid(True, which="major", alpha=0.4)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)
    ax = axes[2]
    nees = data["nees"]
    if banded:
        _bands(ax, time_s, nees, follower_ids, "")
    else:
        for i, fid in enumerate(follower_ids):
            ax.plot(time_s, nees[:, i], color=_follower_color(i), linewidth=0.6,
                    label=f"follower {fid}: mean {np.nanmean(nees[:, i]):.3g}" if n_steps else f"follower {fid}")
    for bound in NEES_BOUNDS_95:
        ax.axhline(bound, color="k", linestyle="--", linewidth=0.9)
    ax.axhline(6.0, color="k", linewidth=0.6, label="6 (its mean, consistent); dashed: chi-square 95 %")
    if n_steps:
        ax.set_yscale("log")
    ax.set_ylabel("NEES (6 dof)")
    ax.set_xlabel("t [s]")
    ax.grid(True, which="major", alpha=0.4)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)
    _note_if_empty(axes[0], n_steps)
    for a in axes:
        _mark_events(a, data.get("marks", ()), text=a is axes[0])
    axes[0].set_title("position error", fontsize="medium")
    axes[1].set_title("velocity error", fontsize="medium")
    fig.suptitle(f"{data['scenario']}: navigation filter against the truth")
    return save_figure(fig, out_path)


def plot_network(data: dict, out_path: pathlib.Path) -> pathlib.Path:
    """What the Chebyshev network did, per follower: the true lumped term |F_i| = |f_i + w_i|,
    its estimate |W_i zeta|, the approximation error |F_i - W_i zeta| (log scale), and mu_i (15)."""
    time_s = data["t"]
    follower_ids = data["follower_ids"]
    n_steps = len(time_s)
    style = _line_style(n_steps)
    f_true, f_hat = data["f_true"], data["f_hat"]
    curves = ((np.linalg.norm(f_true, axis=2), "-", r"$|F_i|$"), (np.linalg.norm(f_hat, axis=2), "--", r"$|W_i\zeta|$"),
              (np.linalg.norm(f_true - f_hat, axis=2), ":", r"$|F_i - W_i\zeta|$"))
    nn_active = data.get("nn_active")
    banded = len(follower_ids) > MAX_PANELS and n_steps > 0  # each quantity's spread, not a line each
    fig = new_figure()
    axes = fig.subplots(2, 1, sharex=True, squeeze=False,
                        height_ratios=[2.5, 1.0 if banded else 0.4 + 0.25 * len(follower_ids)])[:, 0]
    ax = axes[0]
    for n, (values, line, _) in enumerate(curves):
        values = np.maximum(values, LOG_FLOOR * 1e-3)
        if banded:
            low, mid, high = np.percentile(values, (5, 50, 95), axis=1)
            ax.fill_between(time_s, low, high, color=f"C{n}", alpha=0.2, linewidth=0)
            ax.plot(time_s, mid, color=f"C{n}", linestyle=line, linewidth=1.1)
            continue
        for i in range(len(follower_ids)):
            ax.plot(time_s, values[:, i], color=_follower_color(i), linestyle=line, **style)
    if n_steps:
        ax.set_yscale("log")
    ax.set_ylabel(r"[m/s$^2$]")
    ax.grid(True, alpha=0.4)
    if banded:
        handles = [Line2D([], [], color=f"C{n}", linestyle=line, label=f"{label}: median, 5-95 % band")
                   for n, (_, line, label) in enumerate(curves)]
    else:
        handles = [Line2D([], [], color="0.3", linestyle=line, label=label) for _, line, label in curves]
        handles += [Line2D([], [], color=_follower_color(i), label=f"follower {fid}")
                    for i, fid in enumerate(follower_ids)]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)
    _mark_events(ax, data.get("marks", ()))
    _note_if_empty(ax, n_steps)
    ax = axes[1]
    if nn_active is not None:
        _activity(ax, time_s, nn_active, follower_ids, banded, style)
    ax.set_ylabel(r"$\mu_i$ (15)")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{data['scenario']}: the Chebyshev network against the true $F_i = f_i + w_i$")
    return save_figure(fig, out_path)


# --------------------------------------------------------------------------
# network: imposed against measured delays, transport latency
# --------------------------------------------------------------------------

def _read_links(results_path: pathlib.Path) -> list[dict]:
    """Each link's series (results.h5's table of all links split per link), in (from, to) order."""
    from sff.scenarios.report.rundir import read_links

    return [link | {"name": f"{sender}->{receiver}"} for (sender, receiver), link in read_links(results_path).items()]


def _as_one_link(links: list[dict]) -> dict:
    """All links' series end to end as one link's, a NaN between links to break the line: a shared
    panel's one line instead of one per link (2,000 lines took seconds to draw)."""
    joined = {}
    for key in ("send_time_s", "imposed_delay_s", "fate", "delivered_send_step", "measured_delay_s"):
        gap = np.zeros(1) if key == "fate" else np.full(1, np.nan)  # (a gap is no loss)
        joined[key] = np.concatenate([part for link in links for part in (np.asarray(link[key], float), gap)])
    return joined | {"name": f"all {len(links)} links"}


def plot_link_delays(links: list[dict], dt_s: float, scenario: str, out_path: pathlib.Path) -> pathlib.Path:
    """Per directed link: the imposed delay T_ij(t) of each message (line) against the delay
    measured at the receiver (delivery step time minus send time, dots), and the losses; more
    than MAX_PANELS links share one panel."""
    overlaid = len(links) > MAX_PANELS
    fig = new_figure((9.0, 4.5 if overlaid else max(3.0, 1.9 * len(links))))
    axes = fig.subplots(1 if overlaid else len(links), 1, sharex=True, squeeze=False)[:, 0]
    labelled: set[tuple] = set()

    def label(ax, text: str) -> str:  # each kind of series once per panel in the legend
        if (id(ax), text) in labelled:
            return "_" + text
        labelled.add((id(ax), text))
        return text

    panels = [_as_one_link(links)] if overlaid else links
    for n, link in enumerate(panels):
        ax = axes[n]
        send_t = link["send_time_s"]
        lost = link["fate"] == 1
        ax.plot(send_t[~lost], link["imposed_delay_s"][~lost], color="C0", lw=0.6 if overlaid else 1.2,
                label=label(ax, "imposed T_ij(t)"))
        measured_t = link["delivered_send_step"] * dt_s
        ax.plot(measured_t, link["measured_delay_s"], ".", color="C1", ms=2, label=label(ax, "measured at the receiver"))
        if lost.any():
            ax.plot(send_t[lost], np.zeros(int(lost.sum())), "x", color="C3", ms=3, label=label(ax, "lost"))
        ax.set_ylabel("delay [s]")
        ax.set_title(link["name"] if overlaid else f"link {link['name']}", loc="left", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("send time [s]")
    axes[0].legend(loc="upper right", fontsize=8, ncols=3)
    fig.suptitle(f"{scenario}: imposed and measured delays per link")
    return save_figure(fig, out_path)


LATENCY_FLOOR_US = 1.0  # the transport-latency figure's leftmost edge: below it (or negative, clocks apart), drawn at it
LATENCY_POINTS = 400  # where each curve of that figure is evaluated (log-spaced)


def _slower_than(values_us: np.ndarray, grid_us: np.ndarray) -> np.ndarray:
    """The fraction of ``values_us`` above each point of ``grid_us`` (the complementary CDF)."""
    ordered = np.sort(values_us)
    return 1.0 - np.searchsorted(ordered, grid_us, side="right") / len(ordered)


def _latency_label(what: str, values_us: np.ndarray) -> str:
    return f"{what}: median {np.median(values_us):.3g} us, p99 {np.percentile(values_us, 99):.3g} us"


def plot_transport_latency(links: list[dict], scenario: str, out_path: pathlib.Path,
                           to_taken: bool = False, process_of: dict[int, str] | None = None,
                           held_steps: int = 1) -> pathlib.Path:
    """The wall-clock latency of the s_j messages (receiver HLC minus sender HLC), as the fraction
    of messages slower than x, on log axes: the median is where a curve crosses 0.5, the p99 where
    it crosses 0.01, and a tail of a few messages in a million stays visible beside a swarm's
    millions. Up to MAX_PANELS links a curve each; beyond, the messages between processes in one,
    the slowest link (by p99) named, and - where ``process_of`` (follower id -> its process, from
    processes.json) puts both ends of a link in one process - the messages that never left their
    process in a curve of their own (with 100 followers a process, nearly all of them: a
    histogram of everything showed a spike at 0 and nothing else). ``to_taken``: the receivers
    stamped a message when they took it, not when it came (a two-phase run); ``held_steps``: the
    run's held Slidings (docs/PROTOCOL.md), whose steps' s_i share their put's one latency."""
    fig = new_figure()
    ax = fig.subplots()
    finite = [(link, np.asarray(link["transport_latency_s"], dtype=float)) for link in links]
    finite = [(link, v[np.isfinite(v)] * 1e6) for link, v in finite]
    measured = [link for link, v in finite if len(v)]
    values = [v for _, v in finite if len(v)]
    process_of = process_of or {}

    def shared(link: dict) -> bool:
        ends = [process_of.get(link.get(end, -1)) for end in ("from", "to")]
        return ends[0] is not None and ends[0] == ends[1]

    within = [shared(link) for link in measured]
    drawn: list[int] = []  # the messages of each curve
    left = LATENCY_FLOOR_US
    if values:
        top = max(float(max(np.max(v) for v in values)), LATENCY_FLOOR_US * 10.0)
        above = [v[v > LATENCY_FLOOR_US] for v in values]
        lows = [float(np.percentile(v, 0.5)) for v in above if len(v)]
        left = max(LATENCY_FLOOR_US, 10.0 ** np.floor(np.log10(min(lows)))) if lows else LATENCY_FLOOR_US
        top = max(top, left * 10.0)
        grid = np.geomspace(left, top, LATENCY_POINTS)

        def curve(v: np.ndarray, label: str, **style) -> None:
            drawn.append(len(v))
            ax.step(grid, _slower_than(np.maximum(v, left), grid), where="post", label=label, **style)

        def off_axis(v: np.ndarray) -> str:
            return " (left of the axis)" if np.percentile(v, 99) < left else ""

        if len(values) > MAX_PANELS:
            wire = [v for v, inside in zip(values, within) if not inside]
            local = [v for v, inside in zip(values, within) if inside]
            if wire:
                named = [link["name"] for link, inside in zip(measured, within) if not inside]
                p99 = [float(np.percentile(v, 99)) for v in wire]
                slowest = int(np.argmax(p99))
                what = f"all {len(wire)} links" if not local else f"{len(wire)} links between processes"
                curve(np.concatenate(wire), _latency_label(what, np.concatenate(wire)), color="C0", lw=1.6)
                curve(wire[slowest], f"slowest link {named[slowest]}: p99 {p99[slowest]:.3g} us", color="C3", lw=1.2)
            if local:
                inside = np.concatenate(local)
                what = f"{len(local)} links within a process (never on the wire)"
                curve(inside, _latency_label(what, inside) + off_axis(inside), color="0.45", lw=1.2, ls="--")
        else:
            for link, v, inside in zip(measured, values, within):
                curve(v, link["name"] + (" (within a process)" if inside else "") + off_axis(v), ls="--" if inside else "-")
        for level, name in ((0.5, "median"), (0.01, "p99")):
            ax.axhline(level, color="k", lw=0.6, ls=":")
            ax.annotate(name, (0.0, level), xycoords=("axes fraction", "data"), xytext=(4, 2),
                        textcoords="offset points", ha="left", va="bottom", fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(left, top)
        ax.set_ylim(min(0.5 / max(drawn), 1e-3), 1.5)  # down to the largest curve's slowest message
        ax.legend(fontsize=8, loc="lower left")
    what = "latency to when taken" if to_taken else "transport latency"
    ax.set_xlabel(f"{what} x [us] (below {left:g} us: at the left edge)")
    ax.set_ylabel("fraction of messages slower than x")
    ax.grid(True, which="both", alpha=0.3)
    sent = f"the put that carried them (up to {held_steps} steps' s_i in one)\n" if held_steps > 1 else "their send "
    ax.set_title(f"{scenario}: latency of sliding-variable messages\nfrom {sent}to when taken, at the "
                 "receiver's next State (two phases)" if to_taken else
                 f"{scenario}: latency of sliding-variable messages, sender to receiver")
    return save_figure(fig, out_path)


def followers_by_process(run_dir: pathlib.Path) -> dict[int, str] | None:
    """Follower id -> the agent process that ran it, from the run's processes.json (None where it is
    absent or older than its ``followers``: a swarm started by hand)."""
    try:
        table = json.loads((run_dir / "processes.json").read_text()).get("followers")
        return {int(fid): role for role, group in table.items() for fid in group}
    except (OSError, ValueError, TypeError, AttributeError):  # absent, older, or not ours
        return None


def plot_comparison(runs: list[tuple[str, dict]], out_path: pathlib.Path) -> pathlib.Path:
    """|e_i1| of several runs, one panel per follower (the analogue of the paper's Figure 2)."""
    ids = runs[0][1]["follower_ids"]
    fig = new_figure((9.0, 2.4 * len(ids)))
    axes = fig.subplots(len(ids), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, fid) in enumerate(zip(axes, ids)):
        for k, (label, data) in enumerate(runs):
            if i >= data["q"].shape[1]:
                continue
            error = np.linalg.norm(data["q"][:, i] - data["q_des"][:, i], axis=1)
            ax.semilogy(data["t"], np.maximum(error, LOG_FLOOR), color=f"C{k}", label=label)
        tolerance = runs[0][1].get("tolerance_m")
        if tolerance:
            ax.axhline(tolerance, color="k", ls="--", lw=0.8)
        ax.set_ylabel("|e1| [m]")
        ax.set_title(f"follower {fid}", loc="left", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("position tracking error")
    return save_figure(fig, out_path)


# The paper's Figures 2-4 and our sliding-variable analogue: (quantity, symbol, unit, title).
PAPER_FIGURES = {
    "position": (lambda d: d["q"] - d["q_des"], "e_{i1}", "m", "position tracking error (cf. the paper's Fig. 2)"),
    "velocity": (lambda d: d["v"] - d["v_des"], "e_{i2}", "m/s", "velocity tracking error (cf. Fig. 3)"),
    "thrust": (lambda d: d["u"], "u_i", "N", "thrust (cf. Fig. 4)"),
    "sliding": (lambda d: d["s"], "s_i", "m", "sliding variable (13)"),
}


def plot_paper_style(runs: list[tuple[str, dict]], quantity: str, out_path: pathlib.Path) -> pathlib.Path:
    """The paper's layout: one panel per follower (rows) and run (columns, e.g. law (14) and
    law (43)), each with the x, y, z components on linear axes in SI units."""
    values_of, symbol, unit, title = PAPER_FIGURES[quantity]
    ids = runs[0][1]["follower_ids"]
    fig = new_figure((4.5 * len(runs) + 1.0, 2.3 * len(ids) + 0.6))
    axes = fig.subplots(len(ids), len(runs), sharex=True, squeeze=False)
    for col, (label, data) in enumerate(runs):
        values = values_of(data)
        for row, fid in enumerate(ids):
            ax = axes[row, col]
            if row < values.shape[1]:
                for k, axis in enumerate(AXIS_NAMES):
                    ax.plot(data["t"], values[:, row, k], color=f"C{k}", lw=1.0, label=axis)
            if quantity == "thrust" and data.get("thrust_limit_n"):
                for sign in (1, -1):
                    ax.axhline(sign * data["thrust_limit_n"], color="k", ls="--", lw=0.6)
            ax.set_title(f"({chr(97 + row * len(runs) + col)}) follower {fid}, {label}", loc="left", fontsize=8)
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(f"${symbol}$ [{unit}]")
    axes[0, 0].legend(fontsize=8, ncols=3, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    return save_figure(fig, out_path)


def wrapped_label(run_dir: pathlib.Path, data: dict) -> str:
    """The run's label (``run_label``; its results' scenario name without a scenario.toml) broken
    into lines a figure's title can hold."""
    import textwrap

    label = run_label(run_dir) or data["scenario"]
    return textwrap.fill(label, width=LABEL_WIDTH, break_long_words=False, break_on_hyphens=False)


def compare_runs(run_dirs: list[pathlib.Path], out_path: pathlib.Path) -> list[pathlib.Path]:
    """|e_i1| of the runs together (log, ``out_path``) and, beside it, the paper-style figures
    compare_position/velocity/thrust/sliding.png (one column per run)."""
    runs = []
    for run_dir in run_dirs:
        data = read_results(pathlib.Path(run_dir) / "results.h5")
        data["scenario"] = wrapped_label(pathlib.Path(run_dir), data)
        runs.append((f"{pathlib.Path(run_dir).name} ({data['scenario']})", data))
    out_path = pathlib.Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    paths = [plot_comparison(runs, out_path)]
    short = [(data["scenario"], data) for _, data in runs]
    for quantity in PAPER_FIGURES:
        paths.append(plot_paper_style(short, quantity, out_path.with_name(f"{out_path.stem}_{quantity}.png")))
    if all(_has_effort(data) for _, data in runs):
        paths.append(plot_effort_comparison(runs, out_path.with_name(f"{out_path.stem}_effort.png")))
    return paths


def plot_effort_comparison(runs: list[tuple[str, dict]], out_path: pathlib.Path) -> pathlib.Path:
    """The formation's delta-v (the sum over its followers) against time, one line per run."""
    fig = new_figure()
    ax = fig.subplots()
    for n, (label, data) in enumerate(runs):
        total = _delta_v_spent(data).sum(axis=1)
        ax.plot(data["t"], total, color=_follower_color(n),
                label=f"{label}: {total[-1]:.4g} m/s" if len(total) else label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("delta-v spent by the formation [m/s]")
    ax.set_title("effort")
    ax.legend(fontsize=7)
    return save_figure(fig, out_path)


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------

def plot_realtime(realtime: dict, scenario: str, out_path: pathlib.Path) -> pathlib.Path:
    """Real-time mode: each follower's control latency (State(k) out -> Control(k) in, wall
    clock) against the deadline, and its deadline misses per span of simulated time."""
    fig = new_figure()
    latency_ax, miss_ax = fig.subplots(1, 2)
    edges = np.asarray(realtime["latency_histogram"]["edges_s"]) * 1e3
    ids = list(realtime["followers"])
    for n, (fid, counts) in enumerate(zip(ids, realtime["latency_histogram"]["counts"])):
        counts = np.asarray(counts, dtype=float)
        if counts.any():
            latency_ax.stairs(counts, edges, color=_follower_color(n), label=f"follower {fid}")
        misses = np.asarray(realtime["misses_per_bucket"][n])
        miss_ax.stairs(misses, np.arange(len(misses) + 1.0) * realtime["miss_bucket_s"], color=_follower_color(n),
                       label=f"follower {fid}: {int(misses.sum())}")
    latency_ax.axvline(realtime["deadline_s"] * 1e3, color="k", linestyle="--", label="deadline")
    latency_ax.set_xscale("log")
    lo = max(edges[0], 1e-2)
    latency_ax.set_xlim(lo, max(realtime["deadline_s"] * 1e3 * 3, lo * 10))
    latency_ax.set_xlabel("control latency [ms]")
    latency_ax.set_ylabel("controls")
    latency_ax.legend(fontsize=8)
    latency_ax.grid(True, alpha=0.3)
    miss_ax.set_xlabel("simulated time [s]")
    miss_ax.set_ylabel(f"deadline misses per {realtime['miss_bucket_s']:g} s")
    miss_ax.legend(fontsize=8)
    miss_ax.grid(True, alpha=0.3)
    fig.suptitle(f"{scenario}: real time x{realtime['factor']:g}, {realtime['deadline_misses']} misses "
                 f"({100 * realtime['miss_fraction']:.3g} %), plant start lag max {1e3 * realtime['max_start_lag_s']:.1f} ms")
    return save_figure(fig, out_path)


def make_figures(run_dir: str | pathlib.Path, progress: bool = False) -> list[pathlib.Path]:
    """Write the run's figures into ``run_dir/figures/``; return their paths. ``progress``: a bar
    on stderr naming the figure being drawn (on a terminal only). Each PNG is written whole or
    not at all, so an interrupted call leaves the figures drawn so far and no broken file."""
    from tqdm import tqdm

    run_dir = pathlib.Path(run_dir)
    figures_dir = run_dir / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    with tqdm(total=1, unit="figure", desc="figures: reading results", disable=None if progress else True,
              leave=False, file=sys.stderr, dynamic_ncols=True) as bar:
        data = read_results(run_dir / "results.h5")
        data["scenario"] = wrapped_label(run_dir, data)  # every title names the run: scenario, law, what differs
        summary_path = run_dir / "summary.json"
        try:
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        except ValueError:
            summary = {}
        data["marks"] = event_marks(summary)
        data["desired_orbits"] = desired_orbits(run_dir)
        links = _read_links(run_dir / "results.h5")
        with h5py.File(run_dir / "results.h5", "r") as f:
            dt_s = float(f.attrs.get("dt_s", 0.0))
        drawn = [(name, lambda path, plot=plot: plot(data, path)) for name, plot in (
            ("position_error", plot_position_error), ("velocity_error", plot_velocity_error), ("thrust", plot_thrust),
            ("formation_3d", plot_formation_3d), ("sliding", plot_sliding))]
        from sff.scenarios.report.safety_figure import plot_min_distance  # it draws with this module's helpers

        drawn.append(("min_distance", lambda path: plot_min_distance(data, summary.get("safety"), path)))
        if all(name in data for name in NETWORK_DATASETS):
            drawn.append(("network", lambda path: plot_network(data, path)))
        if _has_effort(data):
            drawn.append(("effort", lambda path: plot_effort(data, path)))
        if all(name in data for name in ESTIMATE_DATASETS):
            drawn.append(("navigation", lambda path: plot_navigation(data, path)))
        if links:
            if any(np.nanmax(np.asarray(link["imposed_delay_s"]), initial=0.0) > 0.0 for link in links):
                # only where there are delays (six panels of zeros said nothing)
                drawn.append(("network_delays", lambda path: plot_link_delays(links, dt_s, data["scenario"], path)))
            else:
                (figures_dir / "network_delays.png").unlink(missing_ok=True)
            to_taken = summary.get("transport_latency_to") == TAKEN
            process_of = followers_by_process(run_dir)
            held_steps = int(summary.get("sliding_hold_steps", 1))  # docs/PROTOCOL.md, "Held Slidings"
            drawn.append(("transport_latency", lambda path: plot_transport_latency(links, data["scenario"], path,
                                                                                   to_taken, process_of, held_steps)))
        if summary.get("realtime"):
            drawn.append(("realtime", lambda path: plot_realtime(summary["realtime"], data["scenario"], path)))
        bar.reset(total=len(drawn))
        paths = []
        for name, draw in drawn:
            bar.set_description(f"figures: {name}")
            paths.append(draw(figures_dir / f"{name}.png"))
            bar.update()
    return paths
