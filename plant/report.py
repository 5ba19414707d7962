"""The run's end report: summary.json, made one way whoever writes it.

The plant writes it when its run ends (``plant.process``), with what its lockstep saw - events,
absences, stalls, the link records - and the launcher writes it for a plant that died before it
could (``scenarios.launch.launcher``), from what results.h5 holds (after recovering its journal).
Both go through ``write_run_report``: the per-follower metrics of results.h5 (``summarize``), the
warnings the recorded series show, the faults analysed from the events, and the scheduled faults
the run never reached.

A plant that died wrote no event log: the launcher then hands in what it carried out itself (its
own ``fault`` events, ``recorded_by: "launcher"``), so the faults before a ``kill_plant`` keep
their records; what the plant alone saw (``detected``, ``gone``, ``back``) died with it.
"""

from __future__ import annotations

from pathlib import Path

from sff.plant.results import (
    analyse_faults,
    divergence_warnings,
    network_warnings,
    read_datasets,
    summarize,
    write_json_atomic,
)
from sff.plant.safety import safety_summary, scan, violation_message
from sff.plant.settings import PlantSettings


def fault_phases(settings: PlantSettings) -> list[dict]:
    """The schedule, one entry per thing the launcher does: a fault's start, and a freeze's end (its
    SIGCONT) too; each with the step it is due at (the step the plant carries it out before)."""
    dt = settings.dt_s
    phases = []
    for n, f in enumerate(settings.faults):
        due = [("start", f.at_s)] + ([("end", f.until_s)] if f.kind == "freeze" else [])
        for phase, at_s in due:
            step = round(at_s / dt)
            phases.append({"index": n, "kind": f.kind, "phase": phase, "follower": f.follower, "step": step,
                           "sim_time_s": step * dt})
    return phases


def write_run_report(run_dir: Path, settings: PlantSettings, status: str, error: str | None, *, recorded: bool = True,
                     wall_time_s: float = 0.0, stepping_time_s: float = 0.0, agent_counters: dict | None = None,
                     extra: dict | None = None, warnings: list[str] | None = None, events: list[dict] | None = None,
                     neighbour_events: dict | None = None) -> dict:
    """Write ``run_dir/summary.json`` (atomically) and return it. ``recorded``: the run wrote
    results.h5 (a bare run records nothing); ``warnings``: the start-up checks' findings;
    ``events``: the plant's event log (for a plant that died: the faults the launcher carried out)."""
    results = Path(run_dir) / "results.h5"
    recorded = recorded and results.exists()
    events = list(events or [])
    ids = settings.follower_ids
    data = read_datasets(results) if recorded else {}
    summary = summarize(
        data,
        scenario_name=settings.name, follower_ids=ids, dt_s=settings.dt_s, tolerance_m=settings.tolerance_m,
        status=status, wall_time_s=wall_time_s, stepping_time_s=stepping_time_s, agent_counters=agent_counters or {},
        extra={"error": error, **(extra or {})}, surface=settings.surface,
        masses_kg=[f.true_mass_kg for f in settings.followers],
    )
    found = network_warnings(data, ids, settings.kappa1) + divergence_warnings(data, ids, settings.tolerance_m)
    summary["safety"] = None  # no steps recorded: no distances
    if len(data.get("t", ())):
        summary["safety"], nearest = safety_summary(scan(data["q"], settings.keep_out_m), data["t"], ids,
                                                    settings.keep_out_m, settings.on_violation)
        for entry, own in zip(summary["followers"], nearest):
            entry["safety"] = own
        violated = violation_message(summary["safety"])
        if violated and settings.on_violation == "warn":
            found.append(violated)
    summary["warnings"] = list(warnings or []) + found
    summary["run_warnings"] = found  # what the run itself showed (sff run prints them)
    summary["events"] = events
    summary["faults"] = analyse_faults(events, data, ids, settings.tolerance_m)
    reached = {(f["index"], f["phase"]) for f in summary["faults"]}
    summary["faults_not_reached"] = [f for f in fault_phases(settings) if (f["index"], f["phase"]) not in reached]
    summary["neighbour_events"] = neighbour_events or {}
    if settings.design:
        summary["formation_design"] = settings.design
    write_json_atomic(Path(run_dir) / "summary.json", summary)
    return summary
