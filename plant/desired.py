"""Desired relative trajectories q_id(t) and their first two derivatives (Assumption 1).

A leaf module: plain Python and ``math``, so that an agent process can evaluate its own desired
motion without numpy or numba, and the plant's compiled step can compile the same function.

The paper's Table 2 is missing from its text, so the shipped scenarios use closed natural
motions of the linearised dynamics in the paper's frame (y radial, z normal, x = y cross z, which
points against the motion):

* ``pco`` - projected circular orbit of radius rho (the paper leaves the trajectories open)::

      x = -rho cos(n t + phi),  y = rho/2 sin(n t + phi),  z = rho sin(n t + phi)

* ``along_track`` - a fixed station at ``offset_m`` along x (an equilibrium of the linearised
  dynamics): q_d = [offset, 0, 0], q_d' = q_d'' = 0.

Both are bounded with bounded derivatives; neither is an exact solution of the nonlinear
dynamics (1), so the network has a small residual F_i to learn even on the desired path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def mean_motion_rad_s(mu_m3_s2: float, radius_m: float) -> float:
    """n = sqrt(mu / r^3), the mean motion of the leader's circular orbit of radius r (the one
    definition: the plant's dynamics, the agents' desired motions and the scenario's checks use it)."""
    return math.sqrt(mu_m3_s2 / radius_m**3)


def desired_motion(time_s, n, kind_is_pco, rho_m, phase_rad, offset_m):
    """(q_d, q_d', q_d'') of one follower at time_s, as 9 floats."""
    if kind_is_pco:
        theta = n * time_s + phase_rad
        c = math.cos(theta)
        s = math.sin(theta)
        rn = rho_m * n
        rnn = rn * n
        return (-rho_m * c, 0.5 * rho_m * s, rho_m * s,
                rn * s, 0.5 * rn * c, rn * c,
                rnn * c, -0.5 * rnn * s, -rnn * s)
    return (offset_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DesiredMotion:
    """One follower's desired motion, from the scenario's ``desired`` table."""

    kind_is_pco: bool
    rho_m: float = 0.0
    phase_rad: float = 0.0
    offset_m: float = 0.0

    @classmethod
    def from_spec(cls, spec: dict) -> DesiredMotion:
        """From a ``desired`` table: kind, rho_m, phase_deg, offset_m."""
        return cls(spec["kind"] == "pco", float(spec.get("rho_m", 0.0)), math.radians(float(spec.get("phase_deg", 0.0))),
                   float(spec.get("offset_m", 0.0)))

    def motion(self, time_s: float, n_rad_s: float) -> tuple:
        return desired_motion(time_s, n_rad_s, self.kind_is_pco, self.rho_m, self.phase_rad, self.offset_m)

    def amplitudes(self, n_rad_s: float) -> tuple[float, float, float]:
        """Upper bounds of |q_d|, |q_d'|, |q_d''| (used to scale the network's inputs)."""
        if self.kind_is_pco:
            return self.rho_m, self.rho_m * n_rad_s, self.rho_m * n_rad_s**2
        return abs(self.offset_m), 0.0, 0.0
