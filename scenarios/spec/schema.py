"""The scenario schema: every key a scenario TOML may hold, its type, unit, range and default.

Validation is strict: unknown keys, wrong types and out-of-range values are errors. The
loader (``scenarios.spec.loader``) turns pydantic's errors into messages that name the file, the
key, what was expected and what was found.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Optional

import numpy as np
from annotated_types import Len
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PrivateAttr, create_model, model_validator

from sff.agents.config import graph_neighbours
from sff.agents.law import LAWS, USER_LAW
from sff.plant.desired import mean_motion_rad_s

EARTH_MU_M3_S2 = 3.986004418e14  # the paper does not print mu; the standard Earth value
MIN_DRAG_PERIGEE_ALTITUDE_M = 100e3  # below this, drag brings an orbit down within a revolution
MAX_STEPS = 1e9  # control steps of a run, and integration steps (duration_s / dt_s)
# The largest seed: numpy's SeedSequence takes any integer >= 0, TOML (scenario.toml, the agents'
# copy of the scenario) none above a signed 64-bit integer.
MAX_SEED = 2**63 - 1

Vector3 = Annotated[list[float], Len(3, 3)]
Vector6 = Annotated[list[float], Len(6, 6)]
PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vector6Finite = Annotated[list[FiniteFloat], Len(6, 6)]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, validate_default=True)


class Sim(Section):
    duration_s: PositiveFloat = 60.0
    dt_s: PositiveFloat = 0.01  # the plant's integration step (RK4)
    # The agents' step: they control once per period and the plant holds the thrust over its
    # period / dt_s integration steps (zero-order hold). Steps, delays, faults and the record count
    # control steps. Absent: dt_s (the paper's loop, one integration step per control).
    control_period_s: PositiveFloat | None = None
    seed: Annotated[int, Field(ge=0, le=MAX_SEED)] = 1
    tolerance_m: PositiveFloat = 0.01  # |e_i1| bound for "converged" and settle time
    step_timeout_s: PositiveFloat = 10.0  # longest wait for any message within a step
    startup_timeout_s: PositiveFloat = 60.0  # longest wait for every process to be live before step 0
    real_time_factor: NonNegativeFloat = 0.0  # pace simulated time at this many times wall time; 0 = as fast as possible
    # No lockstep barrier: each step lasts dt_s / real_time_factor of wall time, the agents act on
    # what has arrived, a control later than its step is a deadline miss (degraded.thrust applies).
    realtime: bool = False
    # The lockstep's step: "auto" - two phases (State -> Control, each s_i sent with its control)
    # where every link's delay is bounded below for the whole run, so that no law uses a
    # neighbour's s_j of the current step (agents.config.step_phases), else three (State -> Sliding
    # -> Control); "three" - always three. The same trajectories either way; summary.json says which.
    phases: Literal["auto", "three"] = "auto"

    @model_validator(mode="after")
    def _steps(self) -> Sim:
        if self.realtime and self.real_time_factor <= 0.0:
            raise ValueError("realtime = true needs real_time_factor > 0 (the wall-clock pace, e.g. 1.0)")
        step_name = "dt_s" if self.control_period_s is None else "control_period_s"
        if self.duration_s < self.step_s * (1.0 - 1e-6):  # a run is at least one (control) step
            raise ValueError(f"{step_name} ({self.step_s:g} s) is longer than the run (duration_s = {self.duration_s:g} "
                             f"s); expected duration_s >= {step_name}, a run of at least one step")
        if self.control_period_s is not None:
            substeps = self.control_period_s / self.dt_s
            if round(substeps) < 1 or abs(substeps - round(substeps)) > 1e-6 * substeps:
                raise ValueError(f"control_period_s ({self.control_period_s}) must be a whole multiple of dt_s "
                                 f"({self.dt_s}); found {substeps:.6g} integration steps per control period")
        integration_steps = self.duration_s / self.dt_s  # at least the control steps (a period is >= dt_s)
        if not math.isfinite(integration_steps) or integration_steps > MAX_STEPS:
            raise ValueError(f"duration_s / dt_s must be at most {MAX_STEPS:.0e} integration steps; found "
                             f"{integration_steps:.3g}")
        steps = self.duration_s / self.step_s
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
            raise ValueError(
                f"duration_s ({self.duration_s}) must be a whole number of steps of {step_name} ({self.step_s}); "
                f"found {steps:.6g} steps"
            )
        return self

    @property
    def step_s(self) -> float:
        """The length of one (control) step: what the lockstep, the record and the agents count."""
        return self.dt_s if self.control_period_s is None else self.control_period_s

    @property
    def substeps(self) -> int:
        """Integration steps per control step."""
        return int(round(self.step_s / self.dt_s))

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.step_s))


def key_by_key(model: type[Section], name: str, doc: str) -> type[Section]:
    """``model``'s keys with their types and ranges, each optional (absent: None): the table of one
    spacecraft whose keys replace a run-wide table's one by one."""
    def optional(field):
        annotation = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
        return Optional[annotation], None  # noqa: UP045 - a runtime-built annotation

    return create_model(name, __base__=Section, __doc__=doc,
                        **{key: optional(field) for key, field in model.model_fields.items()})


class Orbit(Section):
    """The leader's orbit at t = 0. The relative dynamics (1) need it circular; the inertial plant
    (plant.dynamics = "inertial", or any force of [plant.forces]) takes it from these elements."""

    radius_m: PositiveFloat = 6728e3  # the semi-major axis a (the radius of a circular orbit)
    mu_m3_s2: PositiveFloat = EARTH_MU_M3_S2
    eccentricity: Annotated[float, Field(ge=0.0, lt=0.9, allow_inf_nan=False)] = 0.0
    inclination_deg: Annotated[float, Field(ge=0.0, le=180.0, allow_inf_nan=False)] = 0.0
    raan_deg: FiniteFloat = 0.0
    arg_perigee_deg: FiniteFloat = 0.0
    true_anomaly_deg: FiniteFloat = 0.0


class Body(Section):
    """A spacecraft's surfaces for drag and solar radiation pressure ([spacecraft], the defaults of every
    spacecraft; [leader] and [[follower]] may give their own)."""

    drag_area_m2: NonNegativeFloat = 0.01  # cross-section A of a 1 kg cubesat-like body
    drag_coefficient: NonNegativeFloat = 2.2  # C_d
    srp_area_m2: NonNegativeFloat = 0.01
    reflectivity: Annotated[float, Field(ge=0.0, le=2.0, allow_inf_nan=False)] = 1.3  # C_r: 1 absorbs, 2 mirrors


BODY_KEYS = tuple(Body.model_fields)
Surfaces = key_by_key(Body, "Surfaces", "A spacecraft's own surfaces (absent: [spacecraft]'s).")


class Leader(Surfaces):
    mass_kg: PositiveFloat = 1.0
    thrust_n: Annotated[list[FiniteFloat], Len(3, 3)] = [0.0, 0.0, 0.0]  # u_l of (1), held constant


class Forces(Section):
    """[plant.forces]: what acts on every spacecraft besides the Earth's central gravity (plant.forces)."""

    j2: bool = False  # the Earth's oblateness
    zonal_degree: Annotated[int, Field(ge=2, le=6)] | None = None  # with j2: J2 .. J_degree (default 2)
    drag: bool = False
    atmosphere: Literal["exponential"] = "exponential"  # Vallado's piecewise exponential model
    rotating_atmosphere: bool = True  # the air co-rotates with the Earth
    density_scale: PositiveFloat = 1.0  # multiplies the model's density (solar activity)
    srp: bool = False  # solar radiation pressure on a cannonball
    shadow: bool = True  # ... switched off in the Earth's cylindrical shadow
    third_body: bool = False  # the Sun's and the Moon's gravity
    epoch_utc: str = "2026-03-20T12:00:00"  # t = 0 (UTC, ISO 8601): where the Sun and the Moon are

    @model_validator(mode="after")
    def _consistent(self) -> Forces:
        if self.zonal_degree is not None and not self.j2:
            raise ValueError(f"zonal_degree = {self.zonal_degree} needs j2 = true (the zonal terms J2..J_degree)")
        if self.j2 and self.zonal_degree is None:
            self.zonal_degree = 2
        from datetime import datetime

        try:
            datetime.fromisoformat(self.epoch_utc.replace("Z", "+00:00"))
        except ValueError:
            raise ValueError(f"epoch_utc must be an ISO 8601 instant such as \"2026-03-20T12:00:00\"; found "
                             f"{self.epoch_utc!r}") from None
        return self

    @property
    def any(self) -> bool:
        return self.j2 or self.drag or self.srp or self.third_body


class Plant(Section):
    thrust_limit_n: PositiveFloat = 2.0  # u_max of the example
    thrust_limit_mode: Literal["per_axis", "norm"] = "per_axis"
    # results.h5 gets a block (and a flush) every this many steps; the journal holds the rest
    record_flush_steps: Annotated[int, Field(ge=1, le=100_000)] = 250
    # every this many steps the plant asks the agents for their links' records and appends them to
    # results.h5 (the agents then forget them: flat memory); 0 = only once, at the end
    link_report_steps: Annotated[int, Field(ge=0, le=10_000_000)] = 2000
    # "relative": the paper's (1) about a circular two-body orbit; "inertial": leader and followers in ECI
    # under [plant.forces] (plant.inertial); "auto": inertial when a force is on or the orbit is eccentric
    dynamics: Literal["auto", "relative", "inertial"] = "auto"
    forces: Forces = Forces()


class Disturbance(Section):
    kind: Literal["paper", "none"] = "paper"
    amplitude_m_s2: NonNegativeFloat = 1e-6  # 0.001 mN on 1 kg


class Chebyshev(Section):
    order: Annotated[int, Field(ge=1, le=10)] = 2
    # Input scales; when absent each follower uses the amplitudes of its own desired trajectory.
    position_scale_m: PositiveFloat | None = None
    velocity_scale_m_s: PositiveFloat | None = None
    acceleration_scale_m_s2: PositiveFloat | None = None


def _law_name(name: str) -> str:
    """A shipped law (agents.law.LAWS) or a user's class "package.module:Class" (imported by the agents)."""
    if name not in LAWS and not USER_LAW.match(name):
        raise ValueError(f"expected a shipped law ({', '.join(repr(n) for n in LAWS)}) or a user's class "
                         f"\"package.module:Class\"")
    return name


LawName = Annotated[str, AfterValidator(_law_name)]


class Controller(Section):
    law: LawName = "nftsm-cnn"
    options: dict[str, Any] = {}  # the law's own parameters (a user's law reads them from LawContext.options)
    a: PositiveFloat = 0.002
    b: PositiveFloat = 0.2
    g: PositiveFloat = 1.2
    h: PositiveFloat = 1.0
    p: PositiveFloat = 10.0
    q: PositiveFloat = 9.0
    nu: PositiveFloat | None = None  # exponent of K_2 sig^nu(s); the paper prints nu = p/q
    k1: Annotated[list[PositiveFloat], Len(3, 3)] = [0.2, 0.2, 0.2]
    k2: Annotated[list[PositiveFloat], Len(3, 3)] = [0.02, 0.02, 0.02]
    kappa1: NonNegativeFloat = 10.0
    kappa2: NonNegativeFloat = 2.0
    iota: PositiveFloat = 0.008
    k_u: PositiveFloat = 0.2785
    sigma1: NonNegativeFloat = 100.0
    sigma2: NonNegativeFloat = 0.001
    switch_threshold: NonNegativeFloat | None = None  # F_iM of (15); the paper leaves it open, default kappa2
    rho: NonNegativeFloat = 1.0  # rho_i of (43), used only by law "nftsm-cnn-delay"
    # The boundary layer's width phi, in the units of s_i (m): the sliding-mode laws' sign(s) becomes
    # sat(s / phi) (agents.law.NftsmCnnController.sliding). Absent: the paper's law.
    boundary_layer: PositiveFloat | None = None
    chebyshev: Chebyshev = Chebyshev()

    @model_validator(mode="after")
    def _exponents(self) -> Controller:
        if not 1.0 < self.p / self.q < 2.0:
            raise ValueError(f"p/q must lie in (1, 2) for (13); found p/q = {self.p}/{self.q} = {self.p / self.q:.4g}")
        if not self.g / self.h > self.p / self.q:
            raise ValueError(
                f"g/h must exceed p/q for (13); found g/h = {self.g / self.h:.4g}, p/q = {self.p / self.q:.4g}"
            )
        if self.nu is None:
            self.nu = self.p / self.q
        if self.switch_threshold is None:
            self.switch_threshold = self.kappa2
        return self


class Graph(Section):
    """The communication graph, undirected and weighted, in one of two forms: ``adjacency``, the
    symmetric a_ij over the followers in the order of [[follower]]; or ``edges``, ``[i, j, a_ij]``
    by follower id, each edge once - what a [formation] resolves to (a 1,000-follower ring is
    1,000 edges, not a million entries)."""

    adjacency: list[list[NonNegativeFloat]] | None = None
    edges: list[list[int | float]] | None = None

    @model_validator(mode="after")
    def _shape(self) -> Graph:
        if (self.adjacency is None) == (self.edges is None):
            raise ValueError("give the graph as adjacency (a matrix) or as edges ([i, j, a_ij] by follower id), "
                             f"{'not both' if self.adjacency is not None else 'found neither'}")
        if self.edges is not None:
            seen = set()
            for k, edge in enumerate(self.edges):
                if len(edge) != 3 or not all(type(v) is int and 1 <= v <= 9999 for v in edge[:2]) or \
                        not (math.isfinite(edge[2]) and edge[2] > 0.0):
                    raise ValueError(f"edges.{k}: expected [i, j, a_ij] with follower ids i, j and a_ij > 0, found {edge}")
                i, j, _ = edge
                if i == j:
                    raise ValueError(f"edges.{k} = [{i}, {j}, ...]: no self-loops")
                if (min(i, j), max(i, j)) in seen:
                    raise ValueError(f"edges.{k}: the edge between {i} and {j} is given twice (each edge once: the graph "
                                     "is undirected)")
                seen.add((min(i, j), max(i, j)))
            return self
        a = self.adjacency
        n = len(a)
        for i, row in enumerate(a):
            if len(row) != n:
                raise ValueError(f"adjacency must be square; row {i} has {len(row)} entries, expected {n}")
        m = np.asarray(a, dtype=float) if n else np.zeros((0, 0))
        if n and np.any(np.diag(m) != 0.0):
            raise ValueError(f"adjacency diagonal must be zero (no self-loops); found {np.diag(m).tolist()}")
        if n and not np.array_equal(m, m.T):
            i, j = np.argwhere(m != m.T)[0]
            raise ValueError(
                f"adjacency must be symmetric (undirected graph); a[{i}][{j}] = {m[i, j]} but a[{j}][{i}] = {m[j, i]}"
            )
        return self


class Desired(Section):
    kind: Literal["pco", "along_track"] = "pco"
    rho_m: NonNegativeFloat = 0.0  # pco radius
    phase_deg: FiniteFloat = 0.0  # pco phase phi
    offset_m: FiniteFloat = 0.0  # along_track station on x


class PdGains(Section):
    """u_i = m_i (q_id'' - kp e_i1 - kd e_i2): a follower's law "pd" (docs/PROTOCOL.md)."""

    kp_per_s2: NonNegativeFloat = 0.25
    kd_per_s: NonNegativeFloat = 0.7


class Actuator(Section):
    """How a follower's thrusters turn the command into thrust, in the order applied (plant.actuators):
    the command of delay_steps steps ago, the thrust limit, quantised per axis to quantum_n, an axis
    below the minimum impulse bit (|u_k| T < min_impulse_n_s, T the control period) not fired, the
    magnitude scaled by 1 + scale_error, rotated by misalignment_deg about misalignment_axis, and
    Gaussian noise of noise_n (per firing axis) added. On/off thrusters (on_off, pwm) take the thrust
    limit's place: +-thrust_limit_n per axis, over the period or a pulse of it. [actuator] holds every
    follower's; a follower's own [follower.actuator] keys replace them."""

    scale_error: Annotated[float, Field(gt=-1.0, le=1.0, allow_inf_nan=False)] = 0.0
    misalignment_deg: Annotated[float, Field(ge=0.0, le=90.0, allow_inf_nan=False)] = 0.0
    misalignment_axis: Vector3 | None = None  # absent: a direction drawn from the run's seed, per follower
    noise_n: NonNegativeFloat = 0.0
    min_impulse_n_s: NonNegativeFloat = 0.0
    quantum_n: NonNegativeFloat = 0.0
    delay_steps: Annotated[int, Field(ge=0, le=10_000)] = 0
    isp_s: PositiveFloat | None = None  # specific impulse: the true mass falls by |u| / (Isp g0); absent: constant
    # On/off thrusters (plant.actuators.Thrusters), per axis, in place of the thrust limit's proportional
    # thrust: a Schmitt trigger fires +-thrust_limit_n once |u| exceeds on_threshold_n and stops once it
    # falls below off_threshold_n (absent: on_threshold_n, no hysteresis); a firing lasts at least
    # min_on_time_s. pwm: full thrust for |u| / thrust_limit_n of the control period (in whole
    # integration steps sim.dt_s), the rest off; with on_off too, only while the trigger is on.
    on_off: bool = False
    on_threshold_n: NonNegativeFloat = 0.0
    off_threshold_n: NonNegativeFloat | None = None
    min_on_time_s: NonNegativeFloat = 0.0
    pwm: bool = False

    @model_validator(mode="after")
    def _axis(self) -> Actuator:
        if self.misalignment_axis is not None and not math.hypot(*self.misalignment_axis) > 0.0:
            raise ValueError("misalignment_axis must be a non-zero vector")
        return self


ActuatorOverride = key_by_key(Actuator, "ActuatorOverride", "A follower's own [follower.actuator] keys.")


NonNegativeVector3 = Annotated[list[NonNegativeFloat], Len(3, 3)]


class Navigation(Section):
    """What a follower's agent receives of its state: the truth plus a fixed bias and seeded Gaussian noise,
    per axis of the leader's frame (plant.navigation). [navigation] holds every follower's; a follower's
    own [follower.navigation] keys replace them."""

    position_noise_m: NonNegativeVector3 = [0.0, 0.0, 0.0]  # standard deviations
    velocity_noise_m_s: NonNegativeVector3 = [0.0, 0.0, 0.0]
    position_bias_m: Vector3 = [0.0, 0.0, 0.0]
    velocity_bias_m_s: Vector3 = [0.0, 0.0, 0.0]
    # The agent's relative navigation filter (agents.navigation_filter): "ekf" flies the estimate of
    # an extended Kalman filter on (1) fed by the measured state, "none" the measured state itself.
    filter: Literal["none", "ekf"] = "none"
    # What the filter is told (absent: the noises above, and the disturbance's amplitude as the
    # process noise). A zero velocity noise: the filter does not use the measured velocity.
    filter_position_noise_m: NonNegativeVector3 | None = None
    filter_velocity_noise_m_s: NonNegativeVector3 | None = None
    filter_process_noise_m_s2: NonNegativeFloat | None = None


NAVIGATION_ERROR_KEYS = ("position_noise_m", "velocity_noise_m_s", "position_bias_m", "velocity_bias_m_s")
NavigationOverride = key_by_key(Navigation, "NavigationOverride", "A follower's own [follower.navigation] keys.")


class Follower(Surfaces):
    id: Annotated[int, Field(ge=1, le=9999)]
    mass_kg: PositiveFloat = 1.0
    # The initial state and the desired motion, each given one of two ways: in the leader's frame, or as
    # relative orbital elements a [da, dlambda, dex, dey, dix, diy] in metres (plant.roe).
    initial_state: Vector6Finite | None = None  # [x, y, z, vx, vy, vz] in m and m/s
    initial_roe_m: Vector6Finite | None = None
    desired: Desired | None = None
    desired_roe_m: Vector6Finite | None = None
    # This follower's law, where it differs from controller.law (a mixed formation, or a foreign
    # agent's): "none" commands zero thrust, "pd" the law of PdGains; every law sends s_i (13).
    law: LawName | None = None
    options: dict[str, Any] = {}  # this follower's law parameters, over controller.options
    pd: PdGains | None = None  # the gains of law "pd" (defaults filled in when law = "pd")
    # The plant's: the true mass at t = 0 (absent: mass_kg; the law always uses mass_kg), the surfaces
    # (Surfaces; absent: [spacecraft]'s), and this follower's own actuator and navigation errors.
    true_mass_kg: PositiveFloat | None = None
    actuator: ActuatorOverride | None = None
    navigation: NavigationOverride | None = None

    @model_validator(mode="after")
    def _one_form_each(self) -> Follower:
        for state, roe, what in (("initial_state", "initial_roe_m", "in the leader's frame"),
                                 ("desired", "desired_roe_m", "a table of kind pco or along_track")):
            given = [key for key in (state, roe) if getattr(self, key) is not None]
            if len(given) != 1:
                found = " and ".join(given) if given else f"neither {state} nor {roe}"
                raise ValueError(f"follower {self.id} gives {found}; expected exactly one of {state} ({what}) and {roe} "
                                 f"(relative orbital elements, m)")
        return self

    @model_validator(mode="after")
    def _pd_gains(self) -> Follower:
        if self.pd is not None and self.law != "pd":
            raise ValueError(f"follower {self.id} has a [pd] table but law = {self.law!r}; set law = \"pd\" or remove it")
        if self.law == "pd" and self.pd is None:
            self.pd = PdGains()
        return self


Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


# -- network emulation (per directed link j -> i) --------------------------------------------
class NoDelaySpec(Section):
    kind: Literal["none"]


class ConstantDelaySpec(Section):
    kind: Literal["constant"]
    value_s: NonNegativeFloat


class SinusoidDelaySpec(Section):
    """T(t) = c_s + amplitude_s sin(omega_rad_s t + phase_rad), the form of the paper's (51)."""

    kind: Literal["sinusoid"]
    c_s: NonNegativeFloat
    amplitude_s: FiniteFloat
    omega_rad_s: FiniteFloat
    phase_rad: FiniteFloat = 0.0

    @model_validator(mode="after")
    def _non_negative(self) -> SinusoidDelaySpec:
        if self.c_s - abs(self.amplitude_s) < 0:
            raise ValueError(
                f"the delay c_s - |amplitude_s| = {self.c_s - abs(self.amplitude_s):g} s would be negative; "
                f"expected c_s >= |amplitude_s|"
            )
        return self


class UniformDelaySpec(Section):
    kind: Literal["uniform"]
    low_s: NonNegativeFloat
    high_s: NonNegativeFloat

    @model_validator(mode="after")
    def _order(self) -> UniformDelaySpec:
        if self.high_s < self.low_s:
            raise ValueError(f"high_s ({self.high_s}) must be >= low_s ({self.low_s})")
        return self


class NormalDelaySpec(Section):
    """Normal(mean_s, std_s) truncated at 0."""

    kind: Literal["normal"]
    mean_s: FiniteFloat
    std_s: PositiveFloat


class LogNormalDelaySpec(Section):
    """exp(Normal(mu, sigma)) seconds."""

    kind: Literal["lognormal"]
    mu: FiniteFloat
    sigma: PositiveFloat


class TraceDelaySpec(Section):
    """Replay of a (time_s, delay_s) CSV measured on a real network, interpolated linearly.

    ``file`` is read when the scenario is loaded (relative to the scenario file) and replaced by
    ``times_s`` and ``delays_s`` in the resolved scenario, so every process has the trace."""

    kind: Literal["trace"]
    file: str | None = None
    times_s: list[FiniteFloat] | None = None
    delays_s: list[NonNegativeFloat] | None = None
    at_end: Literal["hold", "loop"] = "hold"

    @model_validator(mode="after")
    def _data(self) -> TraceDelaySpec:
        if self.times_s is None or self.delays_s is None:
            raise ValueError("a trace needs `file` (a CSV of time_s, delay_s) or inline times_s and delays_s")
        if len(self.times_s) != len(self.delays_s) or not self.times_s:
            raise ValueError(f"times_s and delays_s must be non-empty and of equal length "
                             f"(found {len(self.times_s)} and {len(self.delays_s)})")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:])):
            raise ValueError("times_s must be strictly increasing")
        return self


DelaySpec = Annotated[
    NoDelaySpec | ConstantDelaySpec | SinusoidDelaySpec | UniformDelaySpec | NormalDelaySpec | LogNormalDelaySpec
    | TraceDelaySpec,
    Field(discriminator="kind"),
]


class NoLossSpec(Section):
    kind: Literal["none"]


class BernoulliLossSpec(Section):
    kind: Literal["bernoulli"]
    p: Probability


class GilbertElliottLossSpec(Section):
    """Bursty loss: a two-state chain (good/bad) stepped once per message."""

    kind: Literal["gilbert_elliott"]
    p_good_to_bad: Probability
    p_bad_to_good: Probability
    loss_good: Probability = 0.0
    loss_bad: Probability = 1.0


LossSpec = Annotated[NoLossSpec | BernoulliLossSpec | GilbertElliottLossSpec, Field(discriminator="kind")]


class LinkSpec(Section):
    delay: DelaySpec = NoDelaySpec(kind="none")
    loss: LossSpec = NoLossSpec(kind="none")
    duplicate_p: Probability = 0.0  # a delivered message is delivered again 1-3 steps later
    reorder_p: Probability = 0.0  # a message is held back by reorder_extra_s, so later ones overtake it
    reorder_extra_s: NonNegativeFloat = 0.05


class LinkOverride(Section):
    """A per-link override: the keys given replace the default's."""

    model_config = ConfigDict(extra="forbid", strict=True, validate_default=True, populate_by_name=True)
    sender: Annotated[int, Field(alias="from", ge=1)]
    receiver: Annotated[int, Field(alias="to", ge=1)]
    delay: DelaySpec | None = None
    loss: LossSpec | None = None
    duplicate_p: Probability | None = None
    reorder_p: Probability | None = None
    reorder_extra_s: NonNegativeFloat | None = None


class Partition(Section):
    """From start_s to end_s nothing is delivered on the named links, or on every link to or from
    the named followers (a message is dropped if it is sent or due inside the window)."""

    start_s: NonNegativeFloat
    end_s: NonNegativeFloat
    followers: list[Annotated[int, Field(ge=1)]] = []
    links: list[Annotated[list[Annotated[int, Field(ge=1)]], Len(2, 2)]] = []

    @model_validator(mode="after")
    def _window(self) -> Partition:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        if not self.followers and not self.links:
            raise ValueError("a partition names `followers` or `links` (pairs [from, to])")
        return self


class Network(Section):
    default: LinkSpec = LinkSpec()
    delay_scale: NonNegativeFloat = 1.0  # multiplies every imposed delay (for delay-margin sweeps)
    # Whose time T_ij is a function of (a trace's time_s column too): "receive" - at step time t the
    # receiver uses the newest message sent at or before t - T_ij(t), the paper's s_j(t - T_ij(t));
    # "send" - a message sent at tau arrives at tau + T_ij(tau).
    delay_reference: Literal["receive", "send"] = "receive"
    link: list[LinkOverride] = []
    partition: list[Partition] = []

    def link_spec(self, sender: int, receiver: int) -> LinkSpec:
        spec = self.default
        for override in self.link:
            if (override.sender, override.receiver) == (sender, receiver):
                changes = {k: v for k, v in override.model_dump(exclude={"sender", "receiver"}).items() if v is not None}
                spec = LinkSpec.model_validate({**spec.model_dump(), **changes})
        return spec


class Fault(Section):
    """One scheduled fault, executed by the launcher when the plant reaches the step of ``at_s``.

    kill: SIGKILL follower's process; freeze: SIGSTOP it at at_s and SIGCONT at until_s;
    restart: start a new process for a follower that is not running (after a kill);
    kill_plant: SIGKILL the plant."""

    kind: Literal["kill", "freeze", "restart", "kill_plant"]
    at_s: NonNegativeFloat
    follower: Annotated[int, Field(ge=1)] | None = None
    until_s: NonNegativeFloat | None = None

    @model_validator(mode="after")
    def _fields(self) -> Fault:
        if self.kind != "kill_plant" and self.follower is None:
            raise ValueError(f"a {self.kind} fault names its `follower`")
        if self.kind == "freeze" and (self.until_s is None or self.until_s <= self.at_s):
            raise ValueError(f"a freeze needs until_s after at_s ({self.at_s}); found {self.until_s}")
        if self.kind != "freeze" and self.until_s is not None:
            raise ValueError(f"until_s belongs to freeze faults, not {self.kind}")
        return self


class Degraded(Section):
    """When a follower is gone, and what the run does while it is (plant.lockstep)."""

    # Wall time. A follower awaited in a step that answers nothing for freeze_limit_s is gone (frozen);
    # one whose token vanished, or whose queryable is nowhere, is gone once reconnect_s pass without an
    # answer from it (a link that Zenoh re-opens answers within milliseconds; a killed process never).
    freeze_limit_s: Annotated[float, Field(gt=0.0, le=3600.0, allow_inf_nan=False)] = 10.0
    reconnect_s: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] = 0.5
    # A follower whose thrust is substituted without a scheduled fault to explain it: the run goes on and
    # ends degraded (exit 1), or ends at once.
    on_loss: Literal["continue", "fail"] = "continue"
    thrust: Literal["zero", "hold"] = "zero"  # the plant applies zero thrust, or holds the last command
    hold_max_s: NonNegativeFloat = 1.0  # ... for at most this long (sim), then zero
    neighbours: Literal["drop", "hold"] = "drop"  # neighbours drop it from (14), or hold its last s_j
    plant_grace_s: PositiveFloat = 2.0  # agents wait this long (wall) for a vanished plant to come back
    checkpoint_every_s: PositiveFloat = 1.0  # agents send W_i to the plant this often (sim time)


class Bus(Section):
    # Zenoh's transport lease: a link silent this long is closed (its process's tokens with it). Not the
    # freeze detector (degraded.freeze_limit_s): long, so that a process briefly frozen keeps its links
    # and what was sent to it meanwhile.
    lease_s: Annotated[float, Field(ge=0.05, le=600.0, allow_inf_nan=False)] = 10.0
    # "graph": peers wired along the formation's graph (each agent process connects to the plant and
    # to its neighbours' processes); "star": the plant is a Zenoh router, the agents its clients.
    topology: Literal["graph", "star"] = "graph"
    # A process of several followers puts its followers' s_i of a step in one Batch (slidings/<Z>) for
    # the processes that take Batches, instead of one put per s_i; false: one put per s_i (the same
    # result: each s_i still goes through its own link's emulation).
    batch_sliding: bool = True


class Processes(Section):
    followers_per_process: Annotated[int, Field(ge=1, le=1000)] = 1  # followers hosted by one agent process
    # sff run pins each process to one CPU (the plant to the first, agent processes round robin over
    # the rest): true, false, or "auto" (pinned when every process has a CPU of its own and the run is
    # the only one on the machine; see scenarios.launch.launcher.cpu_assignment).
    pin_cpus: bool | Literal["auto"] = "auto"


class Safety(Section):
    """How close the spacecraft may come (plant.safety): every run reports its minimum distances; a
    keep-out makes coming closer an event of the run."""

    # A sphere of this radius about each spacecraft (the leader included) that no other spacecraft's
    # centre may enter: a violation when a pair's centre distance is below keep_out_m. Absent: none.
    keep_out_m: PositiveFloat | None = None
    # What a violation does: a warning; a degraded result (exit 1); or the run fails at that step (exit 1).
    on_violation: Literal["warn", "degrade", "fail"] = "warn"

    @model_validator(mode="after")
    def _needs_a_keep_out(self) -> Safety:
        if self.on_violation != "warn" and self.keep_out_m is None:
            raise ValueError(f"on_violation = \"{self.on_violation}\" acts on a violation of the keep-out; give "
                             "safety.keep_out_m (the least centre distance allowed, m)")
        return self


def check_navigation(navigation: Navigation | Section, where: str, radius_m: float, orbital_speed_m_s: float) -> None:
    """A navigation error no larger than the orbit: a bias (or a noise's standard deviations, as a
    vector) of the orbit radius would put the measured follower on the other side of the Earth, and
    one of the orbital speed would reverse its orbit; neither is a measurement of a formation (the
    relative dynamics (1) hold near the leader), and the law's arithmetic overflows long before
    (a bias of 1e300 m killed every agent with an OverflowError). The same bounds as initial_state."""
    for key, bound, unit, what in (("position_bias_m", radius_m, "m", "the orbit radius"),
                                   ("position_noise_m", radius_m, "m", "the orbit radius"),
                                   ("velocity_bias_m_s", orbital_speed_m_s, "m/s", "the orbital speed"),
                                   ("velocity_noise_m_s", orbital_speed_m_s, "m/s", "the orbital speed")):
        vector = getattr(navigation, key)
        if vector is not None and not math.hypot(*vector) < bound:
            raise ValueError(f"{where}.{key}: |{vector}| = {math.hypot(*vector):.3g} {unit}; expected less than {what} "
                             f"({bound:.4g} {unit}), or the measured follower is not near the leader")


@dataclass(frozen=True)
class PropellantBurn:
    """What a follower's thrusters burn at the thrust limit, against what it has to burn
    (plant.actuators: the mass falls by T F / (Isp g0) a step, down to a dry MASS_FLOOR of the
    initial mass). F is the thrust limit's largest applied magnitude, scaled by 1 + scale_error:
    the axes' sum for per-axis thrusters (3 u_max), u_max for a single engine (noise aside)."""

    isp_s: float
    thrust_n: float
    step_s: float  # the control period: the thrust is held over it
    propellant_kg: float
    dry_fraction: float

    @property
    def per_step_kg(self) -> float:
        from sff.plant.settings import STANDARD_GRAVITY_M_S2

        return self.step_s * self.thrust_n / (self.isp_s * STANDARD_GRAVITY_M_S2)

    @property
    def steps_to_dry(self) -> int:
        """Control steps at the thrust limit until only the dry mass is left."""
        return math.ceil(self.propellant_kg / self.per_step_kg)

    @property
    def min_isp_s(self) -> float:
        """The Isp at which one step at the thrust limit burns exactly the propellant."""
        return self.isp_s * self.per_step_kg / self.propellant_kg


def propellant_burn(scenario: Scenario, follower: Follower, actuator: Actuator) -> PropellantBurn | None:
    """The worst case of a follower's propellant (None: no isp_s, the mass stays)."""
    if actuator.isp_s is None:
        return None
    from sff.plant.settings import MASS_FLOOR

    plant = scenario.plant
    axes = 3 if plant.thrust_limit_mode == "per_axis" else 1
    mass_kg = follower.true_mass_kg if follower.true_mass_kg is not None else follower.mass_kg
    return PropellantBurn(actuator.isp_s, axes * plant.thrust_limit_n * (1.0 + actuator.scale_error),
                          scenario.sim.step_s, (1.0 - MASS_FLOOR) * mass_kg, MASS_FLOOR)


class Scenario(Section):
    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    # How the figures' titles and sff compare name a run (sff run --label); empty: the scenario, its
    # law and the keys that differ from its preset (scenarios.report.rundir.run_label).
    label: Annotated[str, Field(max_length=120)] = ""
    sim: Sim = Sim()
    orbit: Orbit = Orbit()
    leader: Leader = Leader()
    plant: Plant = Plant()
    spacecraft: Body = Body()
    actuator: Actuator = Actuator()
    navigation: Navigation = Navigation()
    disturbance: Disturbance = Disturbance()
    controller: Controller = Controller()
    bus: Bus = Bus()
    processes: Processes = Processes()
    network: Network = Network()
    faults: list[Fault] = []
    degraded: Degraded = Degraded()
    safety: Safety = Safety()
    graph: Graph
    follower: Annotated[list[Follower], Len(1, 1000)]
    _neighbours: dict = PrivateAttr(default_factory=dict)  # follower -> [(j, a_ij)], made by the validation
    _initial_states: dict = PrivateAttr(default_factory=dict)  # follower -> its initial state (an initial_roe_m's mapped)

    @model_validator(mode="after")
    def _followers_match_graph(self) -> Scenario:
        ids = [f.id for f in self.follower]
        dupes = sorted(i for i, n in collections.Counter(ids).items() if n > 1)
        if dupes:
            raise ValueError(f"follower ids must be unique; found repeated ids {dupes}")
        known = set(ids)
        for k, override in enumerate(self.network.link):
            for end in (override.sender, override.receiver):
                if end not in known:
                    raise ValueError(f"network.link.{k}: follower {end} is not in [[follower]] (ids {sorted(known)})")
        for k, fault in enumerate(self.faults):
            if fault.follower is not None and fault.follower not in known:
                raise ValueError(f"faults.{k}: follower {fault.follower} is not in [[follower]] (ids {sorted(known)})")
            if fault.at_s > self.sim.duration_s:
                raise ValueError(f"faults.{k}: at_s = {fault.at_s} is after the end of the run ({self.sim.duration_s} s)")
        for k, part in enumerate(self.network.partition):
            for end in part.followers + [e for pair in part.links for e in pair]:
                if end not in known:
                    raise ValueError(f"network.partition.{k}: follower {end} is not in [[follower]] (ids {sorted(known)})")
        # The relative dynamics (1) hold for followers near the leader's orbit, not beyond it.
        orbital_speed_m_s = math.sqrt(self.orbit.mu_m3_s2 / self.orbit.radius_m)
        self._initial_states = {f.id: self._resolve_roe(f) for f in self.follower}
        for f in self.follower:
            state = self._initial_states[f.id]
            key = "initial_state" if f.initial_state is not None else "initial_roe_m"
            distance_m = math.hypot(*state[:3])
            speed_m_s = math.hypot(*state[3:])
            if not distance_m < self.orbit.radius_m:
                raise ValueError(f"follower.{f.id}.{key}: the follower is {distance_m:.3g} m from the leader, "
                                 f"not less than the orbit radius ({self.orbit.radius_m:.3g} m)")
            if not speed_m_s < orbital_speed_m_s:
                raise ValueError(f"follower.{f.id}.{key}: a relative speed of {speed_m_s:.3g} m/s is not less "
                                 f"than the orbital speed ({orbital_speed_m_s:.3g} m/s)")
        self._check_dynamics()
        check_navigation(self.navigation, "navigation", self.orbit.radius_m, orbital_speed_m_s)
        for f in self.follower:
            try:
                actuator = self.actuator_of(f)
                self.navigation_of(f)
            except ValueError as error:
                raise ValueError(f"follower.{f.id}: {error}") from None
            if f.navigation is not None:  # its own keys (the others are [navigation]'s, checked above)
                check_navigation(f.navigation, f"follower.{f.id}.navigation", self.orbit.radius_m, orbital_speed_m_s)
            self._check_filter(f)
            self._check_propellant(f, actuator)
            self._check_thrusters(f, actuator)
        if self.graph.adjacency is not None and len(self.graph.adjacency) != len(self.follower):
            n = len(self.graph.adjacency)
            raise ValueError(
                f"graph.adjacency is {n}x{n} but there are {len(self.follower)} [[follower]] entries; "
                f"expected a {len(self.follower)}x{len(self.follower)} matrix"
            )
        for k, (i, j, _) in enumerate(self.graph.edges or ()):
            if i not in known or j not in known:
                raise ValueError(f"graph.edges.{k}: follower {i if i not in known else j} is not in [[follower]]")
        self._neighbours = graph_neighbours(self.graph.model_dump(exclude_none=True), ids)
        return self

    def _resolve_roe(self, follower: Follower) -> tuple[float, ...]:
        """A follower's initial state, its initial_roe_m mapped to the leader's frame; refuses ROE (desired or
        initial) that this orbit cannot map (plant.roe.check_orbit)."""
        from sff.plant.roe import RoeError, check_orbit, relative_state

        if follower.desired_roe_m is not None:
            try:
                check_orbit(self.orbit.model_dump())
            except RoeError as error:
                raise ValueError(f"follower.{follower.id}.desired_roe_m: {error}") from None
        if follower.initial_state is not None:
            return tuple(follower.initial_state)
        try:
            return tuple(float(x) for x in relative_state(follower.initial_roe_m, self.orbit.model_dump()))
        except RoeError as error:
            raise ValueError(f"follower.{follower.id}.initial_roe_m: {error}") from None

    def initial_state_of(self, follower: Follower) -> tuple[float, ...]:
        """A follower's state at t = 0 in the leader's frame: its initial_state, or its initial_roe_m mapped
        (plant.roe.relative_state)."""
        return self._initial_states[follower.id]

    def desired_of(self, follower: Follower) -> dict:
        """A follower's desired motion as a spec of plant.desired.DesiredMotion.from_spec."""
        from sff.plant.desired import desired_spec

        return desired_spec(follower.model_dump(), self.orbit.model_dump())

    def _check_dynamics(self) -> None:
        orbit, forces = self.orbit, self.plant.forces
        if self.plant.dynamics == "relative":
            if orbit.eccentricity > 0.0:
                raise ValueError(f"plant.dynamics = \"relative\" is the paper's (1) about a circular orbit; "
                                 f"orbit.eccentricity = {orbit.eccentricity} needs \"inertial\" (or \"auto\")")
            if forces.any:
                raise ValueError("plant.dynamics = \"relative\" has no perturbations; [plant.forces] needs "
                                 "\"inertial\" (or \"auto\")")
        from sff.plant.settings import EARTH_RADIUS_M

        # Whatever the forces: the central body is the Earth, and an orbit that dips below its
        # surface (EGM96's equatorial radius) is a collision, whichever dynamics integrate it.
        perigee_m = orbit.radius_m * (1.0 - orbit.eccentricity)
        if perigee_m <= EARTH_RADIUS_M:
            raise ValueError(f"orbit: the perigee radius orbit.radius_m (1 - orbit.eccentricity) = {orbit.radius_m:.6g} m "
                             f"x (1 - {orbit.eccentricity:g}) = {perigee_m:.6g} m is {(EARTH_RADIUS_M - perigee_m) / 1e3:.4g} "
                             f"km below the Earth's surface; expected more than the Earth's radius, {EARTH_RADIUS_M:.8g} m "
                             f"(EGM96, equatorial)")
        if forces.drag and perigee_m - EARTH_RADIUS_M < MIN_DRAG_PERIGEE_ALTITUDE_M:
            raise ValueError(f"orbit: with drag, a perigee {(perigee_m - EARTH_RADIUS_M) / 1e3:.4g} km above the Earth "
                             f"is a re-entry, not an orbit (orbit.radius_m (1 - orbit.eccentricity) - R must be at least "
                             f"{MIN_DRAG_PERIGEE_ALTITUDE_M / 1e3:g} km)")

    def _check_filter(self, follower: Follower) -> None:
        """The filter needs a measurement noise on every position axis (R must be invertible)."""
        navigation = self.navigation_of(follower)
        if navigation.filter == "none":
            return
        told = navigation.filter_position_noise_m
        sigma = told if told is not None else navigation.position_noise_m
        if not min(sigma) > 0.0:
            key = "filter_position_noise_m" if told is not None else "position_noise_m"
            raise ValueError(f"follower.{follower.id}: navigation.filter = \"{navigation.filter}\" needs a position noise "
                             f"above 0 on every axis; navigation.{key} = {list(sigma)} (set navigation.position_noise_m, "
                             f"or tell the filter one with navigation.filter_position_noise_m)")

    def _check_propellant(self, follower: Follower, actuator: Actuator) -> None:
        """An Isp so low that one control step at the thrust limit burns all of the propellant."""
        burn = propellant_burn(self, follower, actuator)
        if burn is not None and burn.per_step_kg >= burn.propellant_kg:
            raise ValueError(
                f"follower.{follower.id}: actuator.isp_s = {actuator.isp_s:g} s burns {burn.per_step_kg:.3g} kg in one "
                f"control step at the thrust limit ({burn.thrust_n:g} N for {self.sim.step_s:g} s), more than its propellant "
                f"({burn.propellant_kg:.4g} kg: the true mass but the dry {burn.dry_fraction:.1%}); expected isp_s > "
                f"{burn.min_isp_s:.3g} s")

    def _check_thrusters(self, follower: Follower, actuator: Actuator) -> None:
        """On/off thrusters' keys that fit together (plant.actuators.Thrusters)."""
        where = f"follower.{follower.id}: actuator"
        limit_n, period_s = self.plant.thrust_limit_n, self.sim.step_s
        if not (actuator.on_off or actuator.pwm):
            given = [k for k in ("on_threshold_n", "off_threshold_n", "min_on_time_s") if getattr(actuator, k)]
            if given:
                raise ValueError(f"{where}.{given[0]} belongs to on/off thrusters; set actuator.on_off = true or "
                                 f"actuator.pwm = true (or remove it)")
            return
        if self.plant.thrust_limit_mode != "per_axis":
            raise ValueError(f"{where}.{'on_off' if actuator.on_off else 'pwm'}: on/off thrusters fire per axis; "
                             f"plant.thrust_limit_mode = \"{self.plant.thrust_limit_mode}\" needs \"per_axis\"")
        if not actuator.on_off and (actuator.on_threshold_n or actuator.off_threshold_n is not None):
            raise ValueError(f"{where}: the thresholds are the Schmitt trigger's; set actuator.on_off = true")
        if actuator.on_threshold_n >= limit_n:
            raise ValueError(f"{where}.on_threshold_n = {actuator.on_threshold_n:g} N: a command is at most the thrust "
                             f"limit ({limit_n:g} N) when it counts; expected less, or the thrusters never fire")
        if actuator.off_threshold_n is not None and actuator.off_threshold_n > actuator.on_threshold_n:
            raise ValueError(f"{where}.off_threshold_n = {actuator.off_threshold_n:g} N is above on_threshold_n = "
                             f"{actuator.on_threshold_n:g} N; expected off <= on (the hysteresis' band)")
        if actuator.pwm and actuator.min_on_time_s > period_s * (1.0 + 1e-9):
            raise ValueError(f"{where}.min_on_time_s = {actuator.min_on_time_s:g} s is longer than the control period "
                             f"({period_s:g} s) a pulse-width modulated pulse fits in; expected at most that")

    @property
    def inertial(self) -> bool:
        """Whether the plant integrates in ECI (plant.inertial) rather than the relative (1)."""
        dynamics = self.plant.dynamics
        return dynamics == "inertial" or (dynamics == "auto" and (self.plant.forces.any or
                                                                  self.orbit.eccentricity > 0.0))

    def body_of(self, spacecraft: Leader | Follower) -> Body:
        """The surfaces of the leader or a follower: its own keys, else [spacecraft]'s."""
        own = {k: getattr(spacecraft, k) for k in BODY_KEYS if getattr(spacecraft, k) is not None}
        return Body.model_validate({**self.spacecraft.model_dump(), **own})

    def actuator_of(self, follower: Follower) -> Actuator:
        own = follower.actuator.model_dump(exclude_none=True) if follower.actuator is not None else {}
        return Actuator.model_validate({**self.actuator.model_dump(), **own})

    def navigation_of(self, follower: Follower) -> Navigation:
        own = follower.navigation.model_dump(exclude_none=True) if follower.navigation is not None else {}
        return Navigation.model_validate({**self.navigation.model_dump(), **own})

    # Convenience views used by the processes.
    @property
    def follower_ids(self) -> list[int]:
        return [f.id for f in self.follower]

    def index_of(self, follower_id: int) -> int:
        return self.follower_ids.index(follower_id)

    def neighbours(self, follower_id: int) -> list[tuple[int, float]]:
        """(neighbour id, a_ij) for follower_id, in [[follower]] order."""
        return self._neighbours[follower_id]

    def adjacency_matrix(self) -> np.ndarray:
        """a_ij over the followers in [[follower]] order, whichever form the graph was given in."""
        index = {fid: n for n, fid in enumerate(self.follower_ids)}
        a = np.zeros((len(index), len(index)))
        for i in self.follower_ids:
            for j, weight in self.neighbours(i):
                a[index[i], index[j]] = weight
        return a

    @property
    def mean_motion_rad_s(self) -> float:
        return mean_motion_rad_s(self.orbit.mu_m3_s2, self.orbit.radius_m)
