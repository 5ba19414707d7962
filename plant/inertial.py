"""The inertial plant: the leader and every follower integrated in ECI under the chosen forces.

The relative dynamics (1) assume a circular, unperturbed leader orbit. With perturbations
(``plant.forces``) or an eccentric orbit the plant integrates instead, in the Earth-centred
inertial frame, the leader's state (r_l, v_l) and each follower's offset from it (dr_i = r_i -
r_l, dv_i = v_i - v_l; the offsets keep their precision at a few metres from an orbit of
thousands of kilometres). Every step it expresses the followers in the leader's frame, the
paper's (y radial, z along the orbit normal h = r_l x v_l, x = y x z, pointing back along the
track) rotating with the leader at

    omega = (h / r^2) z_hat + (r a_h / h) y_hat         (a_h: the leader's acceleration along h)

so that q_i = C dr_i and q_i' = C (dv_i - omega x dr_i), with C the rotation from ECI to that
frame. The follower's thrust and the paper's disturbance w_i are given in the leader's frame and
rotated into ECI at each stage of the integrator (held in the leader's frame over the step, as in (1)). For a circular two-body
orbit this is (1) again: ``tests/unit/test_forces.py`` checks the two against each other.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant.forces import BODY_MASS, MU, central_acceleration, perturbing_acceleration


def elements_to_state(mu_m3_s2: float, a_m: float, e: float, i_deg: float, raan_deg: float, argp_deg: float,
                      nu_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """ECI position (m) and velocity (m/s) of classical orbital elements (Vallado algorithm 10, COE2RV)."""
    i, raan, argp, nu = (math.radians(x) for x in (i_deg, raan_deg, argp_deg, nu_deg))
    p = a_m * (1.0 - e * e)
    r_pqw = np.array([math.cos(nu), math.sin(nu), 0.0]) * p / (1.0 + e * math.cos(nu))
    v_pqw = np.array([-math.sin(nu), e + math.cos(nu), 0.0]) * math.sqrt(mu_m3_s2 / p)
    co, so, ci, si, cw, sw = math.cos(raan), math.sin(raan), math.cos(i), math.sin(i), math.cos(argp), math.sin(argp)
    rotation = np.array([
        [co * cw - so * sw * ci, -co * sw - so * cw * ci, so * si],
        [so * cw + co * sw * ci, -so * sw + co * cw * ci, -co * si],
        [sw * si, cw * si, ci],
    ])
    return rotation @ r_pqw, rotation @ v_pqw


@njit(cache=True)
def frame_kernel(r, v, a_normal):
    """C (rows: the frame's x, y, z axes in ECI) and omega in the frame's own components."""
    rn = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    hx, hy, hz = r[1] * v[2] - r[2] * v[1], r[2] * v[0] - r[0] * v[2], r[0] * v[1] - r[1] * v[0]
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    c = np.empty((3, 3))
    c[1, 0], c[1, 1], c[1, 2] = r[0] / rn, r[1] / rn, r[2] / rn  # y: radial
    c[2, 0], c[2, 1], c[2, 2] = hx / hn, hy / hn, hz / hn  # z: orbit normal
    c[0, 0] = c[1, 1] * c[2, 2] - c[1, 2] * c[2, 1]  # x = y cross z
    c[0, 1] = c[1, 2] * c[2, 0] - c[1, 0] * c[2, 2]
    c[0, 2] = c[1, 0] * c[2, 1] - c[1, 1] * c[2, 0]
    omega = np.array([0.0, rn * a_normal / hn, hn / (rn * rn)])
    return c, omega


@njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def leader_acceleration_kernel(t, r, v, env, body, thrust_eci):
    """The leader's ECI acceleration: two-body, the forces, its own thrust / mass."""
    cx, cy, cz = central_acceleration(r, env[MU])
    px, py, pz = perturbing_acceleration(t, r, v, env, body)
    m = body[BODY_MASS]
    return np.array([cx + px + thrust_eci[0] / m, cy + py + thrust_eci[1] / m, cz + pz + thrust_eci[2] / m])


@njit(cache=True)
def _derivatives(t, rl, vl, dr, dv, env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh, inv_mass,
                 disturbance_m_s2, n_rad_s, out_al, out_da):
    """The leader's acceleration and each follower's relative one (dr'' = a_i - a_l). The thrusts and
    the paper's disturbance w = A (sin nt, cos 2nt, sin 3nt) act along the leader's frame at this
    instant (the thrust held in that frame over the step, as in (1))."""
    c, _ = frame_kernel(rl, vl, 0.0)
    al = leader_acceleration_kernel(t, rl, vl, env, leader_body, c.T @ leader_thrust_lvlh)
    out_al[:] = al
    w0 = disturbance_m_s2 * math.sin(n_rad_s * t)
    w1 = disturbance_m_s2 * math.cos(2.0 * n_rad_s * t)
    w2 = disturbance_m_s2 * math.sin(3.0 * n_rad_s * t)
    ri = np.empty(3)
    vi = np.empty(3)
    mu = env[MU]
    for i in range(dr.shape[0]):
        for k in range(3):
            ri[k] = rl[k] + dr[i, k]
            vi[k] = vl[k] + dv[i, k]
        s0 = thrust_lvlh[i, 0] * inv_mass[i] + w0
        s1 = thrust_lvlh[i, 1] * inv_mass[i] + w1
        s2 = thrust_lvlh[i, 2] * inv_mass[i] + w2
        cx, cy, cz = central_acceleration(ri, mu)
        px, py, pz = perturbing_acceleration(t, ri, vi, env, bodies[i])
        out_da[i, 0] = cx + px + s0 * c[0, 0] + s1 * c[1, 0] + s2 * c[2, 0] - al[0]
        out_da[i, 1] = cy + py + s0 * c[0, 1] + s1 * c[1, 1] + s2 * c[2, 1] - al[1]
        out_da[i, 2] = cz + pz + s0 * c[0, 2] + s1 * c[1, 2] + s2 * c[2, 2] - al[2]


@njit(cache=True)
def inertial_rk4_kernel(t, h, rl, vl, dr, dv, env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh, inv_mass,
                        disturbance_m_s2, n_rad_s):
    """One RK4 step of length h of the leader and the offsets, the thrust held in the leader's frame."""
    n = dr.shape[0]
    al1, al2, al3, al4 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    d1, d2, d3, d4 = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    half = 0.5 * h
    args = (env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh, inv_mass, disturbance_m_s2, n_rad_s)
    _derivatives(t, rl, vl, dr, dv, *args, al1, d1)
    rl2, vl2, dr2, dv2 = rl + half * vl, vl + half * al1, dr + half * dv, dv + half * d1
    _derivatives(t + half, rl2, vl2, dr2, dv2, *args, al2, d2)
    rl3, vl3, dr3, dv3 = rl + half * vl2, vl + half * al2, dr + half * dv2, dv + half * d2
    _derivatives(t + half, rl3, vl3, dr3, dv3, *args, al3, d3)
    rl4, vl4, dr4, dv4 = rl + h * vl3, vl + h * al3, dr + h * dv3, dv + h * d3
    _derivatives(t + h, rl4, vl4, dr4, dv4, *args, al4, d4)
    sixth = h / 6.0
    return (rl + sixth * (vl + 2.0 * vl2 + 2.0 * vl3 + vl4), vl + sixth * (al1 + 2.0 * al2 + 2.0 * al3 + al4),
            dr + sixth * (dv + 2.0 * dv2 + 2.0 * dv3 + dv4), dv + sixth * (d1 + 2.0 * d2 + 2.0 * d3 + d4))


@njit(cache=True)
def leader_normal_acceleration(t, rl, vl, env, leader_body, leader_thrust_lvlh):
    """a_h: the leader's acceleration along its orbit normal (the frame's roll rate r a_h / h)."""
    c, _ = frame_kernel(rl, vl, 0.0)
    thrust_eci = c.T @ leader_thrust_lvlh
    al = leader_acceleration_kernel(t, rl, vl, env, leader_body, thrust_eci)
    return al[0] * c[2, 0] + al[1] * c[2, 1] + al[2] * c[2, 2]


@njit(cache=True)
def to_frame_kernel(t, rl, vl, dr, dv, env, leader_body, leader_thrust_lvlh):
    """(q, q') of every follower in the leader's frame, and C, omega there."""
    c, omega = frame_kernel(rl, vl, leader_normal_acceleration(t, rl, vl, env, leader_body, leader_thrust_lvlh))
    q = dr @ c.T
    w_eci = c.T @ omega
    rel = np.empty_like(dv)
    for i in range(dr.shape[0]):
        rel[i] = dv[i] - _cross(w_eci, dr[i])
    return q, rel @ c.T, c, omega


@njit(cache=True)
def from_frame_kernel(t, rl, vl, q, qd, env, leader_body, leader_thrust_lvlh):
    """The ECI offsets (dr, dv) of states given in the leader's frame (the inverse of to_frame_kernel)."""
    c, omega = frame_kernel(rl, vl, leader_normal_acceleration(t, rl, vl, env, leader_body, leader_thrust_lvlh))
    dr = q @ c
    w_eci = c.T @ omega
    dv = qd @ c
    for i in range(dr.shape[0]):
        dv[i] += _cross(w_eci, dr[i])
    return dr, dv


@njit(cache=True)
def inertial_substeps_kernel(t, h, substeps, rl, vl, dr, dv, env, leader_body, bodies, leader_thrust_lvlh,
                             thrust_lvlh, inv_mass, disturbance_m_s2, n_rad_s):
    """``substeps`` RK4 steps of length h from t, the thrust held (zero-order hold)."""
    for s in range(substeps):
        rl, vl, dr, dv = inertial_rk4_kernel(t + s * h, h, rl, vl, dr, dv, env, leader_body, bodies,
                                             leader_thrust_lvlh, thrust_lvlh, inv_mass, disturbance_m_s2, n_rad_s)
    return rl, vl, dr, dv


@njit(cache=True)
def frame_residual_kernel(t, rl, vl, dr, dv, env, leader_body, bodies, leader_thrust_lvlh, disturbance_m_s2, n_rad_s):
    """F_i of (3)-(4) in the inertial plant: each follower's acceleration in the leader's frame without its
    thrust, q'' = C dr'' - 2 omega x q' - omega x (omega x q) - omega' x q (omega' from h' = r a_t and
    r' only: the roll rate's own rate is left out)."""
    n = dr.shape[0]
    q, qd, c, omega = to_frame_kernel(t, rl, vl, dr, dv, env, leader_body, leader_thrust_lvlh)
    al = np.empty(3)
    da = np.empty((n, 3))
    _derivatives(t, rl, vl, dr, dv, env, leader_body, bodies, leader_thrust_lvlh, np.zeros((n, 3)), np.ones(n),
                 disturbance_m_s2, n_rad_s, al, da)
    rn = math.sqrt(rl[0] ** 2 + rl[1] ** 2 + rl[2] ** 2)
    r_dot = (rl[0] * vl[0] + rl[1] * vl[1] + rl[2] * vl[2]) / rn
    a_t = -(al[0] * c[0, 0] + al[1] * c[0, 1] + al[2] * c[0, 2])  # along the track: -x
    h = omega[2] * rn * rn
    omega_dot = np.array([0.0, 0.0, (rn * a_t) / (rn * rn) - 2.0 * h * r_dot / rn**3])
    out = da @ c.T
    for i in range(n):
        out[i] -= 2.0 * _cross(omega, qd[i]) + _cross(omega, _cross(omega, q[i])) + _cross(omega_dot, q[i])
    return out
