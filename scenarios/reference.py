"""The whole formation in one process: the same numeric core, no bus.

Used by the tests as the oracle that the distributed swarm must reproduce exactly (without
network emulation), and handy for quick studies of gains.
"""

from __future__ import annotations

import numpy as np

from bus.network import LinkReceiver
from scenarios.model import build_controller, build_desired, build_dynamics, build_link_model, initial_state
from scenarios.schema import Scenario


def simulate(scenario: Scenario, steps: int | None = None, links_out: list | None = None) -> dict[str, np.ndarray]:
    """Run the scenario's lockstep loop in-process, network emulation included; returns the
    datasets of results.h5 (and, into links_out, the links' receivers)."""
    steps = scenario.sim.steps if steps is None else steps
    dt = scenario.sim.dt_s
    ids = scenario.follower_ids
    n = len(ids)
    dynamics = build_dynamics(scenario)
    desired = build_desired(scenario)
    controllers = [build_controller(scenario, i) for i in ids]
    neighbour_index = [[scenario.index_of(j) for j, _ in scenario.neighbours(i)] for i in ids]
    links = [[LinkReceiver(build_link_model(scenario, j, i), dt) for j, _ in scenario.neighbours(i)] for i in ids]
    closed_loop = scenario.controller.law != "none"
    sc_plant = scenario.plant
    q, v = initial_state(scenario)
    out = {name: np.zeros((steps, n, 3)) for name in ("q", "v", "q_des", "v_des", "u", "u_cmd", "s")}
    out["t"] = np.zeros(steps)
    out["weights_norm"] = np.zeros((steps, n))
    out["nn_active"] = np.zeros((steps, n), dtype=np.int8)
    for k in range(steps):
        t = k * dt
        q_d, v_d, _ = desired.evaluate(t)
        state = np.concatenate((q, v), axis=1)
        sliding = np.zeros((n, 3))
        for i, c in enumerate(controllers):
            c.prepare(t)
            sliding[i] = c.sliding(t, tuple(state[i].tolist()))
            out["nn_active"][k, i] = c.nn_active
            out["weights_norm"][k, i] = c.weights_norm
        command = np.zeros((n, 3))
        for i, c in enumerate(controllers):
            # each message of step k goes through its link's emulation, as in the agents
            delivered = tuple(
                link.receive(k, k, t, tuple(sliding[j].tolist()), 0.0) or link.advance_to(k)
                for j, link in zip(neighbour_index[i], links[i])
            )
            if closed_loop:
                command[i] = c.finish(delivered)
        q_next, v_next, thrust = dynamics.advance(t, dt, q, v, command, sc_plant.thrust_limit_n, sc_plant.thrust_limit_mode)
        out["t"][k] = t
        out["q"][k], out["v"][k], out["q_des"][k], out["v_des"][k] = q, v, q_d, v_d
        out["u"][k], out["u_cmd"][k], out["s"][k] = thrust, command, sliding
        if closed_loop:
            for c in controllers:
                c.advance(dt, t + dt)
        q, v = q_next, v_next
    if links_out is not None:
        links_out.extend(link for row in links for link in row)
    return out
