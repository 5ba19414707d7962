"""The plant's relative dynamics (1) against an independent inertial two-body propagation."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sff.plant.dynamics import CircularOrbit, RelativeDynamics, gravity_and_frame_acceleration, saturate_thrust

ORBIT = CircularOrbit(radius_m=6728e3, mu_m3_s2=3.986004418e14)


def two_body(t, y, mu):
    r = y[:3]
    return np.concatenate((y[3:], -mu * r / np.linalg.norm(r) ** 3))


def rotation_z(angle_rad):
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def inertial_truth(q0, v0, times_s):
    """Leader and followers propagated separately in the inertial frame, differences rotated into
    the leader's frame (y radial, rotating at n about +z)."""
    n = ORBIT.mean_motion_rad_s
    r = ORBIT.radius_m
    omega = np.array([0.0, 0.0, n])
    leader0 = np.array([0.0, r, 0.0, -n * r, 0.0, 0.0])
    opts = dict(method="DOP853", rtol=1e-13, atol=1e-9, t_eval=times_s)
    leader = solve_ivp(two_body, (0.0, times_s[-1]), leader0, args=(ORBIT.mu_m3_s2,), **opts).y
    rel = []
    for qi, vi in zip(q0, v0):
        y0 = np.concatenate((leader0[:3] + qi, leader0[3:] + vi + np.cross(omega, qi)))
        follower = solve_ivp(two_body, (0.0, times_s[-1]), y0, args=(ORBIT.mu_m3_s2,), **opts).y
        d = follower[:3] - leader[:3]
        rel.append(np.stack([rotation_z(-n * t) @ d[:, j] for j, t in enumerate(times_s)]))
    return np.stack(rel, axis=1)  # (T, N, 3)


def test_open_loop_matches_inertial_two_body_to_a_millimetre():
    q0 = np.array([[-300.0, 50.0, 120.0], [200.0, -150.0, -250.0], [50.0, 400.0, 10.0]])
    v0 = np.array([[0.1, -0.2, 0.05], [-0.3, 0.1, 0.2], [0.0, 0.05, -0.1]])
    dynamics = RelativeDynamics(ORBIT, mass_kg=np.ones(3))
    dt = 0.1
    steps = 6000  # 600 s
    check_every = 500
    q, v = q0.copy(), v0.copy()
    ours = [q.copy()]
    for k in range(steps):
        q, v = dynamics.step(k * dt, dt, q, v, np.zeros((3, 3)))
        if (k + 1) % check_every == 0:
            ours.append(q.copy())
    times = np.arange(0, steps + 1, check_every) * dt
    truth = inertial_truth(q0, v0, times)
    error_m = np.max(np.linalg.norm(np.array(ours) - truth, axis=2))
    assert error_m < 1e-3, f"open-loop error against the inertial truth: {error_m:.3e} m"
    # The motion is not trivial: the followers drift by tens of metres over the 600 s.
    assert np.max(np.linalg.norm(truth[-1] - truth[0], axis=1)) > 50.0


def test_leader_position_is_an_equilibrium():
    acc = gravity_and_frame_acceleration(np.zeros((1, 3)), np.zeros((1, 3)), ORBIT)
    assert np.max(np.abs(acc)) < 1e-12


def test_linearised_limit_matches_hill_equations():
    """Near the leader (1) reduces to x'' = 2n y', y'' = -2n x' + 3n^2 y, z'' = -n^2 z (y radial)."""
    n = ORBIT.mean_motion_rad_s
    q = np.array([[0.3, -0.2, 0.1]])
    v = np.array([[0.01, 0.02, -0.03]])
    acc = gravity_and_frame_acceleration(q, v, ORBIT)[0]
    hill = np.array([2 * n * v[0, 1], -2 * n * v[0, 0] + 3 * n**2 * q[0, 1], -(n**2) * q[0, 2]])
    np.testing.assert_allclose(acc, hill, rtol=1e-6, atol=1e-15)


def test_thrust_limit_per_axis_and_by_norm():
    u = np.array([[3.0, -0.5, -4.0], [0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(saturate_thrust(u, 2.0, "per_axis"), [[2.0, -0.5, -2.0], [0.1, 0.2, 0.3]])
    by_norm = saturate_thrust(u, 2.0, "norm")
    assert np.linalg.norm(by_norm[0]) == pytest.approx(2.0)
    np.testing.assert_allclose(by_norm[0] / np.linalg.norm(by_norm[0]), u[0] / np.linalg.norm(u[0]))
    np.testing.assert_array_equal(by_norm[1], u[1])
    with pytest.raises(ValueError, match="thrust limit mode"):
        saturate_thrust(u, 2.0, "box")


def test_thrust_and_disturbance_enter_as_accelerations():
    dynamics = RelativeDynamics(ORBIT, mass_kg=np.array([2.0]), disturbance_amplitude_m_s2=1e-6)
    q = np.zeros((1, 3))
    v = np.zeros((1, 3))
    t = 123.0
    n = ORBIT.mean_motion_rad_s
    acc = dynamics.acceleration(t, q, v, np.array([[1.0, 0.0, -2.0]]))
    expected = np.array([0.5, 0.0, -1.0]) + 1e-6 * np.array([np.sin(n * t), np.cos(2 * n * t), np.sin(3 * n * t)])
    np.testing.assert_allclose(acc[0], expected, rtol=0, atol=1e-14)


def test_a_changed_source_drops_the_plants_numba_cache(tmp_path):
    """numba would keep a caller's cached code compiled against an older callee in another file."""
    from sff.plant import drop_stale_numba_cache

    (tmp_path / "kernels.py").write_text("x = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    (cache / "kernels.step-1.py311.nbi").write_text("index")
    (cache / "kernels.step-1.py311.1.nbc").write_text("code")
    assert drop_stale_numba_cache(tmp_path)  # no stamp yet: built from unknown sources
    assert not list(cache.glob("*.nb?"))
    (cache / "kernels.step-1.py311.nbi").write_text("index")
    assert not drop_stale_numba_cache(tmp_path)  # the same sources: the cache stays
    assert (cache / "kernels.step-1.py311.nbi").exists()
    (tmp_path / "forces.py").write_text("y = 2\n")  # another file of the package changed
    assert drop_stale_numba_cache(tmp_path) and not (cache / "kernels.step-1.py311.nbi").exists()
