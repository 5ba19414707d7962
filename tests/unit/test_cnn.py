"""The Chebyshev network made observable: the true lumped term F_i = f_i + w_i the plant records,
the agents' estimate W_i zeta, and the preset in which the network stays on and its error falls."""

import numpy as np
import pytest

from sff.plant.results import network_metrics
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario


@pytest.fixture(scope="module")
def paper_start():
    scenario = load_scenario("paper", [])
    return scenario, simulate(scenario, steps=300)


@pytest.mark.parametrize("law, tolerance_m_s2", [
    ("none", 1e-8),  # no thrust: the finite difference is F_i to O(dt), the disturbance (1e-6) included
    ("nftsm-cnn", 3 * 1.2e-3 * 2.0 * 0.01),  # the thrust's Coriolis change over a step: 2 n (u dt / m) / 2, with margin
])
def test_f_true_is_what_drives_the_velocity_error_besides_the_thrust(law, tolerance_m_s2):
    """e_i2' = F_i + u_i / m_f (3)-(4): the recorded F_i must explain the recorded motion."""
    scenario = load_scenario("paper", [f"controller.law={law!r}"])
    data = simulate(scenario, steps=300)
    dt = scenario.sim.dt_s
    mass = np.array([f.mass_kg for f in scenario.follower])[None, :, None]
    e2 = data["v"] - data["v_des"]
    rate = (e2[1:] - e2[:-1]) / dt  # over each step, with the thrust held
    residual = rate - data["u"][:-1] / mass - data["f_true"][:-1]
    assert np.max(np.abs(data["f_true"])) > 100 * tolerance_m_s2  # F_i of the start-up transient
    assert np.max(np.abs(residual)) < tolerance_m_s2


def test_the_paper_gains_switch_the_network_off_after_one_step(paper_start):
    scenario, data = paper_start
    f_hat = np.linalg.norm(data["f_hat"], axis=2)
    assert np.all(f_hat[0] == 0.0) and np.all(data["nn_active"][0] == 1)  # W_i(0) = 0
    assert np.all(f_hat[1] > scenario.controller.switch_threshold)  # one step of (16) with sigma1 = 100
    assert np.all(data["nn_active"][1:] == 0)  # (16) freezes W while mu_i = 0: it never comes back
    assert np.all(data["weights_norm"][-1] == data["weights_norm"][1])


def test_paper_learning_keeps_the_network_on_and_its_error_falls():
    scenario = load_scenario("paper-learning", [])
    data = simulate(scenario)
    for i in range(len(scenario.follower)):
        network = network_metrics(data["f_true"][:, i], data["f_hat"][:, i], data["nn_active"][:, i])
        assert network["active_fraction"] >= 0.9, network
        assert network["error_rms_last_m_s2"] <= 0.5 * network["error_rms_first_m_s2"], network
    error = np.linalg.norm(data["q"][-1] - data["q_des"][-1], axis=1)
    assert np.all(error < scenario.sim.tolerance_m)


def test_network_metrics_leave_out_the_steps_of_a_gone_follower():
    f_true = np.ones((20, 3))
    f_hat = np.zeros((20, 3))
    f_hat[-2:] = np.nan  # gone at the end
    active = np.ones(20, dtype=np.int8)
    active[-2:] = 0
    metrics = network_metrics(f_true, f_hat, active)
    assert metrics["error_rms_first_m_s2"] == pytest.approx(np.sqrt(3.0))
    assert metrics["error_rms_last_m_s2"] is None  # the last 10 % are the two gone steps
    assert metrics["active_fraction"] == pytest.approx(0.9)


def test_kappa1_is_checked_against_the_measured_approximation_error_while_the_network_is_on():
    from sff.plant.results import network_warnings

    f_true = np.zeros((10, 2, 3))
    f_hat = np.zeros((10, 2, 3))
    f_hat[3, 0, 1] = 2.5  # follower 1, on: above kappa1 = 2
    f_hat[4, 1, 2] = 9.0  # follower 2, but its network is off then: psibar_i covers it, not psi_i
    active = np.ones((10, 2), dtype=np.int8)
    active[4, 1] = 0
    data = {"f_true": f_true, "f_hat": f_hat, "nn_active": active}
    (warning,) = network_warnings(data, [1, 2], kappa1=2.0)
    assert warning.startswith("follower 1: the network's approximation error reached 2.5 m/s^2")
    assert network_warnings(data, [1, 2], kappa1=3.0) == []


def test_the_sliding_phase_time_is_the_integral_of_the_surface_dynamics():
    """On s = 0 with a = 0, e' = -(e / b)^{q/p}: the time from e0 to e1 is b^r (e0^{1-r} - e1^{1-r}) / (1 - r)."""
    from sff.plant.results import sliding_phase_time_s

    surface = {"a": 0.0, "b": 0.2, "g": 1.2, "h": 1.0, "p": 10.0, "q": 9.0}
    r = 0.9
    exact = 0.2**r * (12.0 ** (1 - r) - 0.001 ** (1 - r)) / (1 - r)
    assert sliding_phase_time_s(12.0, 0.001, surface) == pytest.approx(exact, rel=1e-8)
    assert sliding_phase_time_s(0.001, 0.01, surface) == 0.0  # already within
    with_a = sliding_phase_time_s(12.0, 0.001, {**surface, "a": 0.002})
    assert 0.0 < with_a < exact  # the a sig^{g/h} term only speeds the surface up (fast TSM)


def test_in_cnn_helps_the_network_learns_the_unannounced_burn_that_the_plain_law_cannot_reject():
    """The README's answer to "does the network help?": with a weak robust term and a persistent
    unmodelled F_i, nftsm-cnn learns F_i (W_i zeta -> the leader's -u_l / m_l) and nftsm does not."""
    import numpy as np

    from sff.scenarios.launch.reference import simulate
    from sff.scenarios.spec.loader import load_scenario

    errors, learnt = {}, {}
    for law in ("nftsm", "nftsm-cnn"):
        data = simulate(load_scenario("cnn-helps", ["sim.duration_s=60", f'controller.law="{law}"']))
        errors[law] = np.linalg.norm(data["q"][-1] - data["q_des"][-1], axis=1).max()
        learnt[law] = np.linalg.norm(data["f_hat"][-1], axis=1)
        assert (data["nn_active"] == 1).all() == (law == "nftsm-cnn")
    assert errors["nftsm"] > 0.1  # the weak robust term leaves s_i ~ F / K_i1
    assert errors["nftsm-cnn"] < 1e-3 * errors["nftsm"]
    assert learnt["nftsm-cnn"] == pytest.approx([0.05] * 3, rel=0.05) and not learnt["nftsm"].any()  # 0.0500 by 120 s
