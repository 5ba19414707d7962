"""Reading a run's results.h5: the digest and the per-follower figures of summary.json."""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

# The recorded time series the digest covers, in this order. Everything in them is a
# deterministic function of the scenario and seed; wall-clock measurements are not included.
# The datasets of plant.recorder.EXTRA_DATASETS count where a run has them (a run without them keeps its digest).
DIGEST_DATASETS = ("t", "q", "v", "q_des", "v_des", "u", "u_cmd", "s", "f_true", "f_hat", "weights_norm", "nn_active",
                   "leader_r_eci_m", "leader_v_eci_m_s", "q_nav", "v_nav", "mass_kg", "thrust_norm_n", "q_est", "v_est",
                   "p_diag", "nees")


class DiskFull(Exception):
    """The run's disk has no room for the next block: the run stops with every written row valid."""


def read_datasets(path: Path, names: tuple[str, ...] = DIGEST_DATASETS) -> dict[str, np.ndarray]:
    import h5py  # here: the launcher writes JSON with this module and reads no HDF5

    with h5py.File(path, "r") as f:
        return {name: f[name][()] for name in names if name in f}


def digest_of(data: dict[str, np.ndarray]) -> str:
    """sha256 over the recorded time series (little-endian, C order, fixed dataset order)."""
    h = hashlib.sha256()
    for name in DIGEST_DATASETS:
        if name in data:
            array = np.ascontiguousarray(data[name])
            h.update(name.encode())
            h.update(str(array.shape).encode())
            h.update(array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes())
    return h.hexdigest()


def settle_time_s(time_s: np.ndarray, error_m: np.ndarray, tolerance_m: float) -> float | None:
    """The time after which error_m stays below tolerance_m, or None if it ends above it."""
    if len(error_m) == 0 or error_m[-1] >= tolerance_m:
        return None
    above = np.nonzero(error_m >= tolerance_m)[0]
    return float(time_s[0]) if len(above) == 0 else float(time_s[above[-1] + 1])


def network_metrics(f_true: np.ndarray, f_hat: np.ndarray, nn_active: np.ndarray) -> dict:
    """How well one follower's network W_i zeta approximated F_i = f_i + w_i (both [K, 3]): the
    RMS of |F_i| and of |F_i - W_i zeta| over the first and the last 10 % of the steps, and the
    fraction of steps with mu_i = 1 (15). Steps in which the follower was gone (NaN) are left out."""
    error = np.linalg.norm(f_true - f_hat, axis=1)
    size = np.linalg.norm(f_true, axis=1)
    tenth = max(1, len(error) // 10)
    return {
        "active_fraction": float(np.mean(nn_active == 1)),
        "f_true_rms_first_m_s2": rms(size[:tenth]),
        "f_true_rms_last_m_s2": rms(size[-tenth:]),
        "error_rms_first_m_s2": rms(error[:tenth]),
        "error_rms_last_m_s2": rms(error[-tenth:]),
    }


def thrust_norm(u: np.ndarray, mean_norm: np.ndarray | None = None) -> np.ndarray:
    """|u| of each step ([..., 3] -> [...]): the recorded step's mean of |u(t)| where the thrust varied
    within the step (``thrust_norm_n``, pulse-width modulation: |mean u| would undercount it), else
    the norm of the thrust held. NaN (nothing applied) counts as zero."""
    return np.nan_to_num(np.linalg.norm(u, axis=-1) if mean_norm is None else mean_norm)


def effort_metrics(u: np.ndarray, dt_s: float, mass_kg, mean_norm: np.ndarray | None = None) -> dict:
    """One follower's effort from its applied thrust u ([K, 3], N, held over each step of dt_s; with PWM
    the step's mean, and ``mean_norm`` [K] the step's mean of |u(t)|) and its true mass (a [K] series,
    or one value): delta-v = sum_k |u_k| / m_k dt (m/s), the total impulse, the propellant burnt (the
    fall of a recorded mass, else unknown), the RMS of |u| and the duty cycle (the fraction of steps
    with any thrust). Steps in which nothing was applied (NaN) count as zero."""
    norm = thrust_norm(u, mean_norm)
    mass = np.broadcast_to(np.asarray(mass_kg, dtype=float), norm.shape)
    series = np.ndim(mass_kg) > 0
    return {
        "delta_v_m_s": float(np.sum(norm / mass) * dt_s) if len(norm) else 0.0,
        "impulse_n_s": float(np.sum(norm) * dt_s),
        "propellant_kg": float(mass[0] - mass[-1]) if series and len(mass) else None,
        "thrust_rms_n": float(np.sqrt(np.mean(norm**2))) if len(norm) else 0.0,
        "duty_cycle": float(np.mean(norm > 0.0)) if len(norm) else 0.0,
    }


NEES_DOF = 6  # the filter's state [q, q']
NEES_BOUNDS_95 = (1.2373442, 14.4493753)  # chi-square, 6 dof: the 2.5 % and 97.5 % points


def rms(values: np.ndarray) -> float | None:
    """The RMS of the finite values (None if there are none)."""
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values**2))) if len(values) else None


def filter_metrics(data: dict[str, np.ndarray], i: int) -> dict:
    """Follower i's navigation filter against the truth: the NEES (normalised estimation error
    squared, 6 dof) - its mean over the run and the fraction of steps within the chi-square 95 %
    bounds (a consistent filter: a mean near 6, about 95 % within) - and the RMS of the estimate's
    position and velocity errors beside the measurement's (steps without an estimate left out)."""
    nees = data["nees"][:, i]
    valid = nees[np.isfinite(nees)]
    lo, hi = NEES_BOUNDS_95
    out = {
        "nees_mean": float(np.mean(valid)) if len(valid) else None,
        "nees_within_95_fraction": float(np.mean((valid >= lo) & (valid <= hi))) if len(valid) else None,
        "steps_with_estimate": int(len(valid)),
        "position_estimate_error_rms_m": rms(np.linalg.norm(data["q_est"][:, i] - data["q"][:, i], axis=1)),
        "velocity_estimate_error_rms_m_s": rms(np.linalg.norm(data["v_est"][:, i] - data["v"][:, i], axis=1)),
    }
    if "q_nav" in data:
        out["position_measurement_error_rms_m"] = rms(np.linalg.norm(data["q_nav"][:, i] - data["q"][:, i], axis=1))
        out["velocity_measurement_error_rms_m_s"] = rms(np.linalg.norm(data["v_nav"][:, i] - data["v"][:, i], axis=1))
    return out


def filter_summary(data: dict[str, np.ndarray]) -> dict | None:
    """The run's navigation filter over every follower and step (None for a run without one)."""
    if "nees" not in data or not len(data["nees"]):
        return None
    valid = data["nees"][np.isfinite(data["nees"])]
    lo, hi = NEES_BOUNDS_95
    return {"dof": NEES_DOF, "nees_bounds_95": list(NEES_BOUNDS_95),
            "nees_mean": float(np.mean(valid)) if len(valid) else None,
            "nees_within_95_fraction": float(np.mean((valid >= lo) & (valid <= hi))) if len(valid) else None}


def divergence_warnings(data: dict[str, np.ndarray], follower_ids: list[int], tolerance_m: float) -> list[str]:
    """After the run: a follower whose position error ended larger than it began, and outside the
    run's tolerance, diverged (one that began on its desired motion and ended micrometres off did not)."""
    if not all(name in data for name in ("q", "q_des")) or len(data["q"]) < 2:
        return []
    error = np.linalg.norm(data["q"] - data["q_des"], axis=2)
    warnings = []
    for i, fid in enumerate(follower_ids):
        valid = error[:, i][np.isfinite(error[:, i])]
        if len(valid) >= 2 and valid[-1] > max(valid[0] * 1.001, tolerance_m):
            warnings.append(f"follower {fid} diverged: |e_i1| grew from {valid[0]:.3g} m to {valid[-1]:.3g} m")
    return warnings


def network_warnings(data: dict[str, np.ndarray], follower_ids: list[int], kappa1: float) -> list[str]:
    """kappa1 >= eps_iM, checked against the run: psi_i (17) must cover the network's approximation
    error |F_ik - (W_i zeta)_k| on every axis while mu_i = 1."""
    if not all(name in data for name in ("f_true", "f_hat", "nn_active")) or not len(data["f_true"]):
        return []
    warnings = []
    for i, fid in enumerate(follower_ids):
        active = data["nn_active"][:, i] == 1
        error = np.abs(data["f_true"][active, i] - data["f_hat"][active, i])
        worst = float(np.nanmax(error)) if error.size else 0.0
        if worst > kappa1:
            warnings.append(f"follower {fid}: the network's approximation error reached {worst:.3g} m/s^2 while "
                            f"mu_i = 1, above kappa1 = {kappa1:g} (psi_i (17) needs kappa1 >= eps_iM)")
    return warnings


def sliding_phase_time_s(from_m: float, to_m: float, surface: dict) -> float:
    """Time the NFTSM surface (13) takes, on s = 0, to bring one axis's |e_i1| from ``from_m`` down to
    ``to_m``: on s = 0, e_i2 = -sig^{q/p}((e_i1 + a sig^{g/h}(e_i1)) / b), so the time is
    the integral of (b / (x + a x^{g/h}))^{q/p} dx over [to_m, from_m] - finite down to 0 because
    q/p < 1 (the finite-time sliding phase of Theorems 1-2)."""
    from scipy.integrate import quad

    if from_m <= to_m:
        return 0.0
    r = surface["q"] / surface["p"]
    a, b, gh = surface["a"], surface["b"], surface["g"] / surface["h"]
    def from_zero(upper: float) -> float:  # quad's "alg" weight is (x - lower)^-r: integrate from 0
        value, _ = quad(lambda x: b**r * (1.0 + a * x ** (gh - 1.0)) ** -r, 0.0, upper, weight="alg", wvar=(-r, 0.0))
        return value

    return float(from_zero(from_m) - from_zero(to_m))


def finite_time_estimate(time_s: np.ndarray, e1: np.ndarray, s: np.ndarray, tolerance_m: float, surface: dict) -> dict:
    """The paper's two phases for one follower ([K, 3] arrays): the measured reaching time (|s_i|
    first below the tolerance) and, from the errors then, the time the surface alone needs to
    bring every axis of e_i1 within tolerance / sqrt(3); their sum is the settle time the
    finite-time analysis predicts (the constants of the paper's bound (7) - eps_i, r1, r2 - are
    not given, so that bound itself cannot be evaluated)."""
    reached = np.flatnonzero(np.linalg.norm(s, axis=1) <= tolerance_m)
    if len(reached) == 0:
        return {"reaching_time_s": None, "sliding_phase_time_s": None, "predicted_settle_time_s": None}
    k = int(reached[0])
    per_axis = tolerance_m / np.sqrt(3.0)
    sliding = max(sliding_phase_time_s(abs(float(x)), per_axis, surface) for x in e1[k])
    return {"reaching_time_s": float(time_s[k]), "sliding_phase_time_s": sliding,
            "predicted_settle_time_s": float(time_s[k]) + sliding}


def follower_metrics(data: dict[str, np.ndarray], follower_ids: list[int], tolerance_m: float,
                     surface: dict | None = None, dt_s: float | None = None,
                     masses_kg: list[float] | None = None) -> list[dict]:
    """Per follower: final errors, settle time, thrust, the effort (given the step dt_s and the true
    masses, or a recorded ``mass_kg``), the network's record and (given the surface's a, b, g, h, p, q)
    the finite-time estimate beside the settle time."""
    t = data["t"]
    out = []
    for i, fid in enumerate(follower_ids):
        entry: dict = {"id": fid}
        if len(t):
            error = np.linalg.norm(data["q"][:, i] - data["q_des"][:, i], axis=1)
            entry["final_position_error_m"] = float(error[-1])
            entry["final_velocity_error_m_s"] = float(np.linalg.norm(data["v"][-1, i] - data["v_des"][-1, i]))
            entry["settle_time_s"] = settle_time_s(t, error, tolerance_m)
            entry["max_thrust_n"] = float(np.max(np.abs(data["u"][:, i])))
            entry["max_thrust_norm_n"] = float(np.max(np.linalg.norm(data["u"][:, i], axis=1)))
            if dt_s is not None and ("mass_kg" in data or masses_kg is not None):
                mass = data["mass_kg"][:, i] if "mass_kg" in data else masses_kg[i]
                entry["effort"] = effort_metrics(data["u"][:, i], dt_s, mass, data["thrust_norm_n"][:, i]
                                                 if "thrust_norm_n" in data else None)
            if "u_cmd" in data:  # what the law asked for, before the plant's thrust limit
                entry["max_command_n"] = float(np.nanmax(np.abs(data["u_cmd"][:, i])))
            if "f_true" in data and "f_hat" in data:
                entry["network"] = network_metrics(data["f_true"][:, i], data["f_hat"][:, i], data["nn_active"][:, i])
            if "nees" in data:
                entry["navigation_filter"] = filter_metrics(data, i)
            if surface is not None:
                entry["finite_time"] = finite_time_estimate(t, data["q"][:, i] - data["q_des"][:, i], data["s"][:, i],
                                                            tolerance_m, surface)
        else:
            entry.update(final_position_error_m=None, final_velocity_error_m_s=None, settle_time_s=None,
                         max_thrust_n=None, max_thrust_norm_n=None)
        out.append(entry)
    return out


def finite_json(value):
    """``value`` with every non-finite float replaced by None (JSON has no inf or NaN: a run that
    blew up still gets a summary, with null where a number has no value)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    if isinstance(value, np.generic):
        return finite_json(value.item())
    return value


def write_json_atomic(path: Path, content: dict) -> None:
    """Write via a temporary file and rename, so a reader never sees half a file."""
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(finite_json(content), indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def summarize(
    data: dict[str, np.ndarray],
    *,
    scenario_name: str,
    follower_ids: list[int],
    dt_s: float,
    tolerance_m: float,
    status: str,
    wall_time_s: float,
    stepping_time_s: float,
    agent_counters: dict[int, dict[str, int]],
    extra: dict | None = None,
    surface: dict | None = None,
    masses_kg: list[float] | None = None,
) -> dict:
    """The content of summary.json, computed from what results.h5 holds (``read_datasets``; {} for
    a run that records nothing)."""
    steps = int(len(data["t"])) if "t" in data else int((extra or {}).get("steps", 0))
    followers = follower_metrics(data, follower_ids, tolerance_m, surface, dt_s, masses_kg) if data else \
        [{"id": i} for i in follower_ids]
    for entry in followers:
        counters = agent_counters.get(entry["id"], {})
        entry["messages_sent"] = counters.get("messages_sent", 0)
        entry["messages_rejected"] = counters.get("messages_rejected", 0)
    converged = bool(data) and steps > 0 and all(
        f["final_position_error_m"] is not None and f["final_position_error_m"] < tolerance_m for f in followers
    )
    summary = {
        "scenario": scenario_name,
        "status": status,
        "n_followers": len(follower_ids),
        "dt_s": dt_s,
        "steps": steps,
        "sim_time_s": steps * dt_s,
        "wall_time_s": wall_time_s,
        "stepping_time_s": stepping_time_s,
        "steps_per_s": steps / stepping_time_s if stepping_time_s > 0 else 0.0,
        "real_time_factor": steps * dt_s / stepping_time_s if stepping_time_s > 0 else 0.0,
        "tolerance_m": tolerance_m,
        "converged": converged,
        "digest": digest_of(data) if data else None,
        "followers": followers,
    }
    navigation_filter = filter_summary(data)
    if navigation_filter is not None:
        summary["navigation_filter"] = navigation_filter
    summary.update(extra or {})
    summary["steps"] = steps
    return summary


def analyse_faults(events: list[dict], data: dict[str, np.ndarray], follower_ids: list[int],
                   tolerance_m: float) -> list[dict]:
    """One entry per executed fault: what was detected when, and (for a restart or a thaw) when
    the follower took part again and how long it took to re-converge."""
    out = []
    for n, e in enumerate(events):
        if e.get("event") != "fault":
            continue
        entry = {k: e.get(k) for k in ("index", "kind", "phase", "follower", "step", "sim_time_s", "executed_wall_time")}
        entry["carried_out"] = e.get("executed_wall_time") is not None
        if "recorded_by" in e:  # the launcher's record of a plant that died (what the plant saw died with it)
            entry["recorded_by"] = e["recorded_by"]
        later = events[n + 1 :]
        executed = e.get("executed_wall_time")
        fid = e.get("follower")
        if e["kind"] in ("kill", "freeze") and e["phase"] == "start":
            # Out from the fault's step by the schedule (``gone``); what the plant itself noticed and
            # when (``detected``) is a wall-clock fact beside it.
            gone = next((x for x in later if x.get("event") == "gone" and x.get("follower") == fid), None)
            if gone is not None:
                entry.update(detected_at_step=gone["step"], policy=gone.get("policy"))
            seen = next((x for x in later if x.get("event") == "detected" and x.get("follower") == fid), None)
            if seen is not None and executed is not None:
                entry.update(detected_after_s=seen["wall_time"] - executed, detected_how=seen["how"])
        if e["kind"] == "restart" or (e["kind"] == "freeze" and e["phase"] == "end"):
            back = next((x for x in later if x.get("event") == "back" and x.get("follower") == fid), None)
            if back is not None:
                entry.update(rejoined_at_step=back["step"], rejoined_at_sim_s=back["sim_time_s"],
                             rejoined_after_s=(back["wall_time"] - executed) if executed is not None else None)
                if data and fid in follower_ids and len(data.get("t", [])):
                    i = follower_ids.index(fid)
                    t = data["t"]
                    after = t >= back["sim_time_s"]
                    error = np.linalg.norm(data["q"][after, i] - data["q_des"][after, i], axis=1)
                    settled = settle_time_s(t[after], error, tolerance_m)
                    entry["reconverged_after_sim_s"] = None if settled is None else settled - back["sim_time_s"]
        out.append(entry)
    return out
