"""The plant's side of the lockstep step, with no transport: what the plant computes.

The plant process (``plant.process``) moves messages in and out of the core; the in-process
reference (``scenarios.launch.reference``) wires it to the agents' cores directly. Step k as the core
sees it: ``states()`` gives every follower's state at t_k; ``set_control(i, ...)`` takes a
follower's control message; ``step(k, received, record)`` applies the degraded policy to the
followers whose control did not come (zero thrust, or the last command for at most
degraded.hold_max_s), applies the thrust limit (or the actuator model, ``plant.actuators``),
writes step k's record and integrates to t_{k+1} with the thrust held (one compiled call,
``plant.stepper``: the relative (1), or the inertial plant under the scenario's forces). What the
agents receive is the state, or what their navigation measures of it (``plant.navigation``).
"""

from __future__ import annotations

import numpy as np

from sff.plant.actuators import Actuators
from sff.plant.desired import DesiredMotion
from sff.plant.dynamics import THRUST_LIMIT_MODES, CircularOrbit, RelativeDynamics, saturate_kernel
from sff.plant.navigation import Navigation
from sff.plant.recorder import base_record_width, extra_columns
from sff.plant.settings import PlantSettings
from sff.plant.stepper import InertialStepper, PlantStepper, load_cached_code_lightly

ESTIMATE_DATASETS = ("q_est", "v_est", "p_diag", "nees")  # recorded when an agent flies a navigation filter
UPPER = np.triu_indices(6)  # the order of a Control's 21 covariance entries


def covariance_matrices(upper: np.ndarray) -> np.ndarray:
    """[N, 6, 6] covariances from their 21 distinct entries, row by row ([N, 21])."""
    p = np.empty((len(upper), 6, 6))
    p[:, UPPER[0], UPPER[1]] = upper
    p[:, UPPER[1], UPPER[0]] = upper
    return p


def nees(estimate: np.ndarray, p: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The normalised estimation error squared e^T P^-1 e, e = truth - estimate, per follower ([N];
    NaN where there is no estimate or P is not positive definite)."""
    out = np.full(len(estimate), np.nan)
    valid = np.isfinite(estimate).all(axis=1) & np.isfinite(p).all(axis=(1, 2))
    if valid.any():
        e = truth[valid] - estimate[valid]
        try:
            chol = np.linalg.cholesky(p[valid])
        except np.linalg.LinAlgError:
            return out
        w = np.linalg.solve(chol, e[..., None])[..., 0]  # L w = e: e^T P^-1 e = |w|^2
        out[valid] = np.einsum("ij,ij->i", w, w)
    return out


def build_dynamics(settings: PlantSettings) -> RelativeDynamics:
    return RelativeDynamics(
        CircularOrbit(radius_m=settings.radius_m, mu_m3_s2=settings.mu_m3_s2),
        mass_kg=np.array([f.true_mass_kg for f in settings.followers]),
        disturbance_amplitude_m_s2=settings.disturbance_amplitude_m_s2,
        leader_thrust_n=np.array(settings.leader_thrust_n),
        leader_mass_kg=settings.leader_mass_kg,
    )


class PlantCore:
    def __init__(self, settings: PlantSettings, bare: bool = False) -> None:
        n = len(settings.followers)
        self.dt_s = settings.dt_s
        self.bare = bare
        self.desired = [DesiredMotion.from_spec(f.desired) for f in settings.followers]
        dynamics = build_dynamics(settings)
        self.n_rad_s = dynamics.orbit.mean_motion_rad_s
        self.limit_n, self.limit_mode = settings.thrust_limit_n, THRUST_LIMIT_MODES[settings.thrust_limit_mode]
        if settings.inertial:
            self.stepper = InertialStepper(settings, self.desired, self.n_rad_s)
        else:
            self.stepper = PlantStepper(dynamics, self.desired, settings.substeps)
        x0 = np.array([f.initial_state for f in settings.followers], dtype=float).reshape(n, 6)
        self.q, self.v = self.stepper.initial_state(x0[:, :3].copy(), x0[:, 3:].copy())
        ideal = all(f.actuator.ideal for f in settings.followers)
        self.actuators = None if ideal else Actuators(settings.followers, settings.seed, settings.dt_s,
                                                      settings.thrust_limit_n, settings.thrust_limit_mode,
                                                      self.limit_mode, settings.substeps)
        self.navigation = None if all(f.navigation.ideal for f in settings.followers) else \
            Navigation(settings.followers, settings.seed)
        self.measured = self._measure()
        # what results.h5 holds beyond the base record, in the record's order (plant.recorder.EXTRA_DATASETS)
        modulated = self.actuators is not None and self.actuators.thrusters is not None and \
            self.actuators.thrusters.substeps > 1  # PWM: the thrust varies within a step
        self.extras = self.stepper.extras + (("q_nav", "v_nav") if self.navigation else ()) + \
            (("mass_kg",) if self.actuators is not None and self.actuators.depletes else ()) + \
            (("thrust_norm_n",) if modulated else ()) + ("delta_v_m_s",) + \
            (ESTIMATE_DATASETS if settings.navigation_filter else ())
        self.thrust_norm_n = np.zeros(n)  # with PWM: the step's mean of |u(t)| (the recorded u is the mean thrust)
        self.thrust_norm_columns = extra_columns(n, self.extras, "thrust_norm_n") if modulated else None
        self.true_mass_kg = np.array([f.true_mass_kg for f in settings.followers], dtype=float)
        self.delta_v_m_s = np.zeros(n)  # spent before the current step: sum of |u| / m dt
        self.base_width = base_record_width(n)
        self.command = np.zeros((n, 3))
        self.sliding = np.zeros((n, 3))
        self.network_output = np.zeros((n, 3))  # W_i zeta, as each agent reported it
        self.weights_norm = np.zeros(n)
        self.nn_active = np.zeros(n, dtype=np.int8)
        self.last_command_step = np.zeros(n, dtype=np.int64)
        self.zero_when_gone = settings.degraded_thrust == "zero"
        self.hold_steps = round(settings.hold_max_s / self.dt_s)
        # the agents' navigation filters: estimate of the step's state and its covariance (upper triangle)
        self.estimate = np.full((n, 6), np.nan)
        self.covariance = np.full((n, 21), np.nan)

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the compiled step before the run starts."""
        if self.bare:
            return
        load_cached_code_lightly()
        n = len(self.q)
        zeros = np.zeros((n, 3))
        record = np.zeros(self.base_width)
        saturate_kernel(zeros, self.limit_n, self.limit_mode)
        stepper = self.stepper
        saved = [getattr(stepper, k) for k in ("rl", "vl", "dr", "dv") if hasattr(stepper, k)]
        stepper.step(0, 0.0, 1e-3, self.q, self.v, zeros, zeros, zeros, zeros, np.zeros(n), np.zeros(n, dtype=np.int8),
                     record)
        for k, value in zip(("rl", "vl", "dr", "dv"), saved):
            setattr(stepper, k, value)

    def _measure(self) -> tuple[np.ndarray, np.ndarray] | None:
        return None if self.navigation is None else self.navigation.measure(self.q, self.v)

    def state(self, i: int) -> tuple[tuple, tuple]:
        """Follower i's (q_i, q_i') at the current step as its agent receives it (the truth, or what its
        navigation measured), as plain floats."""
        q, v = (self.q, self.v) if self.measured is None else self.measured
        return tuple(q[i].tolist()), tuple(v[i].tolist())

    def worst_position_error_m(self, time_s: float) -> float:
        """max_i |e_i1| at time_s for the current states (for the progress message; a few a second)."""
        if self.bare:
            return 0.0
        q_d = np.array([d.motion(time_s, self.n_rad_s)[:3] for d in self.desired])
        return float(np.max(np.linalg.norm(self.q - q_d, axis=1))) if len(q_d) else 0.0

    def set_control(self, i: int, thrust_n, sliding_m, network_output_m_s2, weights_norm: float, nn_active: bool,
                    estimate=None) -> None:
        """Follower i's control message; ``estimate``: its navigation filter's (q_est, v_est, the
        covariance's 21 distinct entries), None if its agent sent none."""
        self.command[i] = thrust_n
        self.sliding[i] = sliding_m
        self.network_output[i] = network_output_m_s2
        self.weights_norm[i] = weights_norm
        self.nn_active[i] = nn_active
        if estimate is None:
            self.estimate[i] = self.covariance[i] = np.nan
        else:
            self.estimate[i, :3], self.estimate[i, 3:], self.covariance[i] = estimate

    def _extra_values(self) -> np.ndarray:
        values = [self.stepper.extra_values()]
        if self.measured is not None:
            values += [self.measured[0].ravel(), self.measured[1].ravel()]
        if "mass_kg" in self.extras:
            values.append(self.actuators.mass_kg)
        if "thrust_norm_n" in self.extras:
            values.append(self.thrust_norm_n)
        values.append(self.delta_v_m_s)
        if "nees" in self.extras:
            p = covariance_matrices(self.covariance)
            values += [self.estimate[:, :3].ravel(), self.estimate[:, 3:].ravel(),
                       np.diagonal(p, axis1=1, axis2=2).ravel(), nees(self.estimate, p, np.hstack([self.q, self.v]))]
        return np.concatenate(values)

    def step(self, k: int, received: np.ndarray, record: np.ndarray | None) -> None:
        """Step k with the controls of the followers marked ``received``; the others are gone."""
        self.last_command_step[received] = k
        if not received.all():
            # Degraded operation: a follower is gone; its spacecraft flies on under the policy.
            for i in np.flatnonzero(~received):
                if self.zero_when_gone or k - self.last_command_step[i] > self.hold_steps:
                    self.command[i] = 0.0
                self.sliding[i] = np.nan
                self.network_output[i] = np.nan
                self.weights_norm[i] = np.nan
                self.nn_active[i] = 0
                self.estimate[i] = self.covariance[i] = np.nan
        if self.bare:
            return
        if self.extras:
            record[self.base_width :] = self._extra_values()  # before the base record, whose step index comes last
        profile = None
        if self.actuators is None:
            thrust = saturate_kernel(self.command, self.limit_n, self.limit_mode)  # |u_i| <= u_max
            mass = self.true_mass_kg
        else:
            mass = self.actuators.mass_kg  # the step's mass (recorded), before its burn
            self.stepper.set_masses(mass)
            thrust = self.actuators.apply(k, self.command)
            if thrust.ndim == 3:  # on/off thrusters: a profile over the step's integration steps
                profile, thrust = thrust, thrust[0] if len(thrust) == 1 else thrust.mean(axis=0)
        if profile is not None and len(profile) > 1:  # PWM: delta-v is the integral of |u(t)| / m, not |mean u|
            norm = self.thrust_norm_n = np.linalg.norm(profile, axis=2).mean(axis=0)
            record[self.thrust_norm_columns] = norm
        else:
            norm = np.sqrt(np.einsum("ij,ij->i", thrust, thrust))
        self.delta_v_m_s += norm / mass * self.dt_s
        self.q, self.v = self.stepper.step(k, k * self.dt_s, self.dt_s, self.q, self.v, thrust, self.command,
                                           self.sliding, self.network_output, self.weights_norm, self.nn_active, record,
                                           profile)
        self.measured = self._measure()
