"""From a validated scenario to the plain data the roles are built from.

The roles build their own objects: the plant's core from the scenario (``plant.core``), each
agent from the resolved scenario's plain data (``agents.config``), the links from the
``[network]`` table (``bus.network``). This module gives the launcher, the checks and the
reference the same views of a ``Scenario``.
"""

from __future__ import annotations

from agents.config import parse_scenario
from bus import network as net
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
