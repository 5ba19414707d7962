"""docs/scenario-reference.md, generated from the schema (``scenarios.spec.schema``) so that it
cannot drift from it: every key with its type, default, unit, allowed values and meaning.

    python -m sff.scenarios.spec.reference docs/scenario-reference.md     (re)write the page
    python -m sff.scenarios.spec.reference                                the page on stdout

Keys, types, defaults and ranges come from the pydantic models; the unit from the key's SI
suffix (``_s``, ``_m_s2``, ...); the meaning from MEANINGS below, one entry per key. A key of the
schema without a meaning, or a meaning of a key the schema no longer has, is an error here (and
so in tests/unit/test_docs.py, which compares the page with this module's output). A follower's
own actuator, navigation and surface keys, which replace the run-wide table's key by key, are
described from the key they replace.
"""

from __future__ import annotations

import sys
import types
import typing
from dataclasses import dataclass
from pathlib import Path

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from sff.scenarios.spec import schema
from sff.scenarios.spec.formation import Formation

# The unit of a key, from its suffix (longest first).
UNITS = (("_m3_s2", "m³/s²"), ("_m_s2", "m/s²"), ("_rad_s", "rad/s"), ("_per_s2", "1/s²"), ("_per_s", "1/s"),
         ("_m_s", "m/s"), ("_n_s", "N s"), ("_m2", "m²"), ("_kg", "kg"), ("_deg", "deg"), ("_rad", "rad"),
         ("_utc", "UTC"), ("_m", "m"), ("_s", "s"), ("_n", "N"))

# The tables of a scenario, in the page's order: (key, model, heading note).
SECTIONS = (
    ("", schema.Scenario, "The scenario's own keys."),
    ("sim", schema.Sim, "The run: its length, steps, seed and time-outs."),
    ("orbit", schema.Orbit, None),
    ("leader", schema.Leader, None),
    ("spacecraft", schema.Body, None),
    ("plant", schema.Plant, "The plant: thrust limit, recording, dynamics."),
    ("plant.forces", schema.Forces, "See [Perturbations](perturbations.md#perturbations-actuators-navigation-and-effort)."),
    ("actuator", schema.Actuator, None),
    ("navigation", schema.Navigation, None),
    ("disturbance", schema.Disturbance, "The paper's disturbance w_i on every follower."),
    ("controller", schema.Controller, "The law and the paper's gains (its equations (13)-(18), (43))."),
    ("controller.chebyshev", schema.Chebyshev, "The Chebyshev network's basis."),
    ("bus", schema.Bus, None),
    ("processes", schema.Processes, None),
    ("network", schema.Network, "See [the network layer](network.md#the-network-layer-delays-loss-partitions)."),
    ("network.default", schema.LinkSpec, "Every link's model unless a `[[network.link]]` overrides it. The "
     "delay and the loss are tables chosen by their `kind`; a key marked *kind = ...* belongs to that kind only."),
    ("network.link", schema.LinkOverride, None),
    ("network.partition", schema.Partition, None),
    ("faults", schema.Fault, None),
    ("degraded", schema.Degraded, "See [Faults](faults.md#faults)."),
    ("safety", schema.Safety, "See [Safety](safety.md#safety-minimum-distances-and-the-keep-out)."),
    ("graph", schema.Graph, None),
    ("follower", schema.Follower, "One `[[follower]]` table per follower (or a `[formation]`)."),
    ("follower.desired", schema.Desired, "The follower's desired motion about the leader, e.g. "
     "`desired = { kind = \"pco\", rho_m = 100.0, phase_deg = 0.0 }`."),
    ("follower.pd", schema.PdGains, None),
    ("formation", Formation, "Instead of `[[follower]]` and the graph: the loader expands it into "
     "`[[follower]]` tables (ids 1..N) and `graph.edges` before validation, so the resolved scenario.toml "
     "no longer holds it (see [Scale](architecture.md#scale-topology-and-processes)). Its offsets are drawn per axis, "
     "with random signs, from `seed`."),
)
LISTS = {"faults", "network.link", "network.partition", "follower"}  # [[...]]: a list of tables
# Tables of a follower's (or the leader's) own keys, each replacing the run-wide table's key by key.
OWN_KEYS = {"follower.actuator": "actuator", "follower.navigation": "navigation"}
OWN_SURFACES = ("leader", "follower")  # their drag_area_m2 ... replace [spacecraft]'s

MEANINGS = {
    "name": "letters, digits, `_ . -`",
    "description": "free text",
    "label": "how the figures' titles and `sff compare` name the run (`sff run --label`); empty: the scenario, its law "
             "and the keys that differ from its preset",
    "sim.duration_s": "simulated time; a whole number of (control) steps, at least one",
    "sim.dt_s": "the plant's integration step (RK4); also the control step unless `control_period_s` is given",
    "sim.control_period_s": "the agents' step (absent: `dt_s`): they control once per period and the plant integrates "
                            "period / dt_s steps with the thrust held (zero-order hold); a whole multiple of `dt_s`. "
                            "Steps, delays, faults and the record count control steps",
    "sim.seed": "seed of every random model",
    "sim.tolerance_m": "bound on \\|e_i1\\| for `converged` and `settle_time_s`",
    "sim.step_timeout_s": "a step whose missing followers answer the plant's pings but send no control for this long "
                          "fails the run (a deadlock, not slowness: a slow or frozen follower is waited for)",
    "sim.startup_timeout_s": "longest wait for every process before step 0",
    "sim.real_time_factor": "pace the run at this many simulated seconds per wall second (0: as fast as it goes); with 1 "
                            "the swarm runs in real time, which also makes restart times meaningful in simulated time",
    "sim.realtime": "real-time mode (no lockstep barrier, deadline misses; needs `real_time_factor` > 0): "
                    "[Real-time mode](realtime.md#real-time-mode)",
    "sim.phases": "the lockstep's step: `auto` - two phases (State, Control) where every link's delay is bounded "
                  "below for the whole run, else three (State, Sliding, Control); `three` - always three. The same "
                  "trajectories either way; `phases` in summary.json says which and why: "
                  "[the step cycle](PROTOCOL.md#the-step-cycle-lockstep)",
    "orbit.radius_m": "the leader's semi-major axis (its circular orbit's radius)",
    "orbit.mu_m3_s2": "gravitational parameter (the paper prints none: the standard Earth value)",
    "orbit.eccentricity": "the leader's eccentricity at t = 0; above 0 the plant is inertial",
    "orbit.inclination_deg": "the leader's inclination at t = 0 (the inertial plant's)",
    "orbit.raan_deg": "the leader's right ascension of the ascending node at t = 0",
    "orbit.arg_perigee_deg": "the leader's argument of perigee at t = 0",
    "orbit.true_anomaly_deg": "the leader's true anomaly at t = 0",
    "leader.mass_kg": "m_l",
    "leader.thrust_n": "u_l of (1), held constant in the leader's frame",
    "spacecraft.drag_area_m2": "every spacecraft's cross-section A for drag (a 1 kg cubesat-like body), unless its own "
                               "table gives one",
    "spacecraft.drag_coefficient": "every spacecraft's drag coefficient C_d",
    "spacecraft.srp_area_m2": "every spacecraft's area A for solar radiation pressure",
    "spacecraft.reflectivity": "every spacecraft's C_r: 1 absorbs, 2 mirrors",
    "plant.thrust_limit_n": "u_max",
    "plant.thrust_limit_mode": "the limit per axis, or on the thrust's norm",
    "plant.record_flush_steps": "steps per HDF5 block of results.h5 (the journal keeps the rest)",
    "plant.link_report_steps": "every this many steps the agents' link records go to results.h5 (and leave the agents); "
                               "0: only at the end",
    "plant.dynamics": "\"relative\": the paper's (1) about a circular two-body orbit; \"inertial\": leader and followers "
                      "integrated in ECI under `plant.forces` and expressed in the leader's frame; \"auto\": inertial "
                      "when a force is on or the orbit is eccentric",
    "plant.forces.j2": "the Earth's zonal harmonics J2 .. J_degree (EGM96)",
    "plant.forces.zonal_degree": "with `j2`: the highest zonal degree (absent: 2)",
    "plant.forces.drag": "drag in Vallado's exponential atmosphere (the perigee must be 100 km up: lower is a re-entry)",
    "plant.forces.atmosphere": "the atmosphere model",
    "plant.forces.rotating_atmosphere": "the air co-rotates with the Earth",
    "plant.forces.density_scale": "multiplies the model's density (solar activity)",
    "plant.forces.srp": "solar radiation pressure on a cannonball",
    "plant.forces.shadow": "... switched off in the Earth's cylindrical shadow",
    "plant.forces.third_body": "the Sun's and the Moon's gravity from analytic ephemerides",
    "plant.forces.epoch_utc": "the UTC instant of t = 0 (ISO 8601): where the Sun and the Moon are",
    "actuator.scale_error": "the thrust's magnitude error: scaled by 1 + scale_error",
    "actuator.misalignment_deg": "mounting error: the thrust rotated by this angle about `misalignment_axis`",
    "actuator.misalignment_axis": "the misalignment's axis (absent: a direction drawn from the run's seed, per follower)",
    "actuator.noise_n": "Gaussian noise per firing axis",
    "actuator.min_impulse_n_s": "minimum impulse bit: an axis with \\|u_k\\| T below it (T the control period) does not fire",
    "actuator.quantum_n": "the thrust quantised per axis to this step",
    "actuator.delay_steps": "the thrusters apply the command of this many control steps ago",
    "actuator.on_off": "on/off thrusters: a Schmitt trigger per axis fires +-`plant.thrust_limit_n` for the whole "
                       "control period ([Thrusters](thrusters.md)); needs `plant.thrust_limit_mode = \"per_axis\"`",
    "actuator.on_threshold_n": "the trigger fires once the commanded \\|u\\| of an axis exceeds it",
    "actuator.off_threshold_n": "... and stops once the command along the firing falls to it or below (absent: "
                                "`on_threshold_n`, no hysteresis)",
    "actuator.min_on_time_s": "a firing lasts at least this long (on/off: whole control periods; PWM: a shorter pulse "
                              "is lengthened to it, at most the control period)",
    "actuator.pwm": "pulse-width modulation: full thrust for \\|u\\| / u_max of the control period (whole "
                    "`sim.dt_s` steps), the rest off; with `on_off`, only while the trigger fires",
    "actuator.isp_s": "specific impulse: the true mass falls by \\|u\\| / (Isp g0) (absent: the mass stays)",
    "navigation.position_noise_m": "standard deviations of the Gaussian position noise, per axis of the leader's frame",
    "navigation.velocity_noise_m_s": "standard deviations of the Gaussian velocity noise, per axis",
    "navigation.position_bias_m": "a fixed position bias, per axis",
    "navigation.velocity_bias_m_s": "a fixed velocity bias, per axis",
    "navigation.filter": "\"ekf\": the agent flies the estimate of an extended Kalman filter on (1) fed by the measured "
                         "state; \"none\": the measured state itself ([Navigation](navigation.md))",
    "navigation.filter_position_noise_m": "the position noise the filter is told (R, P_0), per axis; absent: "
                                          "`position_noise_m` (above 0 on every axis with a filter)",
    "navigation.filter_velocity_noise_m_s": "the velocity noise the filter is told; absent: `velocity_noise_m_s`; "
                                            "zero on an axis: the filter does not use the measured velocity",
    "navigation.filter_process_noise_m_s2": "the filter's process noise, a white acceleration per axis held over a step; "
                                            "absent: A / sqrt(n T) from `disturbance.amplitude_m_s2` A (at least 1e-9)",
    "disturbance.kind": "\"paper\": w = A (sin nt, cos 2nt, sin 3nt); \"none\"",
    "disturbance.amplitude_m_s2": "A (1e-6: 0.001 mN on 1 kg)",
    "controller.law": "(14); \"nftsm-cnn-delay\" (43); \"nftsm\" (14) without the network; \"pd\"; \"none\" = open loop, "
                      "zero thrust; or a user's class \"package.module:Class\" "
                      "([Your own law](perturbations.md#your-own-law))",
    "controller.options": "the law's own parameters, `LawContext.options`",
    "controller.a": "a of the surface (13)",
    "controller.b": "b of (13)",
    "controller.g": "g of (13); g/h must exceed p/q",
    "controller.h": "h of (13)",
    "controller.p": "p of (13); 1 < p/q < 2",
    "controller.q": "q of (13)",
    "controller.nu": "exponent of K_2 sig^nu(s) (absent: p/q, as the paper prints)",
    "controller.k1": "the diagonal of K_i1",
    "controller.k2": "the diagonal of K_i2",
    "controller.kappa1": "robust term (17)",
    "controller.kappa2": "robust term (18), psibar",
    "controller.iota": "iota of (17)-(18)",
    "controller.k_u": "k_u of (17)-(18)",
    "controller.sigma1": "weight law (16)",
    "controller.sigma2": "weight law (16)",
    "controller.switch_threshold": "F_iM of (15), which the paper leaves open (absent: `kappa2`)",
    "controller.rho": "rho_i of (43), used only by law \"nftsm-cnn-delay\"",
    "controller.boundary_layer": "the boundary layer's width phi, in the units of s (m): the sliding-mode laws' sign(s) "
                                 "becomes sat(s / phi) in (17)-(18) and in K_2 sig^nu(s) (absent: the paper's law; "
                                 "[Thrusters](thrusters.md))",
    "controller.chebyshev.order": "polynomial order of the basis",
    "controller.chebyshev.position_scale_m": "input scale of the basis (absent: the follower's desired amplitude)",
    "controller.chebyshev.velocity_scale_m_s": "input scale (absent: the follower's desired amplitude)",
    "controller.chebyshev.acceleration_scale_m_s2": "input scale (absent: the follower's desired amplitude)",
    "bus.lease_s": "Zenoh's transport lease each process announces: a link silent this long is closed. Not the freeze "
                   "detector (`degraded.freeze_limit_s`): a process frozen for less keeps its links and what was sent to it",
    "bus.topology": "\"graph\": every agent process connects to the plant and to its neighbours' processes (peers, "
                    "gossip off); \"star\": the plant is a Zenoh router and the agents its clients (see "
                    "[Scale](architecture.md#scale-topology-and-processes))",
    "bus.batch_sliding": "an agent process of several followers puts its followers' s_i of a step in one Batch on "
                         "`slidings/<Z>` for the processes that take Batches (one by one on `sliding/I` for any other "
                         "neighbour), and in a two-phase run whose links all delay s_j by two control periods or "
                         "more an agent of one follower holds its s_i and puts up to ten steps' in one Batch on "
                         "`sliding/I` ([held Slidings](PROTOCOL.md#held-slidings)); false: every s_i one by one, in "
                         "its step. The same result either way ([Batches](PROTOCOL.md#batches-a-process-of-several-followers))",
    "processes.followers_per_process": "followers one agent process hosts (`sff run --followers-per-process K`)",
    "processes.pin_cpus": "`sff run` pins each process to one CPU (the plant to the first, agent processes round robin): "
                          "true, false, or \"auto\" (when every process has a CPU of its own and no other run is on the machine)",
    "network.default.delay.kind": "the delay model of every link",
    "network.default.delay.value_s": "a constant delay",
    "network.default.delay.c_s": "T(t) = c_s + amplitude_s sin(omega_rad_s t + phase_rad), the form of the paper's (51)",
    "network.default.delay.amplitude_s": "see `c_s`; c_s >= \\|amplitude_s\\|",
    "network.default.delay.omega_rad_s": "see `c_s`",
    "network.default.delay.phase_rad": "see `c_s`",
    "network.default.delay.low_s": "uniform on [low_s, high_s]",
    "network.default.delay.high_s": "see `low_s`",
    "network.default.delay.mean_s": "Normal(mean_s, std_s), truncated at 0",
    "network.default.delay.std_s": "see `mean_s`",
    "network.default.delay.mu": "exp(Normal(mu, sigma)) seconds",
    "network.default.delay.sigma": "see `mu`",
    "network.default.delay.file": "a CSV of (time_s, delay_s) measured on a real network, interpolated linearly; read "
                                  "when the scenario loads (relative to its file) and replaced by `times_s`, `delays_s`",
    "network.default.delay.times_s": "the trace inline: strictly increasing times",
    "network.default.delay.delays_s": "the trace's delays, one per time",
    "network.default.delay.at_end": "after the trace's last time: hold its last delay, or loop",
    "network.default.loss.kind": "the loss model of every link",
    "network.default.loss.p": "each message lost with this probability",
    "network.default.loss.p_good_to_bad": "bursty loss: a two-state chain stepped once per message",
    "network.default.loss.p_bad_to_good": "see `p_good_to_bad`",
    "network.default.loss.loss_good": "the loss probability in the good state",
    "network.default.loss.loss_bad": "the loss probability in the bad state",
    "network.default.duplicate_p": "a delivered message is delivered again 1-3 steps later",
    "network.default.reorder_p": "a message is held back by `reorder_extra_s`, so later ones overtake it",
    "network.default.reorder_extra_s": "see `reorder_p`",
    "network.delay_scale": "every imposed delay times this (for delay-margin sweeps)",
    "network.delay_reference": "whose time T_ij is a function of (a trace's time_s too): \"receive\": at t the receiver "
                               "uses the newest message sent at or before t - T(t) (the paper's (43)); \"send\": a "
                               "message sent at t arrives at t + T(t)",
    "network.link.from": "the sender of the directed link from -> to, whose model the keys given replace",
    "network.link.to": "the receiver",
    "network.link.delay": "this link's delay table, as `network.default.delay`",
    "network.link.loss": "this link's loss table, as `network.default.loss`",
    "network.link.duplicate_p": "as `network.default.duplicate_p`, for this link",
    "network.link.reorder_p": "as `network.default.reorder_p`, for this link",
    "network.link.reorder_extra_s": "as `network.default.reorder_extra_s`, for this link",
    "network.partition.start_s": "the window's start",
    "network.partition.end_s": "after `start_s`",
    "network.partition.followers": "the follower ids cut off",
    "network.partition.links": "or only these links, as [from, to] pairs",
    "faults.kind": "kill (SIGKILL the follower's process), freeze (SIGSTOP at `at_s`, SIGCONT at "
                   "`until_s`), restart (a new process for a follower killed before), kill_plant",
    "faults.at_s": "when (the launcher acts when the plant reaches this step)",
    "faults.follower": "whose process (not for kill_plant)",
    "faults.until_s": "a freeze's end, after `at_s`",
    "degraded.freeze_limit_s": "a follower awaited in a step that answers nothing (no control, no answer to the plant's "
                               "pings) for this long (wall) is gone: frozen. Fault tests that want quick detection set "
                               "it short",
    "degraded.reconnect_s": "a follower whose token vanished, or whose queryable is nowhere, is gone unless it answers "
                            "within this time (wall): a link Zenoh re-opens is back in milliseconds, a killed process "
                            "never (so a SIGKILL is seen within it)",
    "degraded.on_loss": "a follower whose thrust is substituted without a scheduled fault to explain it: the run goes "
                        "on and ends degraded (exit 1), or ends at once",
    "degraded.thrust": "meanwhile the plant applies zero thrust, or holds the last command",
    "degraded.hold_max_s": "... for at most this long (simulated), then zero",
    "degraded.neighbours": "its neighbours drop it from (14), or hold its last s_j",
    "degraded.plant_grace_s": "agents wait this long (wall) for a vanished plant to come back",
    "degraded.checkpoint_every_s": "agents send W_i to the plant this often (simulated time)",
    "safety.keep_out_m": "a sphere of this radius about each spacecraft (the leader included) that no other "
                         "spacecraft's centre may enter: a violation when two centres come closer than keep_out_m "
                         "(not 2 keep_out_m); absent: no keep-out (the minimum distances are reported all the same, "
                         "docs/safety.md)",
    "safety.on_violation": "what a violation does: a warning (exit 0); the run ends degraded (exit 1); or it fails at "
                           "the step the plant sees it (exit 1). Each names the pair, when first and the closest "
                           "approach; degrade and fail need keep_out_m",
    "graph.adjacency": "symmetric N x N a_ij >= 0, zero diagonal, in `[[follower]]` order; this or `edges`",
    "graph.edges": "`[[i, j, a_ij], ...]` by follower id, a_ij > 0, each undirected edge once: the sparse form a "
                   "`[formation]` resolves to (a 1,000-follower ring is 1,000 edges in scenario.toml, not a million "
                   "entries); this or `adjacency`",
    "follower.id": "unique",
    "follower.mass_kg": "m_f, the mass the law uses",
    "follower.initial_state": "[x, y, z, vx, vy, vz] in m and m/s, in the leader's frame; this or `initial_roe_m`",
    "follower.initial_roe_m": "its initial state as D'Amico's relative orbital elements scaled by the leader's a, "
                              "[a da, a dlambda, a dex, a dey, a dix, a diy] in m, mapped to the leader's frame by the "
                              "closed form (circular orbits) or the first-order Keplerian map (eccentric ones, inclined "
                              "at least 1 deg); this or `initial_state` (see [Formation design](formation-design.md))",
    "follower.desired": "its desired motion (the table below); this or `desired_roe_m`",
    "follower.desired_roe_m": "its desired motion as relative orbital elements, as `initial_roe_m`, flown by the "
                              "near-circular closed form (a circular-orbit motion: warned of above e = 0.005, with its "
                              "cost); this or `desired`",
    "follower.law": "this follower's law where it differs from `controller.law` (a mixed formation, or a foreign agent's: "
                    "[the wire protocol](PROTOCOL.md)); every law sends s_i (13) to the neighbours",
    "follower.options": "this follower's law parameters, over `controller.options`",
    "follower.pd": "the gains of law \"pd\" (allowed only with `law = \"pd\"`; the defaults filled in)",
    "follower.true_mass_kg": "the spacecraft's true mass at t = 0 (absent: `mass_kg`); the law keeps using `mass_kg`",
    "follower.desired.kind": "\"pco\": a projected circular orbit of radius `rho_m`, phase `phase_deg` (x = -rho cos(nt + "
                             "phi), y = rho/2 sin(nt + phi), z = rho sin(nt + phi)); \"along_track\": a station at "
                             "`offset_m` along x",
    "follower.desired.rho_m": "the pco's radius",
    "follower.desired.phase_deg": "the pco's phase phi",
    "follower.desired.offset_m": "the along_track station on x",
    "follower.pd.kp_per_s2": "law \"pd\": u_i = m_i (q_id'' - kp e_i1 - kd e_i2)",
    "follower.pd.kd_per_s": "see `kp_per_s2`",
    "formation.kind": "the graph: a ring, complete, or a ring with random chords up to `degree`",
    "formation.followers": "how many followers (ids 1..N)",
    "formation.degree": "random_sparse only: every follower has at least this many neighbours",
    "formation.a_ij": "the weight of every edge",
    "formation.rho_m": "projected circular orbits of this radius, their phases spread evenly",
    "formation.phase_offset_deg": "the first follower's phase",
    "formation.mass_kg": "every follower's mass",
    "formation.position_offset_m": "initial state = desired(0) + an offset per axis of a magnitude drawn from [low, high]",
    "formation.velocity_offset_m_s": "likewise for the velocity",
    "formation.seed": "the draws' seed (numpy's PCG64: the same formation on every machine)",
}

HEADER = """# Scenario reference

<!-- Generated by `python -m sff.scenarios.spec.reference docs/scenario-reference.md` from
scenarios/spec/schema.py: edit the schema or scenarios/spec/reference.py, not this page. -->

A scenario is a TOML file; every key below has the default shown (*required*: no default; *none*:
absent unless given, the meaning says what that means), unknown keys are errors and the types are
strict (a string is not a number). A `--set KEY=VALUE` names a key by the dotted path shown here,
a follower's by its id (`--set follower.2.mass_kg=1.1`). Units are SI, named by the key's suffix.
"""

FOOTER_TEMPLATE = """## Checks across keys

A bad file (syntax error, unknown key, wrong type, out-of-range value, a state vector of the
wrong length, a graph that does not match the followers, a missing file) exits with code 2 and
a message such as `sff: error: bad.toml: sim.dt_s: Input should be greater than 0 (found -0.01)`.

Values the physics cannot run are refused the same way, before any process starts
(`scenarios/spec/schema.py`), each in one line naming the key, the bound and what was found:

{checks}
A plant that fails inside a run anyway (an exception no check foresaw: a compiled kernel's, the
disk's) ends it as `failed` with the exception named in summary.json's `error` and in `sff run`'s
last line (the traceback in `logs/plant.log`).
"""

CHECKS = (  # refused, the bound and why: the checks across keys (scenarios/spec/schema.py)
    ("`sim.duration_s` shorter than one step (`dt_s`, or `control_period_s` when given)",
     "a run is at least one (control) step; `duration_s / dt_s` at most 1e9 integration steps"),
    ("`navigation.position_bias_m`, `position_noise_m` (and a follower's own)",
     "the vector's norm (of the bias, or of the noise's standard deviations) below `orbit.radius_m`: an "
     "error the size of the orbit puts the measured follower on the far side of the Earth - no measurement"
     " of a formation, and the law's arithmetic overflows (a bias of 1e300 m killed every agent)"),
    ("`navigation.filter = \"ekf\"` (and a follower's own)",
     "a position noise above 0 on every axis (`filter_position_noise_m`, else `position_noise_m`): the filter's "
     "measurement covariance R must be invertible"),
    ("`navigation.velocity_bias_m_s`, `velocity_noise_m_s`",
     "below the orbital speed sqrt(mu / a), likewise (the bounds `initial_state` has)"),
    ("`orbit.radius_m (1 - orbit.eccentricity)`, the perigee",
     "above the Earth's radius, `plant.forces.EARTH_RADIUS_M` = 6378136.3 m (EGM96, equatorial), whatever "
     "the forces: the central body is the Earth, and a lower perigee is a collision; with drag at least "
     "100 km above it (a lower one is a re-entry within a revolution)"),
    ("`actuator.isp_s` (and a follower's own)",
     "one control step at the thrust limit (3 `thrust_limit_n` for per-axis thrusters, `thrust_limit_n` "
     "for one engine, times 1 + `scale_error`) must burn less than the propellant, the true mass but its "
     "dry 0.1 % (`plant.actuators.MASS_FLOOR`); an Isp that runs the propellant out later in the run at "
     "that thrust is a start-up warning naming the step"),
    ("`sim.seed`, `sff sweep --seed`",
     "0 to 2**63 - 1: numpy takes no negative seed, TOML no larger integer"),
    ("`sff sweep --samples`, grid points x samples",
     "at most 10,000 runs (`scenarios.launch.montecarlo.MAX_SAMPLES`): each is a swarm, validated before "
     "anything starts"),
)
FOOTER = FOOTER_TEMPLATE.format(checks="| refused | bound, and why |\n|---|---|\n" + "\n".join(
    f"| {refused} | {why} |" for refused, why in CHECKS))


@dataclass(frozen=True)
class Row:
    key: str
    type: str
    default: str
    unit: str
    allowed: str
    meaning: str


def unit_of(key: str) -> str:
    name = key.rsplit(".", 1)[-1]
    return next((unit for suffix, unit in UNITS if name.endswith(suffix)), "")


def _value(value) -> str:
    """A default as TOML writes it."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = f"{value:.12g}"
        return text if any(c in text for c in ".en") else f"{text}.0"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_value(v)}" for k, v in value.items()) + "}"
    return str(value)


def _number(value) -> str:
    return "2**63 - 1" if value == schema.MAX_SEED else f"{value:.12g}"


def _flat(metadata) -> list:
    """The constraints of an Annotated's metadata, a nested Field's opened."""
    return [c for m in metadata for c in (_flat(m.metadata) if isinstance(m, FieldInfo) else [m])]


def _bounds(metadata) -> list[str]:
    """annotated-types bounds as text: "> 0", "<= 90", "length 3", "length 1 to 64"."""
    out, low, high = [], None, None
    for m in _flat(metadata):
        if isinstance(m, annotated_types.Gt):
            out.append(f"> {_number(m.gt)}")
        elif isinstance(m, annotated_types.Ge):
            out.append(f">= {_number(m.ge)}")
        elif isinstance(m, annotated_types.Lt):
            out.append(f"< {_number(m.lt)}")
        elif isinstance(m, annotated_types.Le):
            out.append(f"<= {_number(m.le)}")
        elif isinstance(m, (annotated_types.Len, annotated_types.MinLen, annotated_types.MaxLen)):
            low = getattr(m, "min_length", low)
            high = getattr(m, "max_length", high)
        elif getattr(m, "pattern", None):
            out.append(f"matches `{m.pattern}`")
    if low is not None or high is not None:
        out.append(f"length {low}" if low == high else f"length {low or 0} to {high if high is not None else 'any'}")
    return out


def _plural(kind: str) -> str:
    """float -> floats; integer or float -> integers or floats; a list's type -> arrays of it."""
    if kind[0].isdigit():
        return f"arrays of {kind}"
    if kind.startswith("array of "):
        return "arrays of " + kind.removeprefix("array of ")
    return " or ".join(f"{part}s" for part in kind.split(" or "))


def _strip(annotation) -> tuple[object, list]:
    """(the bare type, its Annotated metadata)."""
    metadata = []
    while typing.get_origin(annotation) is typing.Annotated:
        annotation, *extra = typing.get_args(annotation)
        metadata += extra
    return annotation, metadata


def _options(annotation) -> list:
    """The alternatives of a union (X | None, Optional[X]), None left out."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return [a for a in typing.get_args(annotation) if a is not type(None)]
    return [annotation]


def _model_of(annotation) -> type[BaseModel] | None:
    """The table (or list of tables: [[follower]]) a key holds; None for a value."""
    options = [_strip(a)[0] for a in _options(_strip(annotation)[0])]
    if len(options) == 1 and typing.get_origin(options[0]) is list:
        options = [_strip(a)[0] for a in typing.get_args(options[0])]
    models = [a for a in options if isinstance(a, type) and issubclass(a, BaseModel)]
    return models[0] if len(models) == 1 and len(options) == 1 else None


def _variants(annotation) -> list[type[BaseModel]]:
    """The tables of a union chosen by ``kind`` (a delay, a loss); [] for anything else."""
    options = [_strip(a)[0] for a in _options(_strip(annotation)[0])]
    if len(options) == 1:
        options = [_strip(a)[0] for a in _options(options[0])]
    models = [a for a in options if isinstance(a, type) and issubclass(a, BaseModel)]
    return models if len(models) > 1 and all("kind" in m.model_fields for m in models) else []


def type_text(annotation, metadata=()) -> tuple[str, str]:
    """(the type as a user writes it, its allowed values or bounds)."""
    annotation, inner = _strip(annotation)
    bounds = _bounds(list(metadata) + inner)
    options = _options(annotation)
    if len(options) > 1:  # bool | Literal["auto"], list[int | float]
        parts = [type_text(o) for o in options]
        allowed = [p[1] for p in parts if p[1]]
        if bool in options and allowed:  # true, false or "auto"
            allowed.insert(0, "true, false")
        return " or ".join(p[0] for p in parts), ", ".join(allowed + bounds)
    (annotation,) = options
    annotation, inner = _strip(annotation)
    bounds += _bounds(inner)
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        values = typing.get_args(annotation)
        return ("string" if all(isinstance(v, str) for v in values) else "value"), ", ".join(_value(v) for v in values)
    if origin is list:
        (item,) = typing.get_args(annotation)
        item_type, item_allowed = type_text(item)
        length = next((b for b in bounds if b.startswith("length")), "")
        rest = [b for b in bounds if not b.startswith("length")]
        fixed = length and " to " not in length
        what = f"{length.removeprefix('length ')} {_plural(item_type)}" if fixed else f"array of {_plural(item_type)}"
        each = [item_allowed if item_allowed.startswith("each") else f"each {item_allowed}"] if item_allowed else []
        allowed = "; ".join(each + rest + ([length] if length and not fixed else []))
        return what, allowed
    if origin is dict:
        return "table", "; ".join(bounds)
    name = {bool: "boolean", int: "integer", float: "float", str: "string"}.get(annotation, getattr(annotation, "__name__",
                                                                                                     str(annotation)))
    if annotation is str and any(getattr(m, "func", None) is schema._law_name for m in list(metadata) + inner):
        bounds.append(", ".join(f'"{n}"' for n in schema.LAWS) + ', or "package.module:Class"')
    return name, " and ".join(bounds) if len(bounds) == 2 and all(b[0] in "<>" for b in bounds) else "; ".join(bounds)


def _range(allowed: str) -> str:
    """">= 0 and <= 90" -> "0 to 90" (both ends included)."""
    if allowed.startswith(">= ") and " and <= " in allowed and ";" not in allowed:
        low, high = allowed[3:].split(" and <= ")
        return f"{low} to {high}"
    return allowed


def rows_of(model: type[BaseModel], prefix: str, seen_unions: dict) -> tuple[list[Row], list[tuple[str, type]]]:
    """The rows of one table's own keys, and the tables nested in it (key, model) to render after."""
    rows, nested = [], []
    for field_name, field in model.model_fields.items():
        name = field.alias or field_name
        key = f"{prefix}{name}"
        variants = _variants(field.annotation)
        union = tuple(variants)
        if variants and union in seen_unions:  # the same union again (a link's delay): as the first
            rows.append(_row(key, "table", field, "", MEANINGS.get(key, "")))
            continue
        if variants:
            seen_unions[union] = key
            kinds = [typing.get_args(_strip(m.model_fields["kind"].annotation)[0])[0] for m in variants]
            default = field.default
            rows.append(Row(f"{key}.kind", "string", _value(default.kind) if isinstance(default, BaseModel) else "required",
                            "", ", ".join(_value(k) for k in kinds), _meaning(f"{key}.kind")))
            for variant, kind in zip(variants, kinds):
                for sub_name, sub in variant.model_fields.items():
                    if sub_name == "kind":
                        continue
                    sub_type, allowed = type_text(sub.annotation, sub.metadata)
                    rows.append(_row(f"{key}.{sub_name}", sub_type, sub, allowed,
                                     f"*kind = {_value(kind)}*: {_meaning(f'{key}.{sub_name}')}"))
            continue
        nested_model = _model_of(field.annotation)
        if nested_model is not None and key not in OWN_KEYS and nested_model not in (schema.Desired, schema.PdGains):
            nested.append((key, nested_model))
            continue
        if key in OWN_KEYS:  # a follower's own table: each key described from the one it replaces
            base = OWN_KEYS[key]
            for sub_name, sub in nested_model.model_fields.items():
                kind, allowed = type_text(sub.annotation, sub.metadata)
                rows.append(Row(f"{key}.{sub_name}", kind, f"`{base}.{sub_name}`", unit_of(sub_name), _range(allowed),
                                f"this follower's own `{base}.{sub_name}`, key by key"))
            continue
        if nested_model is not None:  # follower.desired, follower.pd: a table of their own below
            rows.append(_row(key, "table", field, "", _meaning(key)))
            continue
        if prefix.rstrip(".") in OWN_SURFACES and field_name in schema.BODY_KEYS:
            kind, allowed = type_text(field.annotation, field.metadata)
            why = " (a formation's differential drag)" if prefix == "follower." else ""
            rows.append(Row(key, kind, f"`spacecraft.{field_name}`", unit_of(key), _range(allowed),
                            f"this spacecraft's own, replacing `spacecraft.{field_name}`{why}"))
            continue
        kind, allowed = type_text(field.annotation, field.metadata)
        rows.append(_row(key, kind, field, allowed, _meaning(key)))
    return rows, nested


def _meaning(key: str) -> str:
    if key not in MEANINGS:
        raise KeyError(f"scenario key {key} has no meaning in scenarios/spec/reference.py MEANINGS: add one")
    return MEANINGS[key]


def _row(key: str, kind: str, field: FieldInfo, allowed: str, meaning: str) -> Row:
    default = "required" if field.default is PydanticUndefined else _value(field.default)
    if isinstance(field.default, BaseModel):
        default = "{}" if not field.default.model_dump(exclude_defaults=True) else _value(field.default.model_dump())
    return Row(key, kind, default, unit_of(key), _range(allowed), meaning)


def _doc(model: type[BaseModel]) -> str:
    doc = model.__doc__ or ""
    if not doc or doc.startswith(model.__name__ + "(") or doc == BaseModel.__doc__ or doc == schema.Section.__doc__:
        return ""
    return " ".join(line.strip() for line in doc.strip().splitlines() if line.strip())


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\\\\|", "\\|")


def render() -> str:
    """The page."""
    seen_unions: dict = {}
    parts = [HEADER]
    used = set()
    pending = list(SECTIONS)
    sections = {key for key, _, _ in SECTIONS}
    for key, model, note in pending:
        rows, nested = rows_of(model, f"{key}." if key else "", seen_unions)
        missing = [k for k, _ in nested if k not in sections]
        if missing:
            raise KeyError(f"tables {missing} of the schema have no section in scenarios/spec/reference.py SECTIONS")
        heading = "The top level" if not key else f"`[[{key}]]`" if key in LISTS else f"`[{key}]`"
        parts.append(f"## {heading}\n")
        field = schema.Scenario.model_fields.get(key)  # a list's bounds: [[follower]] 1 to 1000
        count = [f"Tables: {b.removeprefix('length ')}." for b in _bounds(field.metadata)] if field and key in LISTS else []
        intro = " ".join(t for t in (_doc(model) if model is not schema.Scenario else "", note or "", *count) if t)
        if intro:
            parts.append(f"{intro}\n")
        parts.append("| key | type | default | unit | allowed | meaning |\n|---|---|---|---|---|---|")
        for r in rows:
            parts.append(f"| `{r.key}` | {_cell(r.type)} | {_cell(r.default)} | {r.unit} | {_cell(r.allowed)} | "
                         f"{_cell(r.meaning)} |")
            used.add(r.key)
        parts.append("")
    orphans = sorted(k for k in MEANINGS if k not in used)
    if orphans:
        raise KeyError(f"scenarios/spec/reference.py MEANINGS describes keys the schema does not have: {orphans}")
    parts.append(FOOTER)
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    page = render()
    if argv:
        Path(argv[0]).write_text(page)
    else:
        sys.stdout.write(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
