"""What one follower's agent needs of the run, read from the resolved scenario (plain data).

The plant hands every agent the resolved scenario as TOML text (defaults filled in, validated by
the plant's loader); an agent reads it with the standard library's ``tomllib`` and takes from it
only what its law, its links and its policies need. So an agent process needs neither pydantic
nor the scenario schema, and one definition (the schema) says what a valid scenario is.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass

from sff.agents.chebyshev import ChebyshevBasis
from sff.agents.law import Law, LawContext, LawError, LawGains, law_class
from sff.bus.network import LinkModel, build_link_model
from sff.bus.phases import sliding_hold_steps, step_phases, step_s
from sff.plant.desired import DesiredMotion, desired_spec, mean_motion_rad_s


class ConfigError(Exception):
    """The scenario an agent was given does not describe its follower (or is not a scenario)."""


@dataclass(frozen=True)
class RunSettings:
    """The run-wide values every agent of a run shares."""

    dt_s: float
    steps: int  # the run's length: a plant that leaves after the last step has ended the run
    step_timeout_s: float
    startup_timeout_s: float
    follower_ids: tuple[int, ...]  # scenario order: bit n of a State's membership is follower_ids[n]
    law: str
    neighbours_policy: str  # degraded.neighbours: "drop" or "hold"
    plant_grace_s: float
    checkpoint_every_steps: int
    topology: str  # bus.topology: "graph" (agents are peers) or "star" (agents are clients of the plant's router)
    realtime: bool = False  # sim.realtime: act on what has arrived, no waiting for the neighbours
    phases: int = 3  # 2: State -> Control, each s_i(k) sent with u_i(k) (``step_phases``); 3: State -> Sliding -> Control
    batch_sliding: bool = True  # bus.batch_sliding: a process of several puts its s_i in Batches where it can
    sliding_hold_steps: int = 1  # two phases: an agent of one follower may put H steps' s_i in one Batch (bus.phases)


@dataclass(frozen=True)
class FollowerConfig:
    id: int
    index: int  # position in the scenario's [[follower]] list
    neighbours: tuple[tuple[int, float], ...]  # (j, a_ij) for every graph neighbour j, in scenario order
    context: LawContext  # what the law is configured from
    links: dict[int, LinkModel]  # incoming link j -> id, per neighbour
    law: str = "nftsm-cnn"  # this follower's: [[follower]] law, else controller.law
    navigation_filter: object | None = None  # agents.navigation_filter.FilterSettings, or None: no filter

    def controller(self) -> Law:
        """The follower's law (agents.law): a shipped one, or the user's class, imported here."""
        try:
            return law_class(self.law).configure(self.context)
        except LawError as error:
            raise ConfigError(f"follower {self.id}: {error}") from None


MIN_PROCESS_NOISE_M_S2 = 1e-9  # the filter's process noise when the scenario has no disturbance


def disturbance_process_noise(data: dict, dt_s: float) -> float:
    """The filter's default process noise, from the disturbance's bound A (per axis): w varies
    slowly (the paper's: A sin(n t), A cos(2 n t), A sin(3 n t)), so it is taken as a random
    acceleration of variance A^2 / 2 and correlation time 1 / n, whose spectral density A^2 / n is,
    held over a step dt, a white acceleration of variance A^2 / (n dt). (Taken as white noise of
    variance A^2 a step, the filter grew three times too sure of itself over the paper's 60 s:
    a bias of A adds up over the filter's memory, a white noise only as its square root.)"""
    disturbance = data.get("disturbance", {})
    bound = float(disturbance.get("amplitude_m_s2", 0.0)) if disturbance.get("kind", "paper") == "paper" else 0.0
    n_rad_s = mean_motion_rad_s(float(data["orbit"]["mu_m3_s2"]), float(data["orbit"]["radius_m"]))
    return max(bound / math.sqrt(n_rad_s * dt_s), MIN_PROCESS_NOISE_M_S2)


def filter_settings(data: dict, follower: dict, mass_kg: float, dt_s: float):
    """The follower's navigation filter (``navigation.filter``), or None: what it is told of the
    noises (``filter_*`` keys, else the scenario's own noise levels), the orbit and the thrust limit.
    Imports numpy (agents.navigation_filter) only for a follower that flies the filter."""
    navigation = {**data.get("navigation", {}), **follower.get("navigation", {})}
    if navigation.get("filter", "none") == "none":
        return None
    from sff.agents.navigation_filter import FilterSettings

    position = navigation.get("filter_position_noise_m", navigation.get("position_noise_m"))
    velocity = navigation.get("filter_velocity_noise_m_s", navigation.get("velocity_noise_m_s", [0.0, 0.0, 0.0]))
    process = navigation.get("filter_process_noise_m_s2")
    if process is None:
        process = disturbance_process_noise(data, dt_s)
    plant = data["plant"]
    return FilterSettings(
        radius_m=float(data["orbit"]["radius_m"]), mu_m3_s2=float(data["orbit"]["mu_m3_s2"]), mass_kg=mass_kg,
        thrust_limit_n=float(plant["thrust_limit_n"]), thrust_limit_mode=str(plant["thrust_limit_mode"]),
        position_noise_m=tuple(float(x) for x in position),
        velocity_noise_m_s=tuple(float(x) for x in velocity) if min(velocity) > 0.0 else None,
        process_noise_m_s2=max(float(process), MIN_PROCESS_NOISE_M_S2), dt_s=dt_s)


def parse_scenario(text: str) -> dict:
    """The plant's scenario reply: TOML, or the JSON of the same values that an agent asking with
    ``format=json`` may get (``bus.messages.scenario_as_json``; a TOML document never begins
    with "{")."""
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as error:
            raise ConfigError(f"not a JSON scenario: {error}") from None
        if not isinstance(data, dict):
            raise ConfigError("not a JSON scenario: not an object")
        return data
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as error:
        raise ConfigError(f"not a TOML scenario: {error}") from None


def run_settings(data: dict) -> RunSettings:
    try:
        sim, degraded = data["sim"], data["degraded"]
        dt = step_s(sim)
        return RunSettings(
            dt_s=dt,
            steps=round(float(sim["duration_s"]) / dt),
            step_timeout_s=float(sim["step_timeout_s"]),
            startup_timeout_s=float(sim["startup_timeout_s"]),
            follower_ids=tuple(int(f["id"]) for f in data["follower"]),
            law=str(data["controller"]["law"]),
            neighbours_policy=str(degraded["neighbours"]),
            plant_grace_s=float(degraded["plant_grace_s"]),
            checkpoint_every_steps=max(1, round(float(degraded["checkpoint_every_s"]) / dt)),
            topology=str(data.get("bus", {}).get("topology", "graph")),
            realtime=bool(sim.get("realtime", False)),
            phases=step_phases(data)[0],
            batch_sliding=bool(data.get("bus", {}).get("batch_sliding", True)),
            sliding_hold_steps=sliding_hold_steps(data),
        )
    except (KeyError, TypeError, ValueError, ZeroDivisionError) as error:
        raise ConfigError(f"the scenario lacks or mistypes {error}") from None


def graph_neighbours(graph: dict, ids: list[int], only: int | None = None) -> dict[int, list[tuple[int, float]]]:
    """Each follower's neighbours (j, a_ij) in [[follower]] order, from the scenario's graph table:
    ``adjacency`` (a matrix in [[follower]] order) or ``edges`` ([i, j, a_ij] by id, each edge
    once). ``only``: that follower's alone."""
    wanted = ids if only is None else [only]
    if "edges" in graph:
        weights: dict[int, dict[int, float]] = {fid: {} for fid in wanted}
        for i, j, a in graph["edges"]:
            if i in weights:
                weights[i][j] = float(a)
            if j in weights:
                weights[j][i] = float(a)
        return {fid: [(j, weights[fid][j]) for j in ids if j in weights[fid]] for fid in wanted}
    rows, index = graph["adjacency"], {fid: n for n, fid in enumerate(ids)}
    return {fid: [(ids[j], float(a)) for j, a in enumerate(rows[index[fid]]) if a > 0.0] for fid in wanted}


def follower_config(data: dict, follower_id: int) -> FollowerConfig:
    """Everything follower ``follower_id``'s law and links need, from the resolved scenario."""
    try:
        ids = [int(f["id"]) for f in data["follower"]]
        if follower_id not in ids:
            raise ConfigError(f"follower id {follower_id} is not in the scenario (ids {ids})")
        index = ids.index(follower_id)
        follower = data["follower"][index]
        neighbours = tuple(graph_neighbours(data["graph"], ids, follower_id)[follower_id])
        c = data["controller"]
        orbit = data["orbit"]
        n_rad_s = mean_motion_rad_s(float(orbit["mu_m3_s2"]), float(orbit["radius_m"]))
        desired = DesiredMotion.from_spec(desired_spec(follower, orbit))
        gains = LawGains(
            a=c["a"], b=c["b"], g=c["g"], h=c["h"], p=c["p"], q=c["q"], nu=float(c["nu"]),
            k1=tuple(c["k1"]), k2=tuple(c["k2"]), kappa1=c["kappa1"], kappa2=c["kappa2"], iota=c["iota"],
            k_u=c["k_u"], sigma1=c["sigma1"], sigma2=c["sigma2"], switch_threshold=float(c["switch_threshold"]),
            rho=c["rho"], boundary_layer=c.get("boundary_layer"),
        )
        cheb = c.get("chebyshev", {})
        pos, vel, acc = desired.amplitudes(n_rad_s)
        floor = 1.0  # a stationary desired motion has zero rate amplitudes; its inputs are then 0 anyway
        basis = ChebyshevBasis(
            int(cheb.get("order", 2)),
            cheb.get("position_scale_m") or (pos or floor),
            cheb.get("velocity_scale_m_s") or (vel or floor),
            cheb.get("acceleration_scale_m_s2") or (acc or floor),
        )
        law = str(follower.get("law") or c["law"])
        options = {**c.get("options", {}), **follower.get("options", {}), **follower.get("pd", {})}
        context = LawContext(follower_id, float(follower["mass_kg"]), desired, n_rad_s, step_s(data["sim"]),
                             tuple(j for j, _ in neighbours), tuple(a for _, a in neighbours), gains, basis, options)
        seed = int(data["sim"]["seed"])
        links = {j: build_link_model(data.get("network", {}), seed, j, follower_id) for j, _ in neighbours}
        navigation_filter = filter_settings(data, follower, float(follower["mass_kg"]), step_s(data["sim"]))
    except ConfigError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, ZeroDivisionError) as error:
        raise ConfigError(f"the scenario does not describe follower {follower_id}: {type(error).__name__} {error}") from None
    return FollowerConfig(follower_id, index, neighbours, context, links, law, navigation_filter)
