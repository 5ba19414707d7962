"""What the plant needs to know of a run, as plain data: the plant imports nothing but ``bus``.

A validated scenario (``scenarios.spec``) becomes these settings in ``scenarios.spec.model.
plant_settings``; the plant's core, its lockstep policy and its process are built from them. SI
units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FollowerSettings:
    id: int
    mass_kg: float
    initial_state: tuple[float, ...]  # (q, q') at t = 0: m, m/s in the leader's frame
    desired: dict  # the desired motion's spec (plant.desired.DesiredMotion.from_spec)
    neighbours: tuple[int, ...]  # whose s_j it hears: the links it reports on


@dataclass(frozen=True)
class FaultSettings:
    kind: str  # kill, freeze, restart, kill_plant
    follower: int | None
    at_s: float
    until_s: float | None = None  # a freeze's end


@dataclass(frozen=True)
class PlantSettings:
    name: str
    followers: tuple[FollowerSettings, ...]
    # time
    dt_s: float
    steps: int
    tolerance_m: float
    startup_timeout_s: float
    step_timeout_s: float
    real_time_factor: float
    realtime: bool
    # dynamics (1): the leader's circular orbit, the leader, the disturbance w_i
    radius_m: float
    mu_m3_s2: float
    leader_mass_kg: float
    leader_thrust_n: tuple[float, float, float]
    disturbance_amplitude_m_s2: float
    thrust_limit_n: float
    thrust_limit_mode: str
    # recording
    record_flush_steps: int
    link_report_steps: int
    # degraded operation
    degraded_thrust: str
    hold_max_s: float
    freeze_limit_s: float
    reconnect_s: float
    on_loss: str
    faults: tuple[FaultSettings, ...]
    # transport
    topology: str
    lease_s: float
    # the law the agents fly (for the summary's analysis)
    law: str
    kappa1: float
    surface: dict | None  # a, b, g, h, p, q of (13), or None for no law

    @property
    def follower_ids(self) -> list[int]:
        return [f.id for f in self.followers]
