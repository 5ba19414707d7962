"""Nonlinear relative orbital dynamics of N followers about a leader on a circular orbit.

Frame (EQUATIONS.md): rotating with the leader at the mean motion n about +z, origin at the
leader, y radial (the leader sits at R = [0, r, 0] from the Earth's centre), z orbit-normal.
Everything here is plain numpy on arrays shaped (N, 3) and vectorised over followers; nothing
imports the bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Orbit:
    """The leader's circular reference orbit."""

    radius_m: float
    mu_m3_s2: float

    @property
    def mean_motion_rad_s(self) -> float:
        return float(np.sqrt(self.mu_m3_s2 / self.radius_m**3))


def gravity_and_frame_acceleration(
    position_m: np.ndarray, velocity_m_s: np.ndarray, orbit: Orbit
) -> np.ndarray:
    """Right-hand side of (1) without disturbance and thrust, for a circular leader orbit (n' = 0).

    position_m, velocity_m_s: (N, 3). Returns the relative acceleration (N, 3) in m/s^2.
    """
    n = orbit.mean_motion_rad_s
    r = orbit.radius_m
    mu = orbit.mu_m3_s2
    x = position_m[:, 0]
    y = position_m[:, 1]
    z = position_m[:, 2]
    vx = velocity_m_s[:, 0]
    vy = velocity_m_s[:, 1]
    yr = y + r
    d2 = x * x + yr * yr + z * z
    mu_d3 = mu / (d2 * np.sqrt(d2))  # mu / |R + q|^3
    n2 = n * n
    acc = np.empty_like(position_m)
    acc[:, 0] = 2.0 * n * vy + n2 * x - mu_d3 * x  # (1), x
    acc[:, 1] = -2.0 * n * vx + n2 * y - mu_d3 * yr + mu / (r * r)  # (1), y
    acc[:, 2] = -mu_d3 * z  # (1), z
    return acc


def paper_disturbance(time_s: float, n_followers: int, amplitude_m_s2: float, n_rad_s: float) -> np.ndarray:
    """The example's disturbance w_i = A (sin nt, cos 2nt, sin 3nt), the same for every follower.

    The paper prints 0.001 mN; with m_f = 1 kg that is A = 1e-6 m/s^2 (EQUATIONS.md, units).
    """
    w = amplitude_m_s2 * np.array(
        [np.sin(n_rad_s * time_s), np.cos(2.0 * n_rad_s * time_s), np.sin(3.0 * n_rad_s * time_s)]
    )
    return np.broadcast_to(w, (n_followers, 3))


def saturate_thrust(thrust_n: np.ndarray, limit_n: float, mode: str) -> np.ndarray:
    """Apply |u| <= u_max: per axis (thruster-like clip, the default) or by the vector's norm."""
    if mode == "per_axis":
        return np.clip(thrust_n, -limit_n, limit_n)
    if mode == "norm":
        norm = np.linalg.norm(thrust_n, axis=1, keepdims=True)
        scale = np.minimum(1.0, limit_n / np.maximum(norm, np.finfo(float).tiny))
        return thrust_n * scale
    raise ValueError(f"thrust limit mode must be 'per_axis' or 'norm', not {mode!r}")


class RelativeDynamics:
    """The plant's equations of motion (1) with disturbance and zero-order-hold thrust.

    Integrates the stacked state (q, q') of all followers with classic fourth-order Runge-Kutta:
    the thrust is held constant over a step, the disturbance is evaluated at each stage's time.
    """

    def __init__(
        self,
        orbit: Orbit,
        mass_kg: np.ndarray,
        disturbance_amplitude_m_s2: float = 0.0,
        leader_thrust_n: np.ndarray | None = None,
        leader_mass_kg: float = 1.0,
    ) -> None:
        self.orbit = orbit
        self.n_rad_s = orbit.mean_motion_rad_s
        self.inv_mass = 1.0 / np.asarray(mass_kg, dtype=float).reshape(-1, 1)
        self.n_followers = self.inv_mass.shape[0]
        self.disturbance_amplitude_m_s2 = float(disturbance_amplitude_m_s2)
        lt = np.zeros(3) if leader_thrust_n is None else np.asarray(leader_thrust_n, dtype=float)
        self.leader_acceleration_m_s2 = lt / float(leader_mass_kg)  # - u_l / m_l in (1)

    def disturbance(self, time_s: float) -> np.ndarray:
        if self.disturbance_amplitude_m_s2 == 0.0:
            return np.zeros((self.n_followers, 3))
        return paper_disturbance(time_s, self.n_followers, self.disturbance_amplitude_m_s2, self.n_rad_s)

    def acceleration(self, time_s: float, q: np.ndarray, v: np.ndarray, thrust_n: np.ndarray) -> np.ndarray:
        acc = gravity_and_frame_acceleration(q, v, self.orbit)
        acc += thrust_n * self.inv_mass
        acc -= self.leader_acceleration_m_s2
        if self.disturbance_amplitude_m_s2 != 0.0:
            acc += self.disturbance(time_s)
        return acc

    def step(
        self, time_s: float, dt_s: float, q: np.ndarray, v: np.ndarray, thrust_n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of length dt_s from (q, v) at time_s with thrust held constant."""
        half = 0.5 * dt_s
        a1 = self.acceleration(time_s, q, v, thrust_n)
        q2 = q + half * v
        v2 = v + half * a1
        a2 = self.acceleration(time_s + half, q2, v2, thrust_n)
        q3 = q + half * v2
        v3 = v + half * a2
        a3 = self.acceleration(time_s + half, q3, v3, thrust_n)
        q4 = q + dt_s * v3
        v4 = v + dt_s * a3
        a4 = self.acceleration(time_s + dt_s, q4, v4, thrust_n)
        sixth = dt_s / 6.0
        q_next = q + sixth * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v_next = v + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return q_next, v_next
