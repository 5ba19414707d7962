"""One compiled step of the plant: record the step, integrate to the next.

The plant calls this once per (control) step with the thrust of all followers. Doing the desired
motion for the record, the journal record and the integration substeps (RK4, the thrust held)
in one call into compiled code keeps the plant's own work far below the cost of its messages.
``PlantStepper`` integrates the relative dynamics (1); ``InertialStepper`` the leader and the
followers in ECI under the scenario's forces (``plant.inertial``), the same record.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit

from sff.plant import check_numba_cache
from sff.plant.desired import ECCENTRIC_ROE, DesiredMotion, desired_motion, eccentric_roe_motion
from sff.plant.dynamics import RelativeDynamics, acceleration_kernel, rk4_kernel
from sff.plant.forces import environment, julian_date_tt
from sff.plant.inertial import (
    elements_to_state,
    frame_residual_kernel,
    from_frame_kernel,
    inertial_substeps_kernel,
    to_frame_kernel,
)
from sff.plant.recorder import write_record
from sff.plant.settings import PlantSettings

check_numba_cache()  # before any kernel here loads from numba's cache (plant/__init__.py)


def _load_overload_without_refresh(self, sig, target_context):
    """numba's ``Cache.load_overload`` without its first line, ``target_context.refresh()``: only
    numba's runtime (NRT), which the loaded code allocates with, is started."""
    from numba.core.runtime import nrt

    nrt.rtsys.initialize(target_context)
    with self._guard_against_spurious_io_errors():
        return self._load_overload(sig, target_context)


def load_cached_code_lightly() -> bool:
    """Load compiled kernels from numba's cache without refreshing numba's whole target context
    first (issue 27, item 4: step 0 within 1 s of ``sff run``).

    Before each load from its cache, numba refreshes its target context: it imports about a hundred
    of its modules (and, through its linear algebra, scipy.linalg, which with scipy's array-API
    layer imports numpy.f2py) and builds about 1,000 typing templates: 0.4-0.5 s of the plant's CPU
    before step 0, for code that needs none of it - a loaded function is machine code, its types
    come pickled from the cache, and what it calls at run time is numba's runtime, started here. A
    compile still refreshes everything first (numba's ``CompilerBase``), so a kernel that is not
    in the cache compiles as before. Applied only where ``Cache.load_overload`` is the method this
    replaces (numba 0.5x-0.6x); elsewhere numba is left as it is (slower, never wrong). Returns
    whether it applies."""
    from numba.core import caching

    current = caching.Cache.load_overload
    if current is _load_overload_without_refresh:
        return True
    code = getattr(current, "__code__", None)
    if (code is None or code.co_names[:1] != ("refresh",) or "_load_overload" not in code.co_names
            or not hasattr(caching.Cache, "_guard_against_spurious_io_errors")):
        return False
    caching.Cache.load_overload = _load_overload_without_refresh
    return True

# The parameter vector of the compiled step: one definition, the offsets derived from it.
PARAMETERS = (("mean_motion", 1), ("radius", 1), ("mu", 1), ("disturbance", 1), ("leader_acc", 3))
OFFSETS = {name: sum(size for _, size in PARAMETERS[:n]) for n, (name, _) in enumerate(PARAMETERS)}
PARAMETER_SIZE = sum(size for _, size in PARAMETERS)
MEAN_MOTION, RADIUS, MU, DISTURBANCE, LEADER_ACC = (OFFSETS[name] for name, _ in PARAMETERS)

_desired_motion = njit(cache=True)(desired_motion)  # the agents' own formulas, compiled
_eccentric_roe_motion = njit(cache=True)(eccentric_roe_motion)


@njit(cache=True)
def _desired_states(t, n, desired):
    """q_d, q_d', q_d'' of every follower (rows of desired: kind, rho_m, phase_rad, offset_m, the six roe_m,
    u0_rad, eccentricity, arg_perigee_rad, cot_i: ``desired_rows``)."""
    count = desired.shape[1]
    q_d = np.empty((count, 3))
    v_d = np.empty((count, 3))
    a_d = np.empty((count, 3))
    for i in range(count):
        if int(desired[0, i]) == ECCENTRIC_ROE:
            m = _eccentric_roe_motion(t, n, desired[4:10, i], desired[10, i], desired[11, i], desired[12, i],
                                      desired[13, i])
        else:
            m = _desired_motion(t, n, int(desired[0, i]), desired[1, i], desired[2, i], desired[3, i], desired[4:10, i],
                                desired[10, i])
        q_d[i, 0], q_d[i, 1], q_d[i, 2] = m[0], m[1], m[2]
        v_d[i, 0], v_d[i, 1], v_d[i, 2] = m[3], m[4], m[5]
        a_d[i, 0], a_d[i, 1], a_d[i, 2] = m[6], m[7], m[8]
    return q_d, v_d, a_d


desired_states_kernel = _desired_states  # the plant's own evaluation of every desired motion (plant.roe's estimate)


@njit(cache=True)
def _plant_step(step, t, dt, substeps, q, v, thrust, command, sliding, network_output, weights_norm, nn_active, record,
                p, inv_mass, desired, profile):
    n, r, mu, w = p[MEAN_MOTION], p[RADIUS], p[MU], p[DISTURBANCE]
    leader_acc = p[LEADER_ACC : LEADER_ACC + 3]
    q_d, v_d, a_d = _desired_states(t, n, desired)
    f_true = np.empty_like(q)  # F_i = f_i + w_i of (3)-(4): e_i2' without u_i / m_f
    acceleration_kernel(t, q, v, np.zeros_like(q), inv_mass, n, r, mu, w, leader_acc, f_true)
    f_true -= a_d
    write_record(record, step, t, q, v, q_d, v_d, thrust, command, sliding, f_true, network_output, weights_norm,
                  nn_active)
    h = dt / substeps
    for k in range(substeps):  # (1); the thrust of substep k is profile[k], or profile[0] held (ZOH)
        q, v = rk4_kernel(t + k * h, h, q, v, profile[k % profile.shape[0]], inv_mass, n, r, mu, w, leader_acc)
    return q, v


@njit(cache=True)
def _inertial_plant_step(step, t, dt, substeps, q, v, thrust, command, sliding, network_output, weights_norm,
                         nn_active, record, rl, vl, dr, dv, env, leader_body, bodies, leader_thrust, inv_mass,
                         disturbance, n, desired, profile):
    q_d, v_d, a_d = _desired_states(t, n, desired)
    f_true = frame_residual_kernel(t, rl, vl, dr, dv, env, leader_body, bodies, leader_thrust, disturbance, n) - a_d
    write_record(record, step, t, q, v, q_d, v_d, thrust, command, sliding, f_true, network_output, weights_norm,
                  nn_active)
    h = dt / substeps
    if profile.shape[0] == 1:  # the thrust held over the step (zero-order hold)
        rl, vl, dr, dv = inertial_substeps_kernel(t, h, substeps, rl, vl, dr, dv, env, leader_body, bodies,
                                                  leader_thrust, profile[0], inv_mass, disturbance, n)
    else:  # a thrust per substep (pulse-width modulation)
        for k in range(substeps):
            rl, vl, dr, dv = inertial_substeps_kernel(t + k * h, h, 1, rl, vl, dr, dv, env, leader_body, bodies,
                                                      leader_thrust, profile[k], inv_mass, disturbance, n)
    q, v, _, _ = to_frame_kernel(t + dt, rl, vl, dr, dv, env, leader_body, leader_thrust)
    return q, v, rl, vl, dr, dv


def held(thrust: np.ndarray, profile: np.ndarray | None) -> np.ndarray:
    """The thrust per integration step of a control step, [P, n, 3]: ``profile`` (P = substeps), or the
    thrust held (P = 1)."""
    return thrust.reshape((1, *thrust.shape)) if profile is None else np.ascontiguousarray(profile)


def desired_rows(desired: list[DesiredMotion]) -> np.ndarray:
    rows = [[float(d.kind), d.rho_m, d.phase_rad, d.offset_m, *d.roe_m, d.u0_rad, d.eccentricity, d.arg_perigee_rad, d.cot_i]
            for d in desired]
    return np.array(rows, dtype=float).reshape(-1, 14).T.copy()


class PlantStepper:
    """The relative dynamics (1) about the leader's circular orbit."""

    extras: tuple[str, ...] = ()

    def __init__(self, dynamics: RelativeDynamics, desired: list[DesiredMotion], substeps: int = 1) -> None:
        self.dynamics = dynamics
        self.inv_mass = dynamics.inv_mass
        self.substeps = substeps
        p = np.zeros(PARAMETER_SIZE)
        p[[MEAN_MOTION, RADIUS, MU, DISTURBANCE]] = [
            dynamics.n_rad_s, dynamics.orbit.radius_m, dynamics.orbit.mu_m3_s2, dynamics.disturbance_amplitude_m_s2]
        p[LEADER_ACC : LEADER_ACC + 3] = dynamics.leader_acceleration_m_s2
        self.parameters = p
        self.desired = desired_rows(desired)

    def initial_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return q, v

    def extra_values(self) -> np.ndarray:
        return np.zeros(0)

    def set_masses(self, mass_kg: np.ndarray) -> None:
        self.inv_mass = 1.0 / mass_kg

    def step(self, k: int, t: float, dt: float, q: np.ndarray, v: np.ndarray, thrust: np.ndarray, command: np.ndarray,
             sliding: np.ndarray, network_output: np.ndarray, weights_norm: np.ndarray, nn_active: np.ndarray,
             record: np.ndarray, profile: np.ndarray | None = None):
        """Write step k's record (state, desired state, thrust, agents' values) into ``record``
        and return the state at step k + 1; the thrust held over the step, or ``profile`` [substeps, n, 3]
        its value in each integration step (``thrust`` is then the recorded mean)."""
        return _plant_step(float(k), t, dt, self.substeps, q, v, thrust, command, sliding, network_output, weights_norm,
                           nn_active, record, self.parameters, self.inv_mass, self.desired, held(thrust, profile))


class InertialStepper:
    """The leader and the followers in ECI under the forces of ``settings.forces`` (plant.inertial)."""

    extras = ("leader_r_eci_m", "leader_v_eci_m_s")

    def __init__(self, settings: PlantSettings, desired: list[DesiredMotion], n_rad_s: float) -> None:
        f = settings.forces
        self.substeps = settings.substeps
        self.env = environment(settings.mu_m3_s2, f.zonal_degree, f.drag, f.rotating_atmosphere, f.srp, f.shadow,
                               f.third_body, f.third_body, julian_date_tt(f.epoch_utc), f.density_scale)
        lb = f.leader_body
        self.leader_body = np.array([settings.leader_mass_kg, lb.drag_area_m2, lb.srp_area_m2])
        self.bodies = np.array([[x.true_mass_kg, x.body.drag_area_m2 if x.body else 0.0,
                                 x.body.srp_area_m2 if x.body else 0.0] for x in settings.followers]).reshape(-1, 3)
        self.inv_mass = 1.0 / self.bodies[:, 0]
        self.leader_thrust = np.array(settings.leader_thrust_n, dtype=float)
        self.disturbance = settings.disturbance_amplitude_m_s2
        self.n_rad_s = n_rad_s
        self.desired = desired_rows(desired)
        self.rl, self.vl = elements_to_state(settings.mu_m3_s2, *f.elements)
        self.dr = self.dv = np.zeros((len(settings.followers), 3))

    def initial_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Place the followers, given in the leader's frame at t = 0, in ECI."""
        self.dr, self.dv = from_frame_kernel(0.0, self.rl, self.vl, q, v, self.env, self.leader_body,
                                             self.leader_thrust)
        q, v, _, _ = to_frame_kernel(0.0, self.rl, self.vl, self.dr, self.dv, self.env, self.leader_body,
                                     self.leader_thrust)
        return q, v

    def extra_values(self) -> np.ndarray:
        return np.concatenate([self.rl, self.vl])

    def set_masses(self, mass_kg: np.ndarray) -> None:
        self.bodies[:, 0] = mass_kg
        self.inv_mass = 1.0 / mass_kg

    def step(self, k: int, t: float, dt: float, q: np.ndarray, v: np.ndarray, thrust: np.ndarray, command: np.ndarray,
             sliding: np.ndarray, network_output: np.ndarray, weights_norm: np.ndarray, nn_active: np.ndarray,
             record: np.ndarray, profile: np.ndarray | None = None):
        q, v, self.rl, self.vl, self.dr, self.dv = _inertial_plant_step(
            float(k), t, dt, self.substeps, q, v, thrust, command, sliding, network_output, weights_norm, nn_active,
            record, self.rl, self.vl, self.dr, self.dv, self.env, self.leader_body, self.bodies, self.leader_thrust,
            self.inv_mass, self.disturbance, self.n_rad_s, self.desired, held(thrust, profile))
        return q, v


def numeric_core_is_cached(inertial: bool = False) -> bool:
    """Whether numba's on-disk cache holds the compiled step, relative or inertial (else the first run
    compiles it, which takes tens of seconds on a small machine)."""
    step = _inertial_plant_step if inertial else _plant_step
    try:
        return Path(step._cache._cache_file._index_path).exists()
    except AttributeError:  # numba's cache layout is not public; if it moves, assume a compile
        return False
