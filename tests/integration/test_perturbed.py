"""The perturbed plant in a real swarm: J2, drag, SRP and third-body forces at a 20 ms control
period with actuator, mass and navigation models give, through real processes over Zenoh, exactly
the in-process reference (the digest covers the new series), and the run reports its effort."""

from __future__ import annotations

import h5py
import numpy as np

from sff.plant.results import digest_of
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import sff, summary_of

SETS = ["sim.duration_s=1", "sim.control_period_s=0.02", "plant.forces.j2=true", "plant.forces.zonal_degree=4",
        "plant.forces.drag=true", "plant.forces.srp=true", "plant.forces.third_body=true", "orbit.eccentricity=0.01",
        "orbit.inclination_deg=97.5", "follower.3.drag_area_m2=0.1", "actuator.scale_error=-0.05",
        "actuator.misalignment_deg=1", "actuator.noise_n=0.001", "actuator.isp_s=220", "actuator.delay_steps=1",
        "navigation.position_noise_m=[0.001,0.001,0.001]"]


def test_a_perturbed_swarm_with_every_model_is_the_reference_bit_for_bit(tmp_path):
    args = [a for s in SETS for a in ("--set", s)]
    result = sff("run", "paper", "--out", str(tmp_path / "run"), "--quiet", "--no-figures", *args)
    assert result.returncode == 0, result.stderr
    summary = summary_of(tmp_path / "run")
    assert summary["status"] == "completed" and summary["steps"] == 50 and summary["dt_s"] == 0.02
    reference = simulate(load_scenario("paper", SETS))
    assert summary["digest"] == digest_of(reference)
    with h5py.File(tmp_path / "run" / "results.h5") as f:
        assert f.attrs["dynamics"] == "inertial" and f.attrs["integration_dt_s"] == 0.01
        assert f["leader_r_eci_m"].shape == (50, 3) and f["q_nav"].shape == (50, 3, 3)
        mass = f["mass_kg"][()]
    assert np.all(np.diff(mass, axis=0) <= 0) and mass[-1].max() < 1.0
    for entry in summary["followers"]:
        effort = entry["effort"]
        assert effort["delta_v_m_s"] > 0 and effort["propellant_kg"] > 0 and 0 < effort["duty_cycle"] <= 1
