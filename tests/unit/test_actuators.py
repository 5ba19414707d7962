"""The actuator, mass and navigation models, through the in-process reference loop: the recorded
applied thrust and received state have the seeded statistics, and with every error zero the run
is the one sff recorded before these models existed (its digest, pinned)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sff.plant.actuators import STANDARD_GRAVITY_M_S2
from sff.plant.results import digest_of
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import ScenarioError, load_scenario

# sha256 of the paper's first 2 s before the inertial plant, the actuators and the navigation existed
PAPER_2S_DIGEST = "44444f771fc209d357bd5a49b93c16ee09b10f3f10f45f0c159d67ea89391f08"
LIMIT_N = 2.0


def run(*sets, duration_s=10.0):
    scenario = load_scenario("paper", [f"sim.duration_s={duration_s}", *sets])
    return scenario, simulate(scenario)


def limited(u_cmd):
    return np.clip(u_cmd, -LIMIT_N, LIMIT_N)


def test_with_every_error_zero_the_digest_is_the_one_before_the_models():
    _, data = run("actuator.scale_error=0", "actuator.noise_n=0", "actuator.delay_steps=0", "actuator.misalignment_deg=0",
                  "navigation.position_noise_m=[0,0,0]", "plant.dynamics=relative", duration_s=2.0)
    assert digest_of(data) == PAPER_2S_DIGEST
    assert "q_nav" not in data and "mass_kg" not in data and "leader_r_eci_m" not in data


def test_scale_error_and_misalignment_scale_and_turn_the_thrust():
    _, data = run("actuator.scale_error=-0.05", "actuator.misalignment_deg=1.0")
    u, commanded = data["u"].reshape(-1, 3), limited(data["u_cmd"]).reshape(-1, 3)
    firing = np.linalg.norm(commanded, axis=1) > 1e-9
    ratio = np.linalg.norm(u[firing], axis=1) / np.linalg.norm(commanded[firing], axis=1)
    assert ratio == pytest.approx(0.95, rel=1e-9)
    cosine = np.sum(u[firing] * commanded[firing], axis=1) / (np.linalg.norm(u[firing], axis=1)
                                                              * np.linalg.norm(commanded[firing], axis=1))
    angles = np.degrees(np.arccos(np.clip(cosine, -1, 1)))
    assert angles.max() <= 1.0 + 1e-6 and angles.max() > 0.9  # a rotation by 1 deg about a fixed (drawn) axis


def test_thrust_noise_has_the_seeded_standard_deviation_on_firing_axes():
    _, data = run("actuator.noise_n=0.001", duration_s=20.0)
    residual = (data["u"] - limited(data["u_cmd"])).ravel()
    assert np.std(residual) == pytest.approx(0.001, rel=0.05)
    assert abs(np.mean(residual)) < 4 * 0.001 / math.sqrt(residual.size)
    _, again = run("actuator.noise_n=0.001", duration_s=20.0)
    assert np.array_equal(again["u"], data["u"])  # seeded: the same draws
    _, other = run("actuator.noise_n=0.001", "sim.seed=2", duration_s=20.0)
    assert not np.array_equal(other["u"], data["u"])


def test_a_delay_applies_the_command_of_k_steps_ago():
    _, data = run("actuator.delay_steps=3", duration_s=2.0)
    assert np.array_equal(data["u"][3:], limited(data["u_cmd"][:-3]))
    assert not data["u"][:3].any()


def test_quantum_and_minimum_impulse_bit():
    _, data = run("actuator.quantum_n=0.01", duration_s=5.0)
    assert np.allclose(data["u"] / 0.01, np.round(data["u"] / 0.01), atol=1e-9)
    assert np.abs(data["u"] - limited(data["u_cmd"])).max() <= 0.005 + 1e-12
    _, data = run("actuator.min_impulse_n_s=0.0002", duration_s=5.0)  # 0.02 N over a 10 ms step
    small = np.abs(limited(data["u_cmd"])) * 0.01 < 0.0002
    assert small.any() and not data["u"][small].any()
    assert np.array_equal(data["u"][~small], limited(data["u_cmd"])[~small])


def test_the_true_mass_falls_with_the_propellant_the_thrust_burns():
    _, data = run("actuator.isp_s=220", duration_s=5.0)
    mass = data["mass_kg"]
    burn = 0.01 * np.abs(data["u"]).sum(axis=2) / (220 * STANDARD_GRAVITY_M_S2)  # three pairs of thrusters
    assert np.allclose(mass[1:], mass[:-1] - burn[:-1], rtol=0, atol=1e-15)
    assert mass[0] == pytest.approx(1.0) and mass[-1].max() < 1.0 - 1e-4


def test_navigation_adds_the_bias_and_the_seeded_noise_to_what_the_agent_receives():
    _, data = run("navigation.position_noise_m=[0.001,0.002,0.003]", "navigation.velocity_noise_m_s=[1e-4,1e-4,1e-4]",
                  "navigation.position_bias_m=[0.01,0,-0.01]", duration_s=20.0)
    error = (data["q_nav"] - data["q"]).reshape(-1, 3)
    assert error.mean(axis=0) == pytest.approx([0.01, 0.0, -0.01], abs=4 * 0.003 / math.sqrt(len(error)))
    assert error.std(axis=0) == pytest.approx([0.001, 0.002, 0.003], rel=0.05)
    assert (data["v_nav"] - data["v"]).std() == pytest.approx(1e-4, rel=0.05)


def test_a_followers_own_table_replaces_the_run_wide_keys():
    scenario = load_scenario("paper", ["actuator.scale_error=0.1", "follower.2.actuator.scale_error=-0.2",
                                       "follower.2.navigation.position_bias_m=[1,2,3]"])
    errors = [scenario.actuator_of(f).scale_error for f in scenario.follower]
    assert errors == [0.1, -0.2, 0.1]
    assert scenario.navigation_of(scenario.follower[1]).position_bias_m == [1.0, 2.0, 3.0]
    with pytest.raises(ScenarioError, match="actuator.scale_error"):
        load_scenario("paper", ["follower.1.actuator.scale_error=-1.5"])
    with pytest.raises(ScenarioError, match="misalignment_axis"):
        load_scenario("paper", ["actuator.misalignment_deg=1", "actuator.misalignment_axis=[0,0,0]"])


def test_the_effort_of_a_run_is_its_thrust_over_its_mass():
    from sff.plant.results import follower_metrics

    scenario, data = run("actuator.isp_s=220", "follower.2.true_mass_kg=2.0", duration_s=5.0)
    metrics = follower_metrics(data, scenario.follower_ids, 0.01, dt_s=0.01, masses_kg=[1.0, 2.0, 1.0])
    norm = np.linalg.norm(data["u"], axis=2)
    for i, entry in enumerate(metrics):
        effort = entry["effort"]
        assert effort["delta_v_m_s"] == pytest.approx(np.sum(norm[:, i] / data["mass_kg"][:, i]) * 0.01)
        assert effort["impulse_n_s"] == pytest.approx(norm[:, i].sum() * 0.01)
        assert effort["propellant_kg"] == pytest.approx(data["mass_kg"][0, i] - data["mass_kg"][-1, i])
        assert effort["thrust_rms_n"] == pytest.approx(np.sqrt(np.mean(norm[:, i] ** 2)))
        assert 0.0 < effort["duty_cycle"] <= 1.0
    assert data["mass_kg"][0].tolist() == [1.0, 2.0, 1.0]  # the true mass, not the law's
    # results.h5's running delta-v (spent before each step) ends at the summary's, less the last step's
    last = norm[-1] / data["mass_kg"][-1] * 0.01
    assert data["delta_v_m_s"][-1] + last == pytest.approx([m["effort"]["delta_v_m_s"] for m in metrics], rel=1e-12)
    assert data["delta_v_m_s"][0].tolist() == [0.0, 0.0, 0.0] and np.all(np.diff(data["delta_v_m_s"], axis=0) >= 0)
    # the same thrust on twice the mass is half the delta-v: the heavier follower spent less per newton
    assert metrics[1]["effort"]["delta_v_m_s"] < metrics[1]["effort"]["impulse_n_s"] / 1.9
