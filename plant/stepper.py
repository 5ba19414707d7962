"""One compiled step of the plant: thrust limit, record the step, integrate (1) to the next.

The plant calls this once per step with the controls of all followers. Doing the thrust limit,
the desired motion for the record, the journal record and the RK4 step in one call into
compiled code keeps the plant's own work far below the cost of its messages.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit

from plant.desired import DesiredMotion, desired_motion
from plant.dynamics import THRUST_LIMIT_MODES, RelativeDynamics, acceleration_kernel, rk4_kernel, saturate_kernel
from plant.recorder import record_width, write_record

# The parameter vector of the compiled step: one definition, the offsets derived from it.
PARAMETERS = (("limit", 1), ("mode", 1), ("mean_motion", 1), ("radius", 1), ("mu", 1), ("disturbance", 1),
              ("leader_acc", 3))
OFFSETS = {name: sum(size for _, size in PARAMETERS[:n]) for n, (name, _) in enumerate(PARAMETERS)}
PARAMETER_SIZE = sum(size for _, size in PARAMETERS)
LIMIT, MODE, MEAN_MOTION, RADIUS, MU, DISTURBANCE, LEADER_ACC = (OFFSETS[name] for name, _ in PARAMETERS)

_desired_motion = njit(cache=True)(desired_motion)  # the agents' own formula, compiled


@njit(cache=True)
def _desired_states(t, n, desired):
    """q_d, q_d', q_d'' of every follower (rows of desired: kind_is_pco, rho_m, phase_rad, offset_m)."""
    count = desired.shape[1]
    q_d = np.empty((count, 3))
    v_d = np.empty((count, 3))
    a_d = np.empty((count, 3))
    for i in range(count):
        m = _desired_motion(t, n, desired[0, i] > 0.5, desired[1, i], desired[2, i], desired[3, i])
        q_d[i, 0], q_d[i, 1], q_d[i, 2] = m[0], m[1], m[2]
        v_d[i, 0], v_d[i, 1], v_d[i, 2] = m[3], m[4], m[5]
        a_d[i, 0], a_d[i, 1], a_d[i, 2] = m[6], m[7], m[8]
    return q_d, v_d, a_d


@njit(cache=True)
def _plant_step(step, t, dt, q, v, command, sliding, network_output, weights_norm, nn_active, record, p, inv_mass,
                desired):
    n, r, mu, w = p[MEAN_MOTION], p[RADIUS], p[MU], p[DISTURBANCE]
    leader_acc = p[LEADER_ACC : LEADER_ACC + 3]
    thrust = saturate_kernel(command, p[LIMIT], int(p[MODE]))  # |u_i| <= u_max
    q_d, v_d, a_d = _desired_states(t, n, desired)
    f_true = np.empty_like(q)  # F_i = f_i + w_i of (3)-(4): e_i2' without u_i / m_f
    acceleration_kernel(t, q, v, np.zeros_like(q), inv_mass, n, r, mu, w, leader_acc, f_true)
    f_true -= a_d
    write_record(record, step, t, q, v, q_d, v_d, thrust, command, sliding, f_true, network_output, weights_norm,
                  nn_active)
    return rk4_kernel(t, dt, q, v, thrust, inv_mass, n, r, mu, w, p[LEADER_ACC : LEADER_ACC + 3])  # (1), ZOH thrust


class PlantStepper:
    def __init__(self, dynamics: RelativeDynamics, desired: list[DesiredMotion], limit_n: float, mode: str) -> None:
        self.dynamics = dynamics
        self.inv_mass = dynamics.inv_mass
        p = np.zeros(PARAMETER_SIZE)
        p[[LIMIT, MODE, MEAN_MOTION, RADIUS, MU, DISTURBANCE]] = [
            limit_n, THRUST_LIMIT_MODES[mode], dynamics.n_rad_s, dynamics.orbit.radius_m, dynamics.orbit.mu_m3_s2,
            dynamics.disturbance_amplitude_m_s2]
        p[LEADER_ACC : LEADER_ACC + 3] = dynamics.leader_acceleration_m_s2
        self.parameters = p
        self.desired = np.array([[float(d.kind_is_pco), d.rho_m, d.phase_rad, d.offset_m] for d in desired]).T.copy()

    def warm_up(self, n_followers: int) -> None:
        """Compile (or load from numba's cache) the step before the run starts."""
        zeros = np.zeros((n_followers, 3))
        self.step(0, 0.0, 1e-3, zeros, zeros, zeros, zeros, zeros, np.zeros(n_followers), np.zeros(n_followers, dtype=np.int8),
                  np.zeros(record_width(n_followers)))

    def step(self, k: int, t: float, dt: float, q: np.ndarray, v: np.ndarray, command: np.ndarray,
             sliding: np.ndarray, network_output: np.ndarray, weights_norm: np.ndarray, nn_active: np.ndarray,
             record: np.ndarray):
        """Write step k's record (state, desired state, thrust, agents' values) into ``record``
        and return the state at step k + 1."""
        return _plant_step(float(k), t, dt, q, v, command, sliding, network_output, weights_norm, nn_active, record,
                           self.parameters,
                           self.inv_mass, self.desired)


def numeric_core_is_cached() -> bool:
    """Whether numba's on-disk cache holds the compiled step (else the first run compiles it,
    which takes tens of seconds on a small machine)."""
    try:
        return Path(_plant_step._cache._cache_file._index_path).exists()
    except AttributeError:  # numba's cache layout is not public; if it moves, assume a compile
        return False
