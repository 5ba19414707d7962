"""From a validated scenario to the plain data the roles are built from.

The roles build their own objects: the plant from its settings (``plant.settings``, made here),
each agent from the resolved scenario's plain data (``agents.config``), the links from the
``[network]`` table (``bus.network``). This module gives the launcher, the checks and the
reference the same views of a ``Scenario``.
"""

from __future__ import annotations

from agents.config import parse_scenario
from bus import network as net
from plant.settings import FaultSettings, FollowerSettings, PlantSettings
from scenarios.spec.loader import dump_scenario
from scenarios.spec.schema import Scenario


def resolved_data(scenario: Scenario) -> dict:
    """The resolved scenario as an agent reads it: the TOML text the plant hands out, parsed."""
    return parse_scenario(dump_scenario(scenario))


def network_data(scenario: Scenario) -> dict:
    return scenario.network.model_dump(mode="json", exclude_none=True, by_alias=True)


def build_link_model(scenario: Scenario, sender: int, receiver: int) -> net.LinkModel:
    """The emulated link sender -> receiver, with its own seeded random streams."""
    return net.build_link_model(network_data(scenario), scenario.sim.seed, sender, receiver)


def directed_links(scenario: Scenario) -> list[tuple[int, int]]:
    """Every (sender, receiver) pair of the graph, sorted."""
    return sorted((j, i) for i in scenario.follower_ids for j, _ in scenario.neighbours(i))


def plant_settings(scenario: Scenario) -> PlantSettings:
    """What the plant process (and its core, in the reference) is built from."""
    sc = scenario
    controller = sc.controller
    return PlantSettings(
        name=sc.name,
        followers=tuple(FollowerSettings(f.id, f.mass_kg, tuple(f.initial_state), f.desired.model_dump(),
                                         tuple(j for j, _ in sc.neighbours(f.id))) for f in sc.follower),
        dt_s=sc.sim.dt_s, steps=sc.sim.steps, tolerance_m=sc.sim.tolerance_m,
        startup_timeout_s=sc.sim.startup_timeout_s, step_timeout_s=sc.sim.step_timeout_s,
        real_time_factor=sc.sim.real_time_factor, realtime=sc.sim.realtime,
        radius_m=sc.orbit.radius_m, mu_m3_s2=sc.orbit.mu_m3_s2,
        leader_mass_kg=sc.leader.mass_kg, leader_thrust_n=tuple(sc.leader.thrust_n),
        disturbance_amplitude_m_s2=sc.disturbance.amplitude_m_s2 if sc.disturbance.kind == "paper" else 0.0,
        thrust_limit_n=sc.plant.thrust_limit_n, thrust_limit_mode=sc.plant.thrust_limit_mode,
        record_flush_steps=sc.plant.record_flush_steps, link_report_steps=sc.plant.link_report_steps,
        degraded_thrust=sc.degraded.thrust, hold_max_s=sc.degraded.hold_max_s,
        freeze_limit_s=sc.degraded.freeze_limit_s, reconnect_s=sc.degraded.reconnect_s, on_loss=sc.degraded.on_loss,
        faults=tuple(FaultSettings(f.kind, f.follower, f.at_s, f.until_s) for f in sc.faults),
        topology=sc.bus.topology, lease_s=sc.bus.lease_s,
        law=controller.law, kappa1=controller.kappa1,
        surface=None if controller.law == "none" else {k: getattr(controller, k) for k in ("a", "b", "g", "h", "p", "q")},
    )
