"""Desired relative trajectories q_id(t) and their first two derivatives (Assumption 1).

The paper's Table 2 is missing from its text, so the shipped scenarios use closed natural
motions of the linearised dynamics in the paper's frame (y radial, z normal, x along-track):

* ``pco`` - projected circular orbit of radius rho (EQUATIONS.md, open points)::

      x = -rho cos(n t + phi),  y = rho/2 sin(n t + phi),  z = rho sin(n t + phi)

* ``along_track`` - a fixed station at ``offset_m`` along x (an equilibrium of the linearised
  dynamics): q_d = [offset, 0, 0], q_d' = q_d'' = 0.

Both are bounded with bounded derivatives; neither is an exact solution of the nonlinear
dynamics (1), so the network has a small residual F_i to learn even on the desired path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@njit(cache=True)
def evaluate_desired(time_s, n, kind_is_pco, rho_m, phase_rad, offset_m):
    count = rho_m.shape[0]
    q = np.zeros((count, 3))
    v = np.zeros((count, 3))
    a = np.zeros((count, 3))
    for i in range(count):
        if kind_is_pco[i]:
            rho = rho_m[i]
            theta = n * time_s + phase_rad[i]
            c = math.cos(theta)
            s = math.sin(theta)
            q[i, 0] = -rho * c
            q[i, 1] = 0.5 * rho * s
            q[i, 2] = rho * s
            v[i, 0] = rho * n * s
            v[i, 1] = 0.5 * rho * n * c
            v[i, 2] = rho * n * c
            a[i, 0] = rho * n * n * c
            a[i, 1] = -0.5 * rho * n * n * s
            a[i, 2] = -rho * n * n * s
        else:
            q[i, 0] = offset_m[i]
    return q, v, a


@dataclass(frozen=True)
class DesiredTrajectory:
    """The desired motion of N followers, evaluated together.

    kind_is_pco: (N,) bool; rho_m, phase_rad, offset_m: (N,) floats.
    """

    n_rad_s: float
    kind_is_pco: np.ndarray
    rho_m: np.ndarray
    phase_rad: np.ndarray
    offset_m: np.ndarray

    @classmethod
    def from_specs(cls, n_rad_s: float, specs: list[dict]) -> "DesiredTrajectory":
        """Build from the scenario's ``desired`` tables (dicts with kind, rho_m, phase_deg, offset_m)."""
        kind_is_pco = np.array([s["kind"] == "pco" for s in specs])
        rho_m = np.array([float(s.get("rho_m", 0.0)) for s in specs])
        phase_rad = np.radians([float(s.get("phase_deg", 0.0)) for s in specs])
        offset_m = np.array([float(s.get("offset_m", 0.0)) for s in specs])
        return cls(n_rad_s, kind_is_pco, rho_m, phase_rad, offset_m)

    def subset(self, index: int) -> "DesiredTrajectory":
        """The trajectory of one follower (0-based index), still shaped (1, 3) on evaluation."""
        s = slice(index, index + 1)
        return DesiredTrajectory(
            self.n_rad_s, self.kind_is_pco[s], self.rho_m[s], self.phase_rad[s], self.offset_m[s]
        )

    def evaluate(self, time_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_d, q_d', q_d'' at time_s, each (N, 3)."""
        return evaluate_desired(time_s, self.n_rad_s, self.kind_is_pco, self.rho_m, self.phase_rad, self.offset_m)

    def amplitude(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Upper bounds of |q_d|, |q_d'|, |q_d''| per follower (N,), used to scale the network input."""
        n = self.n_rad_s
        rho = np.where(self.kind_is_pco, self.rho_m, 0.0)
        pos = np.where(self.kind_is_pco, rho, np.abs(self.offset_m))
        return pos, rho * n, rho * n * n
