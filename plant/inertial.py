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

from sff.plant import check_numba_cache
from sff.plant.forces import BODY_MASS, MU, central_acceleration, perturbing_acceleration

check_numba_cache()  # before any kernel here loads from numba's cache (plant/__init__.py)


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
def _frame_axes(r, v, c):
    """C (rows: the leader's frame's x, y, z in ECI) into c, without allocating."""
    rn = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    hx, hy, hz = r[1] * v[2] - r[2] * v[1], r[2] * v[0] - r[0] * v[2], r[0] * v[1] - r[1] * v[0]
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    c[1, 0], c[1, 1], c[1, 2] = r[0] / rn, r[1] / rn, r[2] / rn
    c[2, 0], c[2, 1], c[2, 2] = hx / hn, hy / hn, hz / hn
    c[0, 0] = c[1, 1] * c[2, 2] - c[1, 2] * c[2, 1]
    c[0, 1] = c[1, 2] * c[2, 0] - c[1, 0] * c[2, 2]
    c[0, 2] = c[1, 0] * c[2, 1] - c[1, 1] * c[2, 0]


@njit(cache=True)
def _packed_rhs(t, y, out, c, ri, vi, bi, env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh, inv_mass,
                disturbance_m_s2, n_rad_s):
    """The derivative of the packed state y ([1 + N, 6]: the leader's r, v, then each follower's dr, dv)
    into out: what ``_derivatives`` computes, with no allocation and no array views (the integrator's
    inner loop; ri, vi, bi are work arrays of 3)."""
    for k in range(3):
        ri[k] = y[0, k]
        vi[k] = y[0, 3 + k]
    _frame_axes(ri, vi, c)
    mu = env[MU]
    m_l = leader_body[BODY_MASS]
    cx, cy, cz = central_acceleration(ri, mu)
    px, py, pz = perturbing_acceleration(t, ri, vi, env, leader_body)
    lt = leader_thrust_lvlh
    al0 = cx + px + (c[0, 0] * lt[0] + c[1, 0] * lt[1] + c[2, 0] * lt[2]) / m_l
    al1 = cy + py + (c[0, 1] * lt[0] + c[1, 1] * lt[1] + c[2, 1] * lt[2]) / m_l
    al2 = cz + pz + (c[0, 2] * lt[0] + c[1, 2] * lt[1] + c[2, 2] * lt[2]) / m_l
    for k in range(3):
        out[0, k] = vi[k]
    out[0, 3], out[0, 4], out[0, 5] = al0, al1, al2
    w0 = disturbance_m_s2 * math.sin(n_rad_s * t)
    w1 = disturbance_m_s2 * math.cos(2.0 * n_rad_s * t)
    w2 = disturbance_m_s2 * math.sin(3.0 * n_rad_s * t)
    r0, r1, r2, v0, v1, v2 = y[0, 0], y[0, 1], y[0, 2], y[0, 3], y[0, 4], y[0, 5]
    for i in range(y.shape[0] - 1):
        j = i + 1
        ri[0], ri[1], ri[2] = r0 + y[j, 0], r1 + y[j, 1], r2 + y[j, 2]
        vi[0], vi[1], vi[2] = v0 + y[j, 3], v1 + y[j, 4], v2 + y[j, 5]
        bi[0], bi[1], bi[2] = bodies[i, 0], bodies[i, 1], bodies[i, 2]
        out[j, 0], out[j, 1], out[j, 2] = y[j, 3], y[j, 4], y[j, 5]
        s0 = thrust_lvlh[i, 0] * inv_mass[i] + w0
        s1 = thrust_lvlh[i, 1] * inv_mass[i] + w1
        s2 = thrust_lvlh[i, 2] * inv_mass[i] + w2
        cx, cy, cz = central_acceleration(ri, mu)
        px, py, pz = perturbing_acceleration(t, ri, vi, env, bi)
        out[j, 3] = cx + px + s0 * c[0, 0] + s1 * c[1, 0] + s2 * c[2, 0] - al0
        out[j, 4] = cy + py + s0 * c[0, 1] + s1 * c[1, 1] + s2 * c[2, 1] - al1
        out[j, 5] = cz + pz + s0 * c[0, 2] + s1 * c[1, 2] + s2 * c[2, 2] - al2


@njit(cache=True)
def _axpy(out, y, a, k):
    """out = y + a k, element by element."""
    for i in range(y.shape[0]):
        for j in range(6):
            out[i, j] = y[i, j] + a * k[i, j]


@njit(cache=True)
def _to_eci(c, x):
    """C^T x: a vector of the leader's frame in ECI."""
    return np.array([c[0, 0] * x[0] + c[1, 0] * x[1] + c[2, 0] * x[2], c[0, 1] * x[0] + c[1, 1] * x[1] + c[2, 1] * x[2],
                     c[0, 2] * x[0] + c[1, 2] * x[1] + c[2, 2] * x[2]])


@njit(cache=True)
def leader_normal_acceleration(t, rl, vl, env, leader_body, leader_thrust_lvlh):
    """a_h: the leader's acceleration along its orbit normal (the frame's roll rate r a_h / h)."""
    c = np.empty((3, 3))
    _frame_axes(rl, vl, c)
    al = leader_acceleration_kernel(t, rl, vl, env, leader_body, _to_eci(c, leader_thrust_lvlh))
    return al[0] * c[2, 0] + al[1] * c[2, 1] + al[2] * c[2, 2]


@njit(cache=True)
def to_frame_kernel(t, rl, vl, dr, dv, env, leader_body, leader_thrust_lvlh):
    """(q, q') of every follower in the leader's frame, and C, omega there."""
    c, omega = frame_kernel(rl, vl, leader_normal_acceleration(t, rl, vl, env, leader_body, leader_thrust_lvlh))
    w = _to_eci(c, omega)
    n = dr.shape[0]
    q = np.empty((n, 3))
    qd = np.empty((n, 3))
    for i in range(n):
        # the relative velocity seen in the rotating frame: dv - omega x dr
        rel0 = dv[i, 0] - (w[1] * dr[i, 2] - w[2] * dr[i, 1])
        rel1 = dv[i, 1] - (w[2] * dr[i, 0] - w[0] * dr[i, 2])
        rel2 = dv[i, 2] - (w[0] * dr[i, 1] - w[1] * dr[i, 0])
        for k in range(3):
            q[i, k] = c[k, 0] * dr[i, 0] + c[k, 1] * dr[i, 1] + c[k, 2] * dr[i, 2]
            qd[i, k] = c[k, 0] * rel0 + c[k, 1] * rel1 + c[k, 2] * rel2
    return q, qd, c, omega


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
    """``substeps`` classic RK4 steps of length h from t, the thrust held (zero-order hold), on the
    packed state, with the work arrays allocated once."""
    m = dr.shape[0] + 1
    y = np.empty((m, 6))
    y[0, :3], y[0, 3:] = rl, vl
    y[1:, :3], y[1:, 3:] = dr, dv
    k1, k2, k3, k4, tmp = np.empty((m, 6)), np.empty((m, 6)), np.empty((m, 6)), np.empty((m, 6)), np.empty((m, 6))
    c, ri, vi, bi = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3)
    half, sixth = 0.5 * h, h / 6.0
    for s in range(substeps):
        ts = t + s * h
        _packed_rhs(ts, y, k1, c, ri, vi, bi, env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh, inv_mass,
                    disturbance_m_s2, n_rad_s)
        _axpy(tmp, y, half, k1)
        _packed_rhs(ts + half, tmp, k2, c, ri, vi, bi, env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh,
                    inv_mass, disturbance_m_s2, n_rad_s)
        _axpy(tmp, y, half, k2)
        _packed_rhs(ts + half, tmp, k3, c, ri, vi, bi, env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh,
                    inv_mass, disturbance_m_s2, n_rad_s)
        _axpy(tmp, y, h, k3)
        _packed_rhs(ts + h, tmp, k4, c, ri, vi, bi, env, leader_body, bodies, leader_thrust_lvlh, thrust_lvlh,
                    inv_mass, disturbance_m_s2, n_rad_s)
        for i in range(m):
            for j in range(6):
                y[i, j] += sixth * (k1[i, j] + 2.0 * k2[i, j] + 2.0 * k3[i, j] + k4[i, j])
    return y[0, :3].copy(), y[0, 3:].copy(), y[1:, :3].copy(), y[1:, 3:].copy()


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
