"""From a validated scenario to the numeric core's objects (dynamics, desired motion, laws)."""

from __future__ import annotations

import numpy as np

from agents.chebyshev import ChebyshevBasis
from agents.law import LawGains, NftsmCnnController
from bus import network as net
from plant.desired import DesiredTrajectory
from plant.dynamics import Orbit, RelativeDynamics
from scenarios.schema import Scenario


def orbit_of(scenario: Scenario) -> Orbit:
    return Orbit(radius_m=scenario.orbit.radius_m, mu_m3_s2=scenario.orbit.mu_m3_s2)


def build_dynamics(scenario: Scenario) -> RelativeDynamics:
    amplitude = scenario.disturbance.amplitude_m_s2 if scenario.disturbance.kind == "paper" else 0.0
    return RelativeDynamics(
        orbit_of(scenario),
        mass_kg=np.array([f.mass_kg for f in scenario.follower]),
        disturbance_amplitude_m_s2=amplitude,
        leader_thrust_n=np.array(scenario.leader.thrust_n),
        leader_mass_kg=scenario.leader.mass_kg,
    )


def build_desired(scenario: Scenario) -> DesiredTrajectory:
    return DesiredTrajectory.from_specs(
        scenario.mean_motion_rad_s, [f.desired.model_dump() for f in scenario.follower]
    )


def initial_state(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    x0 = np.array([f.initial_state for f in scenario.follower], dtype=float)
    return x0[:, :3].copy(), x0[:, 3:].copy()


def law_gains(scenario: Scenario) -> LawGains:
    c = scenario.controller
    return LawGains(
        a=c.a, b=c.b, g=c.g, h=c.h, p=c.p, q=c.q, nu=float(c.nu),
        k1=tuple(c.k1), k2=tuple(c.k2), kappa1=c.kappa1, kappa2=c.kappa2, iota=c.iota, k_u=c.k_u,
        sigma1=c.sigma1, sigma2=c.sigma2, switch_threshold=float(c.switch_threshold), rho=c.rho,
    )


def build_basis(scenario: Scenario, follower_id: int) -> ChebyshevBasis:
    """The follower's Chebyshev basis; absent scales default to its desired motion's amplitudes."""
    cheb = scenario.controller.chebyshev
    pos, vel, acc = build_desired(scenario).subset(scenario.index_of(follower_id)).amplitude()
    floor = 1.0  # a stationary desired motion has zero rate amplitudes; its inputs are then 0 anyway
    return ChebyshevBasis(
        cheb.order,
        cheb.position_scale_m or (float(pos[0]) or floor),
        cheb.velocity_scale_m_s or (float(vel[0]) or floor),
        cheb.acceleration_scale_m_s2 or (float(acc[0]) or floor),
    )


def build_controller(scenario: Scenario, follower_id: int) -> NftsmCnnController:
    neighbours = scenario.neighbours(follower_id)
    index = scenario.index_of(follower_id)
    return NftsmCnnController(
        law_gains(scenario),
        mass_kg=scenario.follower[index].mass_kg,
        basis=build_basis(scenario, follower_id),
        desired=build_desired(scenario).subset(index),
        neighbour_weights=np.array([w for _, w in neighbours]),
        delay_aware=scenario.controller.law == "nftsm-cnn-delay",
    )


def build_delay(spec, draws):
    if spec.kind == "none":
        return net.NoDelay()
    if spec.kind == "constant":
        return net.ConstantDelay(spec.value_s)
    if spec.kind == "sinusoid":
        return net.SinusoidDelay(spec.c_s, spec.amplitude_s, spec.omega_rad_s, spec.phase_rad)
    if spec.kind == "uniform":
        return net.JitterDelay("uniform", spec.low_s, spec.high_s, draws)
    if spec.kind == "normal":
        return net.JitterDelay("normal", spec.mean_s, spec.std_s, draws)
    if spec.kind == "lognormal":
        return net.JitterDelay("lognormal", spec.mu, spec.sigma, draws)
    return net.TraceDelay(np.array(spec.times_s), np.array(spec.delays_s), spec.at_end)


def build_loss(spec, draws):
    if spec.kind == "none":
        return net.NoLoss()
    if spec.kind == "bernoulli":
        return net.BernoulliLoss(spec.p, draws)
    return net.GilbertElliottLoss(spec.p_good_to_bad, spec.p_bad_to_good, spec.loss_good, spec.loss_bad, draws)


def build_link_model(scenario: Scenario, sender: int, receiver: int):
    """The emulated link sender -> receiver, with its own seeded random streams."""
    seed = scenario.sim.seed
    spec = scenario.network.link_spec(sender, receiver)

    def stream(purpose: int) -> net.DrawStream:
        return net.DrawStream(seed, sender, receiver, purpose)

    windows = [
        net.Window(p.start_s, p.end_s)
        for p in scenario.network.partition
        if sender in p.followers or receiver in p.followers or [sender, receiver] in p.links
    ]
    return net.LinkModel(
        sender, receiver,
        delay=build_delay(spec.delay, stream(net.DELAY)),
        loss=build_loss(spec.loss, stream(net.LOSS)),
        duplicate_p=spec.duplicate_p, reorder_p=spec.reorder_p, reorder_extra_s=spec.reorder_extra_s,
        delay_scale=scenario.network.delay_scale, partitions=windows,
        duplicate_draws=stream(net.DUPLICATE), reorder_draws=stream(net.REORDER),
        duplicate_delay_draws=stream(net.DUPLICATE_DELAY),
    )


def directed_links(scenario: Scenario) -> list[tuple[int, int]]:
    """Every (sender, receiver) pair of the graph, sorted."""
    return sorted((j, i) for i in scenario.follower_ids for j, _ in scenario.neighbours(i))
