"""The inertial plant and its forces against independent references: closed-form secular rates,
conservation laws, the analytic decay under drag, scipy's DOP853 at rtol 1e-12 on equations
written here from the textbooks (not imported from the plant), almanac events for the
ephemerides, and the relative dynamics (1) for the two-body case."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import eval_legendre

from sff.plant import forces as fm
from sff.plant.dynamics import rk4_kernel
from sff.plant.inertial import elements_to_state, from_frame_kernel, inertial_substeps_kernel, to_frame_kernel
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario

MU = 3.986004418e14
R_E = 6378136.3
J2, J3 = 1.08262668e-3, -2.53265649e-6
EPOCH = "2026-03-20T12:00:00"
NO_BODY = np.array([1.0, 0.0, 0.0])


def env(zonal=0, drag=False, rotating=False, srp=False, shadow=True, sun=False, moon=False, epoch=EPOCH):
    return fm.environment(MU, zonal, drag, rotating, srp, shadow, sun, moon, fm.julian_date_tt(epoch))


def leader_orbit(e_, r, v, h_s, steps, body=NO_BODY, every=1):
    """The leader alone through the plant's own integrator; states every ``every`` steps."""
    none = np.zeros((0, 3))
    out = [np.concatenate([r, v])]
    for k in range(steps // every):
        r, v, _, _ = inertial_substeps_kernel(k * every * h_s, h_s, every, r, v, none, none, e_, body,
                                              np.zeros((0, 3)), np.zeros(3), none, np.zeros(0), 0.0, 0.0)
        out.append(np.concatenate([r, v]))
    return np.array(out)


def node_and_perigee(state):
    """RAAN and argument of perigee (rad) of an ECI state (Vallado's RV2COE, written here)."""
    r, v = state[:3], state[3:]
    h = np.cross(r, v)
    node = np.cross([0.0, 0.0, 1.0], h)
    e_vec = ((v @ v - MU / np.linalg.norm(r)) * r - (r @ v) * v) / MU
    raan = math.atan2(node[1], node[0])
    argp = math.acos(np.clip(node @ e_vec / (np.linalg.norm(node) * np.linalg.norm(e_vec)), -1, 1))
    return raan, argp if e_vec[2] >= 0 else 2 * math.pi - argp


def test_j2_drifts_the_node_and_the_perigee_at_the_closed_form_rates():
    a, e, i = 7500e3, 0.1, 50.0
    r, v = elements_to_state(MU, a, e, i, 30.0, 40.0, 0.0)
    period = 2 * math.pi * math.sqrt(a**3 / MU)
    h_s, every = 5.0, 10
    states = leader_orbit(env(zonal=2), r, v, h_s, int(10 * period / h_s) // every * every, every=every)
    t = np.arange(len(states)) * h_s * every
    raan, argp = np.unwrap(np.array([node_and_perigee(x) for x in states]).T, axis=1)
    n = math.sqrt(MU / a**3)
    p = a * (1 - e * e)
    k = n * J2 * (R_E / p) ** 2
    expected_raan = -1.5 * k * math.cos(math.radians(i))  # Vallado (9-41)
    expected_argp = 0.75 * k * (5 * math.cos(math.radians(i)) ** 2 - 1)  # (9-42)
    assert np.polyfit(t, raan, 1)[0] == pytest.approx(expected_raan, rel=0.02)
    assert np.polyfit(t, argp, 1)[0] == pytest.approx(expected_argp, rel=0.02)


def test_j2_conserves_energy_and_the_polar_angular_momentum():
    r, v = elements_to_state(MU, 6900e3, 0.02, 97.0, 10.0, 20.0, 30.0)
    states = leader_orbit(env(zonal=2), r, v, 2.0, 30000, every=100)
    rr, vv = states[:, :3], states[:, 3:]
    rn = np.linalg.norm(rr, axis=1)
    u = rr[:, 2] / rn
    energy = 0.5 * np.sum(vv**2, axis=1) - MU / rn * (1 - J2 * (R_E / rn) ** 2 * 0.5 * (3 * u**2 - 1))
    h_z = rr[:, 0] * vv[:, 1] - rr[:, 1] * vv[:, 0]
    assert np.ptp(energy) / abs(energy[0]) < 1e-10
    assert np.ptp(h_z) / abs(h_z[0]) < 1e-10
    # and J2 does change the other components: the test could fail
    h_x = rr[:, 1] * vv[:, 2] - rr[:, 2] * vv[:, 1]
    assert np.ptp(h_x) / np.linalg.norm(np.cross(rr[0], vv[0])) > 1e-4


def test_drag_decays_a_circular_orbit_at_the_analytic_rate():
    a0 = 6728e3
    r, v = elements_to_state(MU, a0, 0.0, 51.6, 0.0, 0.0, 0.0)
    cd_area = 2.2 * 0.01
    body = np.array([1.0, cd_area, 0.0])
    duration = 6 * 3600.0
    states = leader_orbit(env(drag=True), r, v, 5.0, int(duration / 5.0), body=body, every=720)
    energy = 0.5 * np.sum(states[:, 3:] ** 2, axis=1) - MU / np.linalg.norm(states[:, :3], axis=1)
    a_end = -MU / (2 * energy[-1])

    def density(radius):  # Vallado table 8-4, the 350-400 km band
        return 9.518e-12 * math.exp(-((radius - R_E) / 1e3 - 350.0) / 53.298)

    # da/dt = -rho (C_d A / m) sqrt(mu a) for a circular orbit in a still atmosphere (Vallado (9-43))
    expected = solve_ivp(lambda t, y: [-density(y[0]) * cd_area * math.sqrt(MU * y[0])], (0, duration), [a0],
                         rtol=1e-10).y[0, -1]
    assert (a0 - a_end) == pytest.approx(a0 - expected, rel=0.05)
    assert a0 - a_end > 100.0  # hundreds of metres in six hours at 350 km


def test_the_zonal_recursion_is_the_gradient_of_the_legendre_potential_up_to_j6():
    e_ = env(zonal=6)
    rng = np.random.default_rng(3)
    for _ in range(5):
        r = rng.normal(size=3)
        r *= rng.uniform(6.7e6, 4e7) / np.linalg.norm(r)

        def potential(x):  # the zonal part of the potential energy, -(U - mu/r) of Vallado (8-19)
            rn = np.linalg.norm(x)
            return MU / rn * sum(fm.ZONAL_J[n - 2] * (R_E / rn) ** n * eval_legendre(n, x[2] / rn)
                                  for n in range(2, 7))

        step = 1.0
        grad = np.array([(potential(r + step * d) - potential(r - step * d)) / (2 * step) for d in np.eye(3)])
        assert np.allclose(fm.zonal_acceleration(0.0, r, r, e_, NO_BODY), -grad, rtol=1e-6, atol=1e-12)


def independent_acceleration(t, r, v, case, body, lit=True):
    """Each force from its textbook formula (Vallado ch. 8, Montenbruck & Gill ch. 3), here."""
    rn = np.linalg.norm(r)
    a = -MU * r / rn**3
    if case in ("j2", "all"):
        z2 = (r[2] / rn) ** 2
        k = -1.5 * J2 * MU * R_E**2 / rn**5
        a = a + k * np.array([r[0] * (1 - 5 * z2), r[1] * (1 - 5 * z2), r[2] * (3 - 5 * z2)])
    if case in ("drag", "all"):
        v_rel = v - np.cross([0, 0, fm.EARTH_ROTATION_RAD_S], r)
        h_km = (rn - R_E) / 1e3
        row = fm.EXPONENTIAL_ATMOSPHERE[np.searchsorted(fm.EXPONENTIAL_ATMOSPHERE[:, 0], h_km, side="right") - 1]
        rho = row[1] * math.exp(-(h_km - row[0]) / row[2])
        a = a - 0.5 * rho * body[1] / body[0] * np.linalg.norm(v_rel) * v_rel
    e_ = env(sun=True, moon=True)
    sun = np.array(fm.sun_position_m(t, e_))
    if case in ("srp", "all"):
        d = r - sun
        a = a + lit * 4.56e-6 * body[2] / body[0] * (fm.AU_M / np.linalg.norm(d)) ** 2 * d / np.linalg.norm(d)
    if case in ("third_body", "all"):
        for s, mu_b in ((sun, 1.32712440018e20), (np.array(fm.moon_position_m(t, e_)), 4.902800066e12)):
            a = a + mu_b * ((s - r) / np.linalg.norm(s - r) ** 3 - s / np.linalg.norm(s) ** 3)
    return a


def shadow_boundary(t, y):
    """Zero where the spacecraft crosses the edge of the Earth's cylindrical shadow (positive in sunlight)."""
    r = y[:3]
    sun = np.array(fm.sun_position_m(t, env()))
    along = r @ sun / np.linalg.norm(sun)
    return np.linalg.norm(r - along * sun / np.linalg.norm(sun)) - R_E if along < 0 else 1e7


shadow_boundary.terminal = True


def dop853(rhs, y0, duration, event=None):
    """DOP853 at rtol 1e-12; with ``event`` (the shadow's edge) in segments, each with the side of the
    edge fixed at its start (``rhs(t, y, lit)``), switched where the event finds the crossing: a step
    across the discontinuity would cost the reference its accuracy."""
    t, y = 0.0, y0
    lit = event is None or event(t, y) > 0
    for _ in range(100):
        sol = solve_ivp(lambda t_, y_, lit=lit: rhs(t_, y_, lit), (t, duration), y, method="DOP853", rtol=1e-12, atol=1e-6,
                        events=event)
        t, y = sol.t[-1], sol.y[:, -1]
        if sol.status != 1:
            return y
        lit = not lit
        nudge_s = 1e-6  # off the edge (an Euler step of a microsecond), so the event does not fire again at once
        t, y = t + nudge_s, y + nudge_s * rhs(t, y, lit)
    raise AssertionError("the reference crossed the shadow's edge 100 times")


CASES = {
    "j2": dict(zonal=2),
    "drag": dict(drag=True, rotating=True),
    "srp": dict(srp=True),
    "third_body": dict(sun=True, moon=True),
    "all": dict(zonal=2, drag=True, rotating=True, srp=True, sun=True, moon=True),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_force_against_a_dop853_integration_of_the_textbook_equations(case):
    body = np.array([2.0, 2.2 * 0.05, 1.3 * 0.5])  # 2 kg, a large sail: every force shows
    r0, v0 = elements_to_state(MU, 6778e3, 0.001, 51.6, 20.0, 0.0, 10.0)
    duration, h_s = 5700.0, 1.0
    got = leader_orbit(env(**CASES[case]), r0, v0, h_s, int(duration / h_s), body=body, every=int(duration / h_s))[-1]
    ref = dop853(lambda t, y, lit: np.concatenate([y[3:], independent_acceleration(t, y[:3], y[3:], case, body, lit)]),
                 np.concatenate([r0, v0]), duration, shadow_boundary if case in ("srp", "all") else None)
    two_body = solve_ivp(lambda t, y: np.concatenate([y[3:], -MU * y[:3] / np.linalg.norm(y[:3]) ** 3]),
                         (0, duration), np.concatenate([r0, v0]), method="DOP853", rtol=1e-12, atol=1e-6).y[:, -1]
    assert np.linalg.norm(got[:3] - ref[:3]) < 1e-3 * max(1.0, np.linalg.norm(ref[:3] - two_body[:3]))
    assert np.linalg.norm(ref[:3] - two_body[:3]) > 1.0  # the force moved the orbit: the comparison means something


def angle_deg(a, b):
    return math.degrees(math.acos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1)))


def test_the_ephemerides_reproduce_almanac_events():
    def sun(utc):
        return np.array(fm.sun_position_m(0.0, env(epoch=utc)))

    def moon(utc):
        return np.array(fm.moon_position_m(0.0, env(epoch=utc)))

    def longitude_of_date_deg(utc):  # the ecliptic longitude, from J2000 to the equinox of date (1.3972 deg/century)
        x, y, z = sun(utc)
        eps = math.radians(23.43929111)
        centuries = (fm.julian_date_tt(utc) - fm.J2000_JD) / 36525.0
        return math.degrees(math.atan2(y * math.cos(eps) + z * math.sin(eps), x)) + 1.3972 * centuries

    assert longitude_of_date_deg("2026-03-20T14:46:00") == pytest.approx(0.0, abs=0.01)  # the March equinox
    assert longitude_of_date_deg("2026-06-21T08:24:00") == pytest.approx(90.0, abs=0.01)  # the June solstice
    assert np.linalg.norm(sun("2026-01-03T12:00:00")) / fm.AU_M == pytest.approx(0.9833, abs=0.0005)  # perihelion
    # the total solar eclipse of 2024-04-08 (greatest at 18:17 UTC) and the lunar one of 2025-03-14 (06:59)
    assert angle_deg(sun("2024-04-08T18:17:00"), moon("2024-04-08T18:17:00")) < 1.0
    assert angle_deg(-sun("2025-03-14T06:59:00"), moon("2025-03-14T06:59:00")) < 1.0
    assert 355e6 < np.linalg.norm(moon("2024-04-08T18:17:00")) < 365e6  # a day after perigee (358,850 km)


def test_a_spacecraft_in_the_earths_shadow_feels_no_radiation_pressure():
    e_ = env(srp=True)
    s = np.array(fm.sun_position_m(0.0, e_))
    behind = -s / np.linalg.norm(s) * 7e6
    beside = np.cross(s, [0, 0, 1.0])
    beside *= 7e6 / np.linalg.norm(beside)
    body = np.array([1.0, 0.0, 1.3 * 0.01])
    assert fm.srp_acceleration(0.0, behind, behind, e_, body) == (0.0, 0.0, 0.0)
    lit = np.array(fm.srp_acceleration(0.0, beside, beside, e_, body))
    assert np.linalg.norm(lit) == pytest.approx(4.56e-6 * 0.013, rel=0.05)
    assert angle_deg(lit, -s) < 1.0  # pushed away from the Sun


def test_the_inertial_plant_is_the_relative_dynamics_for_a_circular_two_body_orbit():
    """(1) and the inertial plant differenced and rotated, with thrust and the paper's disturbance."""
    a = 6728e3
    rl, vl = elements_to_state(MU, a, 0.0, 0.0, 0.0, 0.0, 0.0)
    e_ = env()
    q0 = np.array([[10.0, -20.0, 30.0], [-5.0, 40.0, 2.0]])
    v0 = np.array([[0.01, -0.02, 0.03], [0.0, 0.01, -0.01]])
    thrust = np.array([[0.001, 0.0, -0.002], [0.0, 0.003, 0.0]])
    bodies = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    n = math.sqrt(MU / a**3)
    dr, dv = from_frame_kernel(0.0, rl, vl, q0, v0, e_, NO_BODY, np.zeros(3))
    q, v = q0, v0
    for k in range(600):
        for s in range(10):
            q, v = rk4_kernel((10 * k + s) * 0.01, 0.01, q, v, thrust, np.ones(2), n, a, MU, 1e-6, np.zeros(3))
        rl, vl, dr, dv = inertial_substeps_kernel(k * 0.1, 0.01, 10, rl, vl, dr, dv, e_, NO_BODY, bodies, np.zeros(3),
                                                  thrust, np.ones(2), 1e-6, n)
    qi, vi, _, _ = to_frame_kernel(60.0, rl, vl, dr, dv, e_, NO_BODY, np.zeros(3))
    assert np.linalg.norm(q - q0) > 1.0  # the thrust moved them
    assert np.abs(qi - q).max() < 1e-8 and np.abs(vi - v).max() < 1e-10


def test_a_follower_without_thrust_moves_under_j2_as_two_inertial_integrations_differenced():
    sc = load_scenario("paper", ["controller.law=none", "disturbance.kind=none", "plant.forces.j2=true",
                                 "orbit.inclination_deg=51.6", "orbit.raan_deg=40", "sim.dt_s=0.5",
                                 "sim.control_period_s=1.0", "sim.duration_s=2000"])
    data = simulate(sc)
    follower = sc.follower[0]

    def j2_motion(t, y):
        r = y[:3]
        rn = np.linalg.norm(r)
        z2 = (r[2] / rn) ** 2
        k = -1.5 * J2 * MU * R_E**2 / rn**5
        return np.concatenate([y[3:], -MU * r / rn**3 + k * np.array([r[0] * (1 - 5 * z2), r[1] * (1 - 5 * z2),
                                                                        r[2] * (3 - 5 * z2)])])

    rl, vl = elements_to_state(MU, sc.orbit.radius_m, 0.0, 51.6, 40.0, 0.0, 0.0)
    # the follower's ECI state from its relative one, by the frame written here: y radial, z = h, x = y cross z
    y_hat = rl / np.linalg.norm(rl)
    h = np.cross(rl, vl)
    z_hat = h / np.linalg.norm(h)
    x_hat = np.cross(y_hat, z_hat)
    c = np.array([x_hat, y_hat, z_hat])
    omega = z_hat * np.linalg.norm(h) / (rl @ rl)
    a_normal = j2_motion(0, np.concatenate([rl, vl]))[3:] @ z_hat
    omega = omega + y_hat * np.linalg.norm(rl) * a_normal / np.linalg.norm(h)
    q0, v0 = np.array(follower.initial_state[:3]), np.array(follower.initial_state[3:])
    rf, vf = rl + c.T @ q0, vl + c.T @ v0 + np.cross(omega, c.T @ q0)
    times = data["t"]
    opts = dict(method="DOP853", rtol=1e-12, atol=1e-9, t_eval=times)
    leader = solve_ivp(j2_motion, (0, times[-1]), np.concatenate([rl, vl]), **opts).y.T
    chaser = solve_ivp(j2_motion, (0, times[-1]), np.concatenate([rf, vf]), **opts).y.T
    expected = []
    for lead, chase in zip(leader, chaser):
        y_hat = lead[:3] / np.linalg.norm(lead[:3])
        z_hat = np.cross(lead[:3], lead[3:])
        z_hat /= np.linalg.norm(z_hat)
        expected.append(np.array([np.cross(y_hat, z_hat), y_hat, z_hat]) @ (chase[:3] - lead[:3]))
    expected = np.array(expected)
    assert np.abs(data["u"]).max() == 0.0
    assert np.abs(data["q"][:, 0] - expected).max() < 1e-4
    assert np.abs(data["q"][-1, 0] - data["q"][0, 0]).max() > 10.0  # it did move
    assert data["leader_r_eci_m"][-1] == pytest.approx(leader[-1, :3], abs=1e-3)


def test_the_inertial_plants_f_true_is_what_drives_the_velocity_error_without_thrust():
    """F_i of (3)-(4) from the inertial plant (J2, drag with a large follower, an eccentric orbit and a
    thrusting leader): e_i2' of the record, by central differences, when the followers do not thrust."""
    data = simulate(load_scenario("paper", ["controller.law=none", "sim.duration_s=20", "plant.forces.j2=true",
                                            "plant.forces.drag=true", "orbit.inclination_deg=51.6",
                                            "orbit.eccentricity=0.01", "follower.2.drag_area_m2=1.0",
                                            "leader.thrust_n=[0.01, 0.02, -0.01]"]))
    dt = 0.01
    e2_rate = (data["v"][2:] - data["v"][:-2] - data["v_des"][2:] + data["v_des"][:-2]) / (2 * dt)
    f_true = data["f_true"][1:-1]
    assert np.abs(f_true).max() > 0.01  # the leader's burn, mostly
    assert np.abs(e2_rate - f_true).max() < 1e-5 * np.abs(f_true).max()
    with pytest.raises(Exception, match="re-entry"):
        load_scenario("paper", ["plant.forces.drag=true", "orbit.eccentricity=0.05"])  # a 13 km perigee
