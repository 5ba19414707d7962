"""The perturbing forces of the inertial plant: each a compiled function of one body's state.

Every force is a free function ``force(t_s, r, v, env, body) -> (a_x, a_y, a_z)`` in m/s^2, in
the Earth-centred inertial frame (ECI: the equator and equinox of J2000, the Earth's spin axis
taken as its z; precession and nutation are neglected). ``r`` (m) and ``v`` (m/s) are one body's ECI
position and velocity, ``t_s`` the simulated time since the epoch, ``env`` the run's parameter
vector (the offsets below, filled by ``environment``) and ``body`` the body's own row (``BODY``:
mass and areas). ``perturbing_acceleration`` adds up the forces the scenario's ``[plant.forces]``
switched on; to add a force, write its function here, add it there and give it a key in the
scenario's ``PlantForces`` table.

References: Vallado, *Fundamentals of Astrodynamics and Applications* (4th ed., 2013), and
Montenbruck & Gill, *Satellite Orbits* (2000), cited by section.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime

import numpy as np
from numba import njit

from sff.plant import check_numba_cache
from sff.plant.settings import EARTH_RADIUS_M

check_numba_cache()  # before any kernel here loads from numba's cache (plant/__init__.py)

# -- constants -----------------------------------------------------------------------------------
# Unnormalised zonal coefficients J2..J6 of EGM96 (J_n = -C_n0 sqrt(2n + 1) of the normalised C_n0)
ZONAL_J = (1.08262668e-3, -2.53265649e-6, -1.61962159e-6, -2.27296083e-7, 5.40681239e-7)
EARTH_ROTATION_RAD_S = 7.292115e-5  # the Earth's spin about ECI z (the atmosphere co-rotates)
SOLAR_PRESSURE_N_M2 = 4.56e-6  # solar radiation pressure at 1 AU on an absorbing surface (M&G 3.4)
AU_M = 1.495978707e11
SUN_MU_M3_S2 = 1.32712440018e20
MOON_MU_M3_S2 = 4.902800066e12
TT_MINUS_UTC_S = 69.184  # 37 leap seconds (since 2017) + 32.184 s
J2000_JD = 2451545.0

# Vallado table 8-4, the exponential atmosphere: base altitude (km), density there (kg/m^3), scale height (km)
EXPONENTIAL_ATMOSPHERE = np.array([
    (0, 1.225, 7.249), (25, 3.899e-2, 6.349), (30, 1.774e-2, 6.682), (40, 3.972e-3, 7.554),
    (50, 1.057e-3, 8.382), (60, 3.206e-4, 7.714), (70, 8.770e-5, 6.549), (80, 1.905e-5, 5.799),
    (90, 3.396e-6, 5.382), (100, 5.297e-7, 5.877), (110, 9.661e-8, 7.263), (120, 2.438e-8, 9.473),
    (130, 8.484e-9, 12.636), (140, 3.845e-9, 16.149), (150, 2.070e-9, 22.523), (180, 5.464e-10, 29.740),
    (200, 2.789e-10, 37.105), (250, 7.248e-11, 45.546), (300, 2.418e-11, 53.628), (350, 9.518e-12, 53.298),
    (400, 3.725e-12, 58.515), (450, 1.585e-12, 60.828), (500, 6.967e-13, 63.822), (600, 1.454e-13, 71.835),
    (700, 3.614e-14, 88.667), (800, 1.170e-14, 124.64), (900, 5.245e-15, 181.05), (1000, 3.019e-15, 268.00),
])

# -- the parameter vector env: one definition, the offsets derived from it -------------------------
ENVIRONMENT = (("mu", 1), ("radius", 1), ("zonal_degree", 1), ("zonal_j", 5), ("drag", 1), ("rotating", 1),
               ("density_scale", 1), ("srp", 1), ("shadow", 1), ("sun", 1), ("moon", 1), ("epoch_jd_tt", 1))
_OFFSETS = {name: sum(size for _, size in ENVIRONMENT[:n]) for n, (name, _) in enumerate(ENVIRONMENT)}
ENVIRONMENT_SIZE = sum(size for _, size in ENVIRONMENT)
(MU, RADIUS, ZONAL_DEGREE, ZONAL_J_AT, DRAG, ROTATING, DENSITY_SCALE, SRP, SHADOW, SUN, MOON,
 EPOCH_JD_TT) = (_OFFSETS[name] for name, _ in ENVIRONMENT)
# one body's row: its current mass and its C_d A and C_r A products
BODY = ("mass_kg", "drag_area_m2", "srp_area_m2")
BODY_MASS, BODY_DRAG_AREA, BODY_SRP_AREA = range(len(BODY))


def julian_date_tt(epoch_utc: str) -> float:
    """The Julian date (terrestrial time) of an ISO 8601 UTC instant, e.g. "2026-03-20T12:00:00"."""
    when = datetime.fromisoformat(epoch_utc.replace("Z", "+00:00"))
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    seconds = (when - datetime(2000, 1, 1, 12, tzinfo=UTC)).total_seconds()
    return J2000_JD + (seconds + TT_MINUS_UTC_S) / 86400.0


def environment(mu_m3_s2: float, zonal_degree: int, drag: bool, rotating_atmosphere: bool, srp: bool,
                shadow: bool, sun: bool, moon: bool, epoch_jd_tt: float, density_scale: float = 1.0) -> np.ndarray:
    """The env vector of a run's force model (zonal_degree 0 or 1: no zonal terms)."""
    env = np.zeros(ENVIRONMENT_SIZE)
    env[MU], env[RADIUS], env[ZONAL_DEGREE] = mu_m3_s2, EARTH_RADIUS_M, zonal_degree
    env[ZONAL_J_AT : ZONAL_J_AT + 5] = ZONAL_J
    env[DRAG], env[ROTATING], env[DENSITY_SCALE] = float(drag), float(rotating_atmosphere), density_scale
    env[SRP], env[SHADOW], env[SUN], env[MOON], env[EPOCH_JD_TT] = float(srp), float(shadow), float(sun), \
        float(moon), epoch_jd_tt
    return env


# -- the forces ----------------------------------------------------------------------------------
@njit(cache=True)
def zonal_acceleration(t_s, r, v, env, body):
    """Zonal harmonics J2..J_degree of the Earth's gravity (Vallado 8.6.1; M&G 3.2):

        a = sum_n J_n mu R^n / r^(n+2) [ ((n+1) P_n(u) + u P_n'(u)) r_hat - P_n'(u) z_hat ],  u = z / r

    the gradient of U = -mu/r sum_n J_n (R/r)^n P_n(u), with the Legendre polynomials P_n and
    their derivatives by recursion ((n+1) P_{n+1} = (2n+1) u P_n - n P_{n-1}; P'_{n+1} = P'_{n-1}
    + (2n+1) P_n). For n = 2 this is the familiar a_x = -3/2 J2 mu R^2 x / r^5 (1 - 5 z^2/r^2).
    """
    degree = int(env[ZONAL_DEGREE])
    rn = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    u = r[2] / rn
    ratio = env[RADIUS] / rn
    p_prev, p = 1.0, u  # P_0, P_1
    d_prev, d = 0.0, 1.0  # P_0', P_1'
    radial, polar = 0.0, 0.0
    scale = env[MU] / (rn * rn) * ratio  # mu R^n / r^(n+2) at n = 1
    for n in range(1, degree):
        p_next = ((2 * n + 1) * u * p - n * p_prev) / (n + 1)
        d_next = d_prev + (2 * n + 1) * p
        p_prev, p, d_prev, d = p, p_next, d, d_next
        scale *= ratio
        j = env[ZONAL_J_AT + n - 1]  # J_{n+1}
        radial += j * scale * ((n + 2) * p + u * d)
        polar -= j * scale * d
    return radial * r[0] / rn, radial * r[1] / rn, radial * r[2] / rn + polar


@njit(cache=True)
def exponential_density(altitude_m):
    """The exponential atmosphere of Vallado table 8-4: rho = rho_0 exp(-(h - h_0) / H) in the band
    of the altitude h (kg/m^3; below 0 km the sea-level band, above 1000 km the top band)."""
    table = EXPONENTIAL_ATMOSPHERE
    h_km = altitude_m / 1000.0
    row = 0
    for k in range(table.shape[0]):
        if h_km >= table[k, 0]:
            row = k
    return table[row, 1] * math.exp(-(h_km - table[row, 0]) / table[row, 2])


@njit(cache=True)
def drag_acceleration(t_s, r, v, env, body):
    """Atmospheric drag (Vallado 8.6.2): a = -1/2 rho (C_d A / m) |v_rel| v_rel, with v_rel = v - omega_E
    x r relative to an atmosphere that co-rotates with the Earth (or v itself, if it does not), and
    rho of the exponential atmosphere at the geocentric altitude |r| - R (a sphere, not the ellipsoid)."""
    rn = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    w = EARTH_ROTATION_RAD_S * env[ROTATING]
    vx, vy, vz = v[0] + w * r[1], v[1] - w * r[0], v[2]
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    k = -0.5 * env[DENSITY_SCALE] * exponential_density(rn - env[RADIUS]) * body[BODY_DRAG_AREA] / body[BODY_MASS] \
        * speed
    return k * vx, k * vy, k * vz


@njit(cache=True)
def sun_position_m(t_s, env):
    """The Sun's geocentric ECI position (m): the Astronomical Almanac's low-precision formulas
    (section C, about 0.01 deg from 1950 to 2050), mean anomaly g, ecliptic longitude of date lambda,
    distance R, turned back to the equinox of J2000 by the general precession (1.3972 deg per century)
    and rotated by the obliquity epsilon into the equator. (Montenbruck & Gill's series of 3.3.2 holds
    the perihelion fixed and drifts 0.3 deg per century from the equinox.)"""
    days = env[EPOCH_JD_TT] + t_s / 86400.0 - J2000_JD
    deg = math.pi / 180.0
    g = (357.528 + 0.9856003 * days) * deg
    lon = (280.460 + 0.9856474 * days + 1.915 * math.sin(g) + 0.020 * math.sin(2.0 * g)
           - 1.3972 * days / 36525.0) * deg
    dist = AU_M * (1.00014 - 0.01671 * math.cos(g) - 0.00014 * math.cos(2.0 * g))
    eps = 23.43929111 * deg
    return dist * math.cos(lon), dist * math.sin(lon) * math.cos(eps), dist * math.sin(lon) * math.sin(eps)


@njit(cache=True)
def moon_position_m(t_s, env):
    """The Moon's geocentric ECI position (m), the low-precision series of M&G 3.3.2 (Brown's theory
    truncated: some 10 arcmin in longitude, 500 km in distance)."""
    t = (env[EPOCH_JD_TT] + t_s / 86400.0 - J2000_JD) / 36525.0
    deg = math.pi / 180.0
    arcsec = deg / 3600.0
    l0 = (218.31617 + 481267.88088 * t - 1.3972 * t) * deg
    lm = (134.96292 + 477198.86753 * t) * deg  # the Moon's mean anomaly
    lp = (357.52543 + 35999.04944 * t) * deg  # the Sun's
    f = (93.27283 + 483202.01873 * t) * deg  # the mean distance from the ascending node
    d = (297.85027 + 445267.11135 * t) * deg  # the mean elongation from the Sun
    lon = l0 + arcsec * (22640 * math.sin(lm) + 769 * math.sin(2 * lm) - 4586 * math.sin(lm - 2 * d)
                         + 2370 * math.sin(2 * d) - 668 * math.sin(lp) - 412 * math.sin(2 * f)
                         - 212 * math.sin(2 * lm - 2 * d) - 206 * math.sin(lm + lp - 2 * d) + 192 * math.sin(lm + 2 * d)
                         - 165 * math.sin(lp - 2 * d) + 148 * math.sin(lm - lp) - 125 * math.sin(d)
                         - 110 * math.sin(lm + lp) - 55 * math.sin(2 * f - 2 * d))
    lat = arcsec * (18520 * math.sin(f + lon - l0 + arcsec * (412 * math.sin(2 * f) + 541 * math.sin(lp)))
                    - 526 * math.sin(f - 2 * d) + 44 * math.sin(lm + f - 2 * d) - 31 * math.sin(-lm + f - 2 * d)
                    - 25 * math.sin(-2 * lm + f) - 23 * math.sin(lp + f - 2 * d) + 21 * math.sin(-lm + f)
                    + 11 * math.sin(-lp + f - 2 * d))
    dist = 1e3 * (385000 - 20905 * math.cos(lm) - 3699 * math.cos(2 * d - lm) - 2956 * math.cos(2 * d)
                  - 570 * math.cos(2 * lm) + 246 * math.cos(2 * lm - 2 * d) - 205 * math.cos(lp - 2 * d)
                  - 171 * math.cos(lm + 2 * d) - 152 * math.cos(lm + lp - 2 * d))
    eps = 23.43929111 * deg
    xe = dist * math.cos(lon) * math.cos(lat)
    ye = dist * math.sin(lon) * math.cos(lat)
    ze = dist * math.sin(lat)
    return xe, math.cos(eps) * ye - math.sin(eps) * ze, math.sin(eps) * ye + math.cos(eps) * ze


@njit(cache=True)
def srp_acceleration(t_s, r, v, env, body):
    """Solar radiation pressure on a cannonball (M&G 3.4.1, Vallado 8.6.4):

        a = nu P_sun (C_r A / m) (AU / |r - r_sun|)^2 (r - r_sun) / |r - r_sun|

    pointing away from the Sun, with P_sun = 4.56e-6 N/m^2 at 1 AU and nu = 0 inside the Earth's
    cylindrical shadow (r . s_hat < 0 and the distance from the Sun line below R), else 1."""
    sx, sy, sz = sun_position_m(t_s, env)
    if env[SHADOW] > 0.5:
        s_norm = math.sqrt(sx * sx + sy * sy + sz * sz)
        along = (r[0] * sx + r[1] * sy + r[2] * sz) / s_norm
        if along < 0.0:
            px, py, pz = r[0] - along * sx / s_norm, r[1] - along * sy / s_norm, r[2] - along * sz / s_norm
            if px * px + py * py + pz * pz < env[RADIUS] * env[RADIUS]:
                return 0.0, 0.0, 0.0
    dx, dy, dz = r[0] - sx, r[1] - sy, r[2] - sz
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    k = SOLAR_PRESSURE_N_M2 * body[BODY_SRP_AREA] / body[BODY_MASS] * (AU_M / d) ** 2 / d
    return k * dx, k * dy, k * dz


@njit(cache=True)
def _third_body(r, sx, sy, sz, mu_body):
    """mu_b ((s - r)/|s - r|^3 - s/|s|^3): the body's pull on the spacecraft less its pull on the
    Earth (M&G 3.3.1, Vallado 8.6.3)."""
    dx, dy, dz = sx - r[0], sy - r[1], sz - r[2]
    d3 = (dx * dx + dy * dy + dz * dz) ** 1.5
    s3 = (sx * sx + sy * sy + sz * sz) ** 1.5
    return (mu_body * (dx / d3 - sx / s3), mu_body * (dy / d3 - sy / s3), mu_body * (dz / d3 - sz / s3))


@njit(cache=True)
def third_body_acceleration(t_s, r, v, env, body):
    """Sun and Moon as point masses, at the analytic ephemerides above (each switched on its own)."""
    ax = ay = az = 0.0
    if env[SUN] > 0.5:
        sx, sy, sz = sun_position_m(t_s, env)
        bx, by, bz = _third_body(r, sx, sy, sz, SUN_MU_M3_S2)
        ax, ay, az = ax + bx, ay + by, az + bz
    if env[MOON] > 0.5:
        mx, my, mz = moon_position_m(t_s, env)
        bx, by, bz = _third_body(r, mx, my, mz, MOON_MU_M3_S2)
        ax, ay, az = ax + bx, ay + by, az + bz
    return ax, ay, az


@njit(cache=True)
def central_acceleration(r, mu):
    """-mu r / |r|^3, the two-body term."""
    r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    k = -mu / (r2 * math.sqrt(r2))
    return k * r[0], k * r[1], k * r[2]


@njit(cache=True)
def perturbing_acceleration(t_s, r, v, env, body):
    """The sum of the forces the scenario switched on (not the central term)."""
    ax = ay = az = 0.0
    if env[ZONAL_DEGREE] >= 2.0:
        bx, by, bz = zonal_acceleration(t_s, r, v, env, body)
        ax, ay, az = ax + bx, ay + by, az + bz
    if env[DRAG] > 0.5:
        bx, by, bz = drag_acceleration(t_s, r, v, env, body)
        ax, ay, az = ax + bx, ay + by, az + bz
    if env[SRP] > 0.5:
        bx, by, bz = srp_acceleration(t_s, r, v, env, body)
        ax, ay, az = ax + bx, ay + by, az + bz
    if env[SUN] > 0.5 or env[MOON] > 0.5:
        bx, by, bz = third_body_acceleration(t_s, r, v, env, body)
        ax, ay, az = ax + bx, ay + by, az + bz
    return ax, ay, az
