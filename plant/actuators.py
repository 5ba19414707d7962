"""The thrusters between a follower's command and the force on its spacecraft, and its propellant.

Per follower, in the order applied to the command u_c of every (control) step:

1. delay: the command of ``delay_steps`` steps ago (zero before the first);
2. the thrust limit (``plant.thrust_limit_n``, per axis or by norm);
3. quantisation: each axis rounded to a multiple of ``quantum_n``;
4. minimum impulse bit: an axis whose impulse |u_k| T over the control period T is below
   ``min_impulse_n_s`` does not fire;
5. magnitude error: scaled by 1 + ``scale_error``;
6. noise: Gaussian, standard deviation ``noise_n``, on every axis that fires;
7. misalignment: rotated by ``misalignment_deg`` about ``misalignment_axis`` (a unit vector drawn
   from the run's seed when not given), the thrusters' mounting error.

The true mass then falls by the propellant of the step, T F / (Isp g0), with F the applied
thrust's norm for a single gimballed engine (``thrust_limit_mode = "norm"``) or the sum of the
axes' magnitudes for three pairs of opposed thrusters (``"per_axis"``). Every follower's random
streams are its own (seeded by the run's seed and its id), so adding a follower changes no
other's draws. The law keeps using its nominal mass (``[[follower]] mass_kg``).
"""

from __future__ import annotations

import math

import numpy as np

from sff.plant.dynamics import saturate_kernel
from sff.plant.settings import MASS_FLOOR, STANDARD_GRAVITY_M_S2, FollowerSettings

NOISE_STREAM, AXIS_STREAM, NAVIGATION_STREAM = 1, 2, 3


def rotation_matrix(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues' rotation about a (non-zero) axis."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * cross + (1.0 - math.cos(angle_rad)) * cross @ cross


def follower_rng(seed: int, follower_id: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, follower_id, stream])


def misalignment(seed: int, follower: FollowerSettings) -> np.ndarray:
    a = follower.actuator
    if a.misalignment_deg == 0.0:
        return np.eye(3)
    axis = a.misalignment_axis
    if axis is None:
        axis = follower_rng(seed, follower.id, AXIS_STREAM).standard_normal(3)
    return rotation_matrix(axis, math.radians(a.misalignment_deg))


class Actuators:
    def __init__(self, followers: tuple[FollowerSettings, ...], seed: int, period_s: float, limit_n: float,
                 mode: str, mode_code: int) -> None:
        n = len(followers)
        a = [f.actuator for f in followers]
        self.period_s = period_s
        self.limit_n, self.mode_code = limit_n, mode_code
        self.l1 = mode == "per_axis"
        self.delay = np.array([x.delay_steps for x in a])
        depth = int(self.delay.max()) + 1 if n else 1
        self.history = np.zeros((depth, n, 3))  # commands of the last steps, by step % depth
        self.quantum = np.array([x.quantum_n for x in a])
        self.min_impulse = np.array([x.min_impulse_n_s for x in a])
        self.scale = 1.0 + np.array([x.scale_error for x in a])
        self.noise = np.array([x.noise_n for x in a])
        self.noise_rngs = [follower_rng(seed, f.id, NOISE_STREAM) if f.actuator.noise_n > 0 else None
                           for f in followers]
        self.rotation = np.array([misalignment(seed, f) for f in followers]).reshape(n, 3, 3)
        self.exhaust_m_s = np.array([np.inf if x.isp_s is None else x.isp_s * STANDARD_GRAVITY_M_S2 for x in a])
        self.mass_kg = np.array([f.true_mass_kg for f in followers], dtype=float)
        self.floor_kg = MASS_FLOOR * self.mass_kg

    @property
    def depletes(self) -> bool:
        return bool(np.isfinite(self.exhaust_m_s).any())

    def apply(self, step: int, command: np.ndarray) -> np.ndarray:
        """The thrust the spacecraft feel in step ``step`` (N, leader's frame) for the commands of the step."""
        depth = len(self.history)
        self.history[step % depth] = command
        delayed = self.history[(step - self.delay) % depth, np.arange(len(command))]
        delayed[step < self.delay] = 0.0
        thrust = saturate_kernel(delayed, self.limit_n, self.mode_code)
        quantised = self.quantum > 0
        if quantised.any():
            q = self.quantum[quantised, None]
            thrust[quantised] = np.round(thrust[quantised] / q) * q
        thrust[np.abs(thrust) * self.period_s < self.min_impulse[:, None]] = 0.0
        thrust *= self.scale[:, None]
        for i, rng in enumerate(self.noise_rngs):
            if rng is not None:
                draw = rng.standard_normal(3) * self.noise[i]
                thrust[i] += np.where(thrust[i] != 0.0, draw, 0.0)
        body = thrust
        if self.depletes:
            magnitude = np.abs(body).sum(axis=1) if self.l1 else np.linalg.norm(body, axis=1)
            self.mass_kg = np.maximum(self.mass_kg - self.period_s * magnitude / self.exhaust_m_s, self.floor_kg)
        return np.einsum("ijk,ik->ij", self.rotation, body)
