"""The control law's structure, checked numerically against the paper's (13)-(18) and (43)."""

import math

import numpy as np
import pytest

from sff.agents.chebyshev import ChebyshevBasis, basis_size
from sff.agents.law import LawGains, NftsmCnnController
from sff.agents.surface import sig, sliding_variable, sliding_variable_rate
from sff.plant.desired import DesiredMotion

N_RAD_S = 0.0011440365869807487
RNG = np.random.default_rng(20171114)


def gains(**changes) -> LawGains:
    values = dict(a=0.002, b=0.2, g=1.2, h=1.0, p=10.0, q=9.0, nu=10 / 9, k1=(0.2, 0.2, 0.2), k2=(0.02, 0.02, 0.02),
                  kappa1=10.0, kappa2=2.0, iota=0.008, k_u=0.2785, sigma1=100.0, sigma2=0.001, switch_threshold=2.0,
                  rho=0.7)
    values.update(changes)
    return LawGains(**values)


def controller(g: LawGains, neighbours=(1.1, 1.1), delay_aware=False, mass_kg=1.3) -> NftsmCnnController:
    desired = DesiredMotion.from_spec({"kind": "pco", "rho_m": 100.0, "phase_deg": 30.0})
    basis = ChebyshevBasis(2, 100.0, 100.0 * N_RAD_S, 100.0 * N_RAD_S**2)
    return NftsmCnnController(g, mass_kg, basis, desired, N_RAD_S, neighbours, delay_aware)


def state_with_errors(c: NftsmCnnController, t: float, e1, e2):
    m = np.array(c.desired.motion(t, N_RAD_S))
    return tuple(np.concatenate((m[:3] + e1, m[3:6] + e2)).tolist()), m[6:]


def test_sig_is_signed_power():
    assert sig(-8.0, 1.0 / 3.0) == pytest.approx(-2.0)
    assert sig(4.0, 0.5) == pytest.approx(2.0)
    assert sig(0.0, 1.2) == 0.0


def test_sliding_surface_13():
    e1 = np.array([0.5, -2.0, 1e-3])
    e2 = np.array([-0.1, 0.3, 0.0])
    s = sliding_variable(e1, e2, 0.002, 0.2, 1.2, 10 / 9)
    expected = e1 + 0.002 * np.sign(e1) * np.abs(e1) ** 1.2 + 0.2 * np.sign(e2) * np.abs(e2) ** (10 / 9)
    np.testing.assert_allclose(s, expected, rtol=1e-14)


@pytest.mark.parametrize("trial", range(5))
def test_closed_loop_sliding_rate_has_the_structure_of_14(trial):
    """With the network output and the robust terms removed, e_i2' = F_i + u_i/m_f gives
    s_i' = (b p/q) |e_i2|^{p/q-1} (F_i - K_i1 s_i - K_i2 sig^nu(s_i) - sum_j a_ij (s_i - s_j))."""
    g = gains(kappa1=0.0, kappa2=0.0)
    c = controller(g)
    t = 50.0 + 10.0 * trial
    e1 = RNG.uniform(-5, 5, 3)
    e2 = RNG.uniform(-0.5, 0.5, 3)
    F = RNG.uniform(-1e-3, 1e-3, 3)  # the unknown dynamics and disturbance, any value
    neighbour_s = RNG.uniform(-1, 1, (2, 3))
    state, a_d = state_with_errors(c, t, e1, e2)
    s = np.array(c.sliding(t, state))
    assert c.nn_active and np.all(np.array(c.network_output_m_s2) == 0.0)  # W_i = 0: no network output
    u = np.array(c.finish(neighbour_s))
    e2_dot = F + u / c.mass_kg
    s_dot = sliding_variable_rate(e1, e2, e2_dot, g.a, g.b, g.g_over_h, g.p_over_q)
    consensus = 1.1 * (s - neighbour_s[0]) + 1.1 * (s - neighbour_s[1])
    bracket = F - np.array(g.k1) * s - np.array(g.k2) * np.sign(s) * np.abs(s) ** g.nu - consensus
    expected = g.b * g.p_over_q * np.abs(e2) ** (g.p_over_q - 1.0) * bracket
    np.testing.assert_allclose(s_dot, expected, rtol=1e-9, atol=1e-12)


def test_robust_terms_17_and_network_switch_15():
    g = gains()
    c = controller(g, neighbours=())
    t = 12.0
    e1 = np.array([0.01, -0.02, 0.005])
    e2 = np.array([0.001, 0.0, -0.002])
    state, _ = state_with_errors(c, t, e1, e2)
    s = np.array(c.sliding(t, state))
    u_nn = np.array(c.finish(()))
    g0 = gains(kappa1=0.0, kappa2=0.0)
    c0 = controller(g0, neighbours=())
    c0.sliding(t, state)
    u_bare = np.array(c0.finish(()))
    psi = g.kappa1 * np.tanh(3 * g.k_u * g.kappa1 * s / g.iota)  # (17), W = 0 so mu = 1
    np.testing.assert_allclose(u_nn - u_bare, -c.mass_kg * psi, rtol=1e-12, atol=1e-12)

    # A network output above F_iM switches to the robust term psibar (18) and freezes W.
    for row in c.weights:
        row[0] = 5.0  # zeta_0 = 1, so |W zeta| >= 5 > F_iM = 2
    c.prepare(t)
    assert not c.nn_active
    c.sliding(t, state)
    u_robust = np.array(c.finish(()))
    psibar = g.kappa2 * np.tanh(3 * g.k_u * g.kappa2 * s / g.iota)
    np.testing.assert_allclose(u_robust - u_bare, -c.mass_kg * psibar, rtol=1e-12, atol=1e-12)
    frozen = np.array(c.weights)
    c.advance(0.01, t + 0.01)
    np.testing.assert_array_equal(c.weights, frozen)


def test_adaptive_law_16_is_integrated_every_step():
    g = gains()
    c = controller(g, neighbours=(1.1,))
    t, dt = 3.0, 0.01
    state, _ = state_with_errors(c, t, np.array([0.3, -0.1, 0.2]), np.array([0.01, 0.02, -0.01]))
    c.prepare(t)
    c.set_weights(RNG.uniform(-0.01, 0.01, 3 * c.basis.size).tolist())
    c.prepare(t)
    s = np.array(c.sliding(t, state))
    c.finish(((0.0, 0.0, 0.0),))
    zeta = np.array(c.zeta)
    before = np.array(c.weights)
    assert c.nn_active
    c.advance(dt, t + dt)
    expected = before + dt * (g.sigma1 * np.outer(s, zeta) - g.sigma1 * g.sigma2 * before)
    np.testing.assert_allclose(c.weights, expected, rtol=1e-13, atol=1e-15)
    assert c.weights_norm == pytest.approx(np.linalg.norm(c.weights))


def test_law_43_adds_damping_rho_s():
    g = gains()
    t = 7.0
    e1 = np.array([1.0, -0.5, 0.2])
    e2 = np.array([0.05, 0.01, -0.03])
    nb = ((0.1, 0.2, 0.3), (-0.1, 0.0, 0.4))
    c14, c43 = controller(g), controller(g, delay_aware=True)
    state, _ = state_with_errors(c14, t, e1, e2)
    s14 = np.array(c14.sliding(t, state))
    s43 = np.array(c43.sliding(t, state))
    np.testing.assert_array_equal(s14, s43)
    du = np.array(c43.finish(nb)) - np.array(c14.finish(nb))
    np.testing.assert_allclose(du, -c14.mass_kg * g.rho * s14, rtol=1e-12, atol=1e-12)


def test_chebyshev_basis_10_11():
    order = 4
    basis = ChebyshevBasis(order, 2.0, 3.0, 4.0)
    assert basis.size == basis_size(order) == 1 + 9 * order
    theta = RNG.uniform(0, math.pi, 9)
    x = np.cos(theta)  # T_k(cos theta) = cos(k theta)
    q_d, v_d, a_d = 2.0 * x[:3], 3.0 * x[3:6], 4.0 * x[6:]
    zeta = basis([*q_d, *v_d, *a_d])
    assert zeta[0] == 1.0
    for k in range(1, order + 1):
        np.testing.assert_allclose(zeta[1 + (k - 1) * 9 : 1 + k * 9], np.cos(k * theta), atol=1e-12)
    # inputs beyond the scale are clipped to [-1, 1], so the basis stays bounded by 1
    big = basis([1e3] * 3 + [-1e3] * 3 + [0.0] * 3)
    assert np.max(np.abs(big)) <= 1.0
    with pytest.raises(ValueError, match="order"):
        ChebyshevBasis(0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="position_scale_m"):
        ChebyshevBasis(2, 0.0, 1.0, 1.0)


def test_desired_pco_is_a_solution_of_the_linearised_dynamics():
    desired = [DesiredMotion.from_spec({"kind": "pco", "rho_m": 150.0, "phase_deg": 75.0}),
               DesiredMotion.from_spec({"kind": "along_track", "offset_m": -40.0})]
    n = N_RAD_S

    def evaluate(t):
        m = np.array([d.motion(t, n) for d in desired])
        return m[:, :3], m[:, 3:6], m[:, 6:]

    for t in (0.0, 123.4, 4000.0):
        q, v, a = evaluate(t)
        hill = np.stack([2 * n * v[:, 1], -2 * n * v[:, 0] + 3 * n**2 * q[:, 1], -(n**2) * q[:, 2]], axis=1)
        np.testing.assert_allclose(a, hill, atol=1e-15)
        h = 1e-3
        q_plus, v_plus, _ = evaluate(t + h)
        q_minus, v_minus, _ = evaluate(t - h)
        np.testing.assert_allclose((q_plus - q_minus) / (2 * h), v, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose((v_plus - v_minus) / (2 * h), a, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(evaluate(10.0)[0][1], [-40.0, 0.0, 0.0])


def test_a_followers_pd_law_commands_mass_times_feedforward_minus_pd_and_still_sends_s_13():
    import tomllib

    from sff.agents.config import follower_config
    from sff.agents.law import PdController
    from sff.scenarios.spec.loader import dump_scenario, load_scenario

    data = tomllib.loads(dump_scenario(load_scenario("paper", ['follower.2.law="pd"', "follower.2.mass_kg=2.0",
                                                                "follower.2.pd.kp_per_s2=0.5", "follower.2.pd.kd_per_s=1.5"])))
    pd, nftsm = follower_config(data, 2).controller(), follower_config(data, 1).controller()
    assert isinstance(pd, PdController) and not isinstance(nftsm, PdController)
    t, state = 3.0, (10.0, -20.0, 5.0, 0.1, 0.2, -0.3)
    s = pd.sliding(t, state)
    q_d = pd.desired.motion(t, pd.n_rad_s)
    e1 = np.subtract(state[:3], q_d[:3])
    e2 = np.subtract(state[3:], q_d[3:6])
    expected = 2.0 * (np.array(q_d[6:9]) - 0.5 * e1 - 1.5 * e2)
    assert np.allclose(pd.finish([(1.0, 1.0, 1.0), (9.0, 9.0, 9.0)]), expected, rtol=0, atol=1e-15)  # no neighbour term
    g = pd.gains
    assert np.allclose(s, sliding_variable(e1, e2, g.a, g.b, g.g_over_h, g.p_over_q), rtol=0, atol=1e-15)
    pd.advance(0.01, t + 0.01)
    assert pd.flat_weights() == (0.0,) * len(pd.flat_weights()) and not pd.nn_active  # no network


def test_a_pd_table_without_law_pd_is_refused():
    from sff.scenarios.spec.loader import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match='has a \\[pd\\] table but law = None'):
        load_scenario("paper", ["follower.2.pd.kp_per_s2=0.5"])


def test_the_nftsm_law_is_nftsm_cnn_with_the_network_switched_off_for_good():
    from sff.agents.law import NftsmController

    g = gains(switch_threshold=-1.0)  # |W zeta| <= -1 never holds: mu_i = 0 from the start, W_i frozen at 0
    desired = DesiredMotion.from_spec({"kind": "pco", "rho_m": 100.0, "phase_deg": 30.0})
    basis = ChebyshevBasis(2, 100.0, 100.0 * N_RAD_S, 100.0 * N_RAD_S**2)
    reference = NftsmCnnController(g, 1.3, basis, desired, N_RAD_S, (1.1, 1.1))
    plain = NftsmController(gains(), 1.3, basis, desired, N_RAD_S, (1.1, 1.1))
    for k in range(50):
        t = 0.01 * k
        state = tuple(RNG.normal(size=6) * (20.0, 20.0, 20.0, 0.1, 0.1, 0.1))
        neighbours = [tuple(RNG.normal(size=3)), tuple(RNG.normal(size=3))]
        assert plain.sliding(t, state) == reference.sliding(t, state)
        assert plain.finish(neighbours) == reference.finish(neighbours)
        assert not plain.nn_active
        plain.advance(0.01, t + 0.01)
        reference.advance(0.01, t + 0.01)
    assert plain.flat_weights() == (0.0,) * 3 * basis.size
    cnn = NftsmCnnController(gains(), 1.3, basis, desired, N_RAD_S, (1.1, 1.1))
    cnn.sliding(0.0, (10.0, 0, 0, 0, 0, 0))
    cnn.advance(0.01, 0.01)
    assert any(cnn.flat_weights())  # the network's law learns where the plain one does not


def test_the_schemas_laws_are_the_registrys_and_a_users_class_must_have_the_laws_methods(tmp_path, monkeypatch):
    from sff.agents.law import LAWS, LawError, law_class
    from sff.scenarios.spec.loader import ScenarioError, load_scenario

    with pytest.raises(ScenarioError) as error:
        load_scenario("paper", ['controller.law="nftsm-cnn-dealy"'])
    assert all(repr(name) in str(error.value) for name in LAWS) and "package.module:Class" in str(error.value)
    assert load_scenario("paper", ['controller.law="nftsm"']).controller.law == "nftsm"
    (tmp_path / "half_law.py").write_text("class Half:\n    def sliding(self, t, x):\n        return (0, 0, 0)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(LawError, match="Half lacks configure, finish, advance, checkpoint, restore"):
        law_class("half_law:Half")
    with pytest.raises(LawError, match="has no class Whole"):
        law_class("half_law:Whole")
    with pytest.raises(LawError, match="cannot import no_such_module .*PYTHONPATH"):
        law_class("no_such_module:Law")
