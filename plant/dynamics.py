"""Nonlinear relative orbital dynamics of N followers about a leader on a circular orbit.

Frame (the paper's Section II, (1)): rotating with the leader at the mean motion n about +z, origin at the
leader, y radial (the leader sits at R = [0, r, 0] from the Earth's centre), z orbit-normal.
States are arrays shaped (N, 3); every kernel treats all followers in one call. The kernels are
compiled with numba (cached on disk), so one RK4 step of the whole formation costs about a
microsecond and the plant's physics stays small next to its messaging. Nothing here imports
the bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from sff.plant import check_numba_cache
from sff.plant.desired import mean_motion_rad_s

check_numba_cache()  # before any kernel here loads from numba's cache (plant/__init__.py)

PER_AXIS, BY_NORM = 0, 1
THRUST_LIMIT_MODES = {"per_axis": PER_AXIS, "norm": BY_NORM}


@dataclass(frozen=True)
class CircularOrbit:
    """The leader's circular reference orbit."""

    radius_m: float
    mu_m3_s2: float

    @property
    def mean_motion_rad_s(self) -> float:
        return mean_motion_rad_s(self.mu_m3_s2, self.radius_m)


@njit(cache=True)
def acceleration_kernel(time_s, q, v, thrust_n, inv_mass, n, r, mu, disturbance_m_s2, leader_acc, out):
    """(1) for every follower: gravity and frame terms (n' = 0), thrust/m_f, the disturbance
    w = A (sin nt, cos 2nt, sin 3nt), and minus the leader's thrust acceleration u_l/m_l."""
    n2 = n * n
    mu_r2 = mu / (r * r)
    wx = disturbance_m_s2 * math.sin(n * time_s)
    wy = disturbance_m_s2 * math.cos(2.0 * n * time_s)
    wz = disturbance_m_s2 * math.sin(3.0 * n * time_s)
    for i in range(q.shape[0]):
        x = q[i, 0]
        yr = q[i, 1] + r
        z = q[i, 2]
        d2 = x * x + yr * yr + z * z
        mu_d3 = mu / (d2 * math.sqrt(d2))  # mu / |R + q|^3
        out[i, 0] = 2.0 * n * v[i, 1] + n2 * x - mu_d3 * x + wx + thrust_n[i, 0] * inv_mass[i] - leader_acc[0]
        out[i, 1] = -2.0 * n * v[i, 0] + n2 * q[i, 1] - mu_d3 * yr + mu_r2 + wy + thrust_n[i, 1] * inv_mass[i] - leader_acc[1]
        out[i, 2] = -mu_d3 * z + wz + thrust_n[i, 2] * inv_mass[i] - leader_acc[2]


@njit(cache=True)
def rk4_kernel(time_s, dt_s, q, v, thrust_n, inv_mass, n, r, mu, disturbance_m_s2, leader_acc):
    """Classic fourth-order Runge-Kutta over one step, thrust held (zero-order hold)."""
    half = 0.5 * dt_s
    a1 = np.empty_like(q)
    a2 = np.empty_like(q)
    a3 = np.empty_like(q)
    a4 = np.empty_like(q)
    acceleration_kernel(time_s, q, v, thrust_n, inv_mass, n, r, mu, disturbance_m_s2, leader_acc, a1)
    q2 = q + half * v
    v2 = v + half * a1
    acceleration_kernel(time_s + half, q2, v2, thrust_n, inv_mass, n, r, mu, disturbance_m_s2, leader_acc, a2)
    q3 = q + half * v2
    v3 = v + half * a2
    acceleration_kernel(time_s + half, q3, v3, thrust_n, inv_mass, n, r, mu, disturbance_m_s2, leader_acc, a3)
    q4 = q + dt_s * v3
    v4 = v + dt_s * a3
    acceleration_kernel(time_s + dt_s, q4, v4, thrust_n, inv_mass, n, r, mu, disturbance_m_s2, leader_acc, a4)
    sixth = dt_s / 6.0
    q_next = q + sixth * (v + 2.0 * v2 + 2.0 * v3 + v4)
    v_next = v + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return q_next, v_next


@njit(cache=True)
def saturate_kernel(thrust_n, limit_n, mode):
    out = np.empty_like(thrust_n)
    for i in range(thrust_n.shape[0]):
        if mode == PER_AXIS:
            for k in range(3):
                out[i, k] = min(limit_n, max(-limit_n, thrust_n[i, k]))
        else:
            norm = math.sqrt(thrust_n[i, 0] ** 2 + thrust_n[i, 1] ** 2 + thrust_n[i, 2] ** 2)
            scale = limit_n / norm if norm > limit_n else 1.0
            for k in range(3):
                out[i, k] = thrust_n[i, k] * scale
    return out


def saturate_thrust(thrust_n: np.ndarray, limit_n: float, mode: str) -> np.ndarray:
    """Apply |u| <= u_max: per axis (thruster-like clip, the default) or by the vector's norm."""
    if mode not in THRUST_LIMIT_MODES:
        raise ValueError(f"thrust limit mode must be 'per_axis' or 'norm', not {mode!r}")
    return saturate_kernel(np.asarray(thrust_n, dtype=np.float64), float(limit_n), THRUST_LIMIT_MODES[mode])


def gravity_and_frame_acceleration(q: np.ndarray, v: np.ndarray, orbit: CircularOrbit) -> np.ndarray:
    """Right-hand side of (1) without disturbance and thrust, for a circular leader orbit."""
    out = np.empty_like(q, dtype=np.float64)
    zeros = np.zeros_like(out)
    acceleration_kernel(0.0, q, v, zeros, np.ones(len(q)), orbit.mean_motion_rad_s, orbit.radius_m,
                  orbit.mu_m3_s2, 0.0, np.zeros(3), out)
    return out


class RelativeDynamics:
    """The plant's equations of motion (1) with the disturbance and zero-order-hold thrust."""

    def __init__(
        self,
        orbit: CircularOrbit,
        mass_kg: np.ndarray,
        disturbance_amplitude_m_s2: float = 0.0,
        leader_thrust_n: np.ndarray | None = None,
        leader_mass_kg: float = 1.0,
    ) -> None:
        self.orbit = orbit
        self.n_rad_s = orbit.mean_motion_rad_s
        self.inv_mass = 1.0 / np.asarray(mass_kg, dtype=np.float64).ravel()
        self.n_followers = len(self.inv_mass)
        self.disturbance_amplitude_m_s2 = float(disturbance_amplitude_m_s2)
        lt = np.zeros(3) if leader_thrust_n is None else np.asarray(leader_thrust_n, dtype=np.float64)
        self.leader_acceleration_m_s2 = lt / float(leader_mass_kg)  # u_l / m_l in (1)

    def acceleration(self, time_s: float, q: np.ndarray, v: np.ndarray, thrust_n: np.ndarray) -> np.ndarray:
        out = np.empty_like(q, dtype=np.float64)
        acceleration_kernel(time_s, q, v, thrust_n, self.inv_mass, self.n_rad_s, self.orbit.radius_m,
                      self.orbit.mu_m3_s2, self.disturbance_amplitude_m_s2, self.leader_acceleration_m_s2, out)
        return out

    def step(
        self, time_s: float, dt_s: float, q: np.ndarray, v: np.ndarray, thrust_n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of length dt_s from (q, v) at time_s with the thrust held constant."""
        return rk4_kernel(time_s, dt_s, q, v, thrust_n, self.inv_mass, self.n_rad_s, self.orbit.radius_m,
                    self.orbit.mu_m3_s2, self.disturbance_amplitude_m_s2, self.leader_acceleration_m_s2)
