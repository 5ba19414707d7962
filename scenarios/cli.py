"""The ``sff`` command line.

    sff run [SCENARIO] [--out DIR] [--set KEY=VALUE ...] [--listen ENDPOINT]
    sff plot DIR
    sff compare RUN_A RUN_B [--out FILE]
    sff export RUN --format oem|csv [--out FILE]
    sff sweep SCENARIO --grid KEY=v1,v2,... [--grid ...] [--out DIR] [--jobs N]
              [--samples N --seed S --random KEY=DIST:ARGS ...] [--scheduler tls://HOST:8786 --certs DIR]
    sff cluster scheduler --certs DIR [--host H] [--port P] | sff cluster worker tls://H:P --certs DIR
    sff plant SCENARIO --run-id ID [--listen ENDPOINT] [--connect ENDPOINT] [--out DIR] [--set ...]
    sff agent --id I --run-id ID --connect ENDPOINT [--listen ENDPOINT]
    sff router --listen ENDPOINT
    sff watch --connect ENDPOINT [--run-id ID] [--once] [--run-key-file FILE]
    sff certs DIR [--scenario S] [--followers-per-process K] [--plant-endpoint tls/HOST:PORT]
              [--router-endpoint tls/HOST:PORT]
    sff bench [--steps N] [--repeats R] [--ring-repeats R] [--sizes 3,10,30,100,1000] [--floor PATH]
    sff bench --delay [--steps N] [--repeats R] | --peers [--repeats R] [--helics-python PYTHON]
    sff bench --trust [--trials N] [--flood-s S] | --soak [--soak-s S] [--soak-factor F]
    sff bench --perturbed [--orbits X] [--repeats R] | --cluster [--samples N] [--netns] | --startup [--repeats R]
    sff bench --campaign [--samples N] [--repeats R] [--no-cluster]
    sff bench --sparse [--sizes 300,1000] [--ring-repeats R]

Exit codes (bus.process): 0 success, 1 a run that failed or was degraded, 2 bad input (scenario,
arguments), 130 interrupted (a sweep stopped by SIGTERM: 143).
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sff.bus.process import EXIT_BAD_INPUT, EXIT_BROKEN_PIPE, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, id_list

DEFAULT_PLANT_LISTEN = "tcp/0.0.0.0:7447"


def _bad_input(message: str) -> int:
    print(f"sff: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _terminate_like_ctrl_c(signum, frame) -> None:
    raise KeyboardInterrupt


MAX_FOLLOWER_LINES = 10  # a larger formation's results are summed up in three lines (each follower's: summary.json)


def follower_lines(followers: list[dict]) -> list[str]:
    """The run's result per follower for the terminal; for more than ``MAX_FOLLOWER_LINES``
    followers the spread over them, and who is worst."""
    if len(followers) <= MAX_FOLLOWER_LINES:
        lines = []
        for f in followers:
            e, settle = f.get("final_position_error_m"), f.get("settle_time_s")
            delta_v = (f.get("effort") or {}).get("delta_v_m_s")
            lines.append(f"  follower {f['id']}: no steps recorded" if e is None else
                         f"  follower {f['id']}: final |e1| = {e:.3e} m, settled at "
                         f"{'-' if settle is None else f'{settle:.2f} s'}, max |u| = {f.get('max_thrust_n', 0):.3f} N"
                         + ("" if delta_v is None else f", delta-v {delta_v:.4g} m/s"))
        return lines
    recorded = [f for f in followers if f.get("final_position_error_m") is not None]
    if not recorded:
        return [f"  {len(followers)} followers: no steps recorded"]
    errors = sorted(recorded, key=lambda f: f["final_position_error_m"])
    worst = errors[-1]
    settled = [f["settle_time_s"] for f in recorded if f.get("settle_time_s") is not None]
    delta_v = sorted(f["effort"]["delta_v_m_s"] for f in recorded if (f.get("effort") or {}).get("delta_v_m_s") is not None)
    lines = [f"  {len(followers)} followers: final |e1| median {errors[len(errors) // 2]['final_position_error_m']:.3e} m, "
             f"worst {worst['final_position_error_m']:.3e} m (follower {worst['id']}); max |u| "
             f"{max(f.get('max_thrust_n', 0) for f in recorded):.3f} N",
             f"  settled: {len(settled)} of {len(followers)}" + (f", the last at {max(settled):.2f} s" if settled else "")
             + (f"; delta-v median {delta_v[len(delta_v) // 2]:.4g} m/s, most {delta_v[-1]:.4g} m/s, all "
                f"{sum(delta_v):.4g} m/s" if delta_v else ""),
             "  each follower's figures: summary.json (followers)"]
    if len(recorded) < len(followers):
        lines.insert(1, f"  no steps recorded for {len(followers) - len(recorded)} follower(s)")
    return lines


MAX_FAULT_LINES = 10  # beyond, a count: every fault's record is in summary.json (faults, faults_not_reached)
EVENTS_COUNTED = ("gone", "back", "not_back", "slow_step", "plant_stalled", "left_during_startup")


def _fault_name(f: dict) -> str:
    if f["kind"] == "kill_plant":
        return "kill_plant"
    what = "thaw" if f["kind"] == "freeze" and f.get("phase") == "end" else f["kind"]
    return f"{what} follower {f['follower']}"


def _fault_outcome(f: dict) -> str:
    """What became of a fault the run reached: carried out or not, and what the plant saw of it."""
    if not f.get("carried_out", f.get("executed_wall_time") is not None):
        return "NOT carried out (nobody answered the plant's query: the run failed)"
    said = ["carried out"]
    if f.get("detected_at_step") is not None:
        said.append(f"out from step {f['detected_at_step']}")
    if f.get("detected_how"):
        said.append(f"detected after {f['detected_after_s']:.3g} s ({f['detected_how']})")
    if f.get("recorded_by") == "launcher":
        pass  # the plant died: what it saw of the fault died with it (a note follows the list)
    elif f.get("rejoined_at_step") is not None:
        after = f.get("rejoined_after_s")
        said.append(f"back at step {f['rejoined_at_step']}" + ("" if after is None else f" after {after:.3g} s"))
        again = f.get("reconverged_after_sim_s")
        said.append("not re-converged by the end" if again is None else f"re-converged {again:.3g} s (sim) later")
    elif f["kind"] == "restart" or (f["kind"] == "freeze" and f.get("phase") == "end"):
        said.append("not back by the run's end")
    return "; ".join(said)


def fault_lines(s: dict, quiet: bool = False) -> list[str]:
    """The run's faults for the terminal: a count, then one line each (in step order; beyond
    ``MAX_FAULT_LINES`` a count of the rest) and a count of the plant's other events. Quiet: the
    count alone. Nothing for a run without faults or events."""
    reached, not_reached = s.get("faults") or [], s.get("faults_not_reached") or []
    counts = {}
    for e in s.get("events") or []:
        if e.get("event") in EVENTS_COUNTED:
            counts[e["event"]] = counts.get(e["event"], 0) + 1
    lines = []
    if reached or not_reached:
        done = sum(1 for f in reached if f.get("carried_out", f.get("executed_wall_time") is not None))
        parts = [f"{done} carried out"] + ([f"{len(reached) - done} NOT carried out"] if done < len(reached) else []) \
            + ([f"{len(not_reached)} not reached"] if not_reached else [])
        lines.append(f"faults: {len(reached) + len(not_reached)} scheduled ({', '.join(parts)})")
    if quiet:
        return lines
    listed = sorted([(f, _fault_outcome(f)) for f in reached] + [(f, "not reached") for f in not_reached],
                    key=lambda item: (item[0]["step"], item[0]["index"], item[0].get("phase") != "start"))
    for f, outcome in listed[:MAX_FAULT_LINES]:
        lines.append(f"  {_fault_name(f)} at {f['sim_time_s']:g} s (step {f['step']}): {outcome}")
    if len(listed) > MAX_FAULT_LINES:
        lines.append(f"  and {len(listed) - MAX_FAULT_LINES} more, see summary.json (faults)")
    if any(f.get("recorded_by") == "launcher" for f in reached):
        lines.append("  (the launcher's records: the plant died, and what it saw of the faults with it)")
    if counts:
        lines.append("events: " + ", ".join(f"{name} {n}" for name, n in counts.items()) + " (summary.json events)")
    return lines


def safety_lines(s: dict) -> list[str]:
    """The run's closest approach for the terminal (which pair, how close, when) and, with a
    keep-out, whether it was violated: the first violating pair and the closest approach inside it."""
    from sff.plant.safety import pair_name, violation_story

    safety = s.get("safety")
    if not safety or safety.get("min_distance_m") is None:
        return []
    lines = [f"  closest approach: {safety['min_distance_m']:.4g} m, {pair_name(safety['closest_pair'])} at "
             f"{safety['time_s']:g} s"]
    keep_out = safety.get("keep_out_m")
    if keep_out is None:
        return lines
    story = violation_story(safety)
    lines.append(f"  keep-out {keep_out:g} m: not violated" if story is None else
                 f"  keep-out {keep_out:g} m VIOLATED (on_violation = {safety['on_violation']}): {story}")
    return lines


def cmd_run(args: argparse.Namespace) -> int:
    from sff.scenarios.launch.early import EarlyPlant
    from sff.scenarios.launch.zygote import ZYGOTE_ENV

    # The plant's process first, before this one's imports: its own (and numba's) go on meanwhile on
    # the other core (scenarios.launch.early). A campaign's point forks its processes warm instead.
    early = None if os.environ.get(ZYGOTE_ENV) else EarlyPlant()
    try:
        return _run(args, early)
    finally:
        if early is not None:
            early.discard()  # not used (bad input, say): it ends


def _run(args: argparse.Namespace, early) -> int:
    import signal

    from sff.scenarios.launch.launcher import process_start_time, run_scenario
    from sff.scenarios.spec.loader import ScenarioError

    signal.signal(signal.SIGTERM, _terminate_like_ctrl_c)  # SIGTERM stops the run as Ctrl-C does
    from sff.bus.process import die_with_parent

    die_with_parent()  # started by a Dask worker (scenarios.launch.cluster): SIGTERM if it dies

    overrides = list(args.set) + _realtime_sets(args.realtime)
    if args.followers_per_process is not None:
        overrides.append(f"processes.followers_per_process={args.followers_per_process}")
    try:
        result = run_scenario(args.scenario, overrides, args.out, args.listen, show_progress=not args.quiet,
                              faults=args.fault, zenoh_config=args.zenoh_config, figures=False, label=args.label,
                              started_at=process_start_time(),  # summary.json's startup_s: from `sff run` itself
                              early_plant=early)
    except ScenarioError as error:
        return _bad_input(str(error))
    # the result first: a swarm's figures take a while
    print_result(result.run_dir, result.summary, result.message, quiet=args.quiet)
    if args.no_figures or not result.summary:
        return result.exit_code
    return _figures_after_run(result, progress=not args.quiet)


def _figures_after_run(result, progress: bool) -> int:
    """`sff run`'s figures, drawn after its result is on the terminal; Ctrl-C there ends with
    exit 130 and a line saying how to draw them, not a traceback."""
    from sff.scenarios.launch.launcher import draw_figures

    try:
        why_not = draw_figures(result, progress=progress)
    except KeyboardInterrupt:
        print(f"sff: figures interrupted (those drawn are whole); sff plot {result.run_dir} draws them",
              file=sys.stderr)
        return EXIT_INTERRUPTED if result.exit_code == EXIT_OK else result.exit_code
    if why_not:
        print(f"sff: {why_not}", file=sys.stderr)
    elif (result.run_dir / "figures").is_dir():
        print(f"figures: {result.run_dir / 'figures'}")
    return result.exit_code


def print_result(run_dir: Path, s: dict, message: str = "", quiet: bool = False) -> None:
    """The run's result on the terminal, the same whichever role ran it (sff run, a hand-started sff plant);
    ``quiet``: its faults as one count line."""
    print(f"run directory: {run_dir}")
    if s:
        in_journal = s.get("steps_in_journal") or 0
        where = f" (+{in_journal} in the journal: `sff plot` appends them)" if in_journal else ""
        stepping_s = s.get("stepping_time_s") or 0.0
        how_fast = (f"in {stepping_s:.2f} s ({s.get('steps_per_s', 0):.0f} steps/s)" if stepping_s > 0 or not s.get("steps")
                    else "(the stepping time was not measured)")
        print(
            f"{s.get('status')}: {s.get('steps')} steps{where}, {s.get('sim_time_s', 0):.2f} s simulated {how_fast}; "
            f"converged: {'yes' if s.get('converged') else 'no'}"
        )
        from sff.scenarios.spec.design import result_lines

        for line in follower_lines(s.get("followers", [])) + result_lines(s.get("formation_design")) + safety_lines(s) + \
                fault_lines(s, quiet):
            print(line)
        for warning in s.get("run_warnings", []):
            print(f"sff: warning: {warning}", file=sys.stderr)
        realtime = s.get("realtime")
        if realtime:
            worst = max((f["latency_p99_s"] or 0.0 for f in realtime["followers"].values()), default=0.0)
            print(f"  real time x{realtime['factor']:g} (not bit-reproducible): {realtime['deadline_misses']} deadline "
                  f"misses ({100 * realtime['miss_fraction']:.3g} % of controls, deadline "
                  f"{1e3 * realtime['deadline_s']:.3g} ms), worst p99 latency {1e3 * worst:.2f} ms, plant start lag "
                  f"max {1e3 * realtime['max_start_lag_s']:.1f} ms")
    if message:
        print(f"sff: {message}", file=sys.stderr)


def cmd_plot(args: argparse.Namespace) -> int:
    from sff.plant.recorder import recover
    from sff.scenarios.report.figures import make_figures
    from sff.scenarios.report.rundir import results_file
    from sff.scenarios.spec.loader import RunDataError

    run_dir = Path(args.run_dir)
    if not (run_dir / "results.h5").exists():
        return _bad_input(f"{run_dir}: no results.h5 here (is this a run directory?)")
    try:
        results = results_file(run_dir)
    except RunDataError as error:
        print(f"sff: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    recovered = recover(results)
    if recovered:
        print(f"recovered {recovered} steps from the journal of an interrupted plant")
    try:
        paths = make_figures(run_dir, progress=True)
    except KeyboardInterrupt:
        print(f"sff: interrupted; the figures drawn so far are whole, sff plot {run_dir} draws them all",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    for path in paths:
        print(path)
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    from sff.scenarios.report.figures import compare_runs
    from sff.scenarios.report.rundir import results_file
    from sff.scenarios.spec.loader import RunDataError

    dirs = [Path(d) for d in args.run_dirs]
    seen: dict[Path, Path] = {}
    for d in dirs:  # a shell glob that matches a run twice (runs/paper-* runs/paper-delay-*) drew it twice
        if d.resolve() in seen:
            return _bad_input(f"sff compare: {d} is given twice (also as {seen[d.resolve()]}): give each run once")
        seen[d.resolve()] = d
    for d in dirs:
        if not (d / "results.h5").exists():
            return _bad_input(f"{d}: no results.h5 here (is this a run directory?)")
        try:
            results_file(d)
        except RunDataError as error:
            print(f"sff: error: {error}", file=sys.stderr)
            return EXIT_FAILED
    out = Path(args.out) if args.out else dirs[-1] / "figures" / "compare.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    for path in compare_runs(dirs, out):
        print(path)
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from sff.plant.recorder import recover
    from sff.scenarios.report.export import DEFAULT_NAMES, ExportError, check_writer, export_run
    from sff.scenarios.report.rundir import results_file
    from sff.scenarios.spec.loader import RunDataError

    run_dir = Path(args.run_dir)
    if not (run_dir / "results.h5").exists():
        return _bad_input(f"{run_dir}: no results.h5 here (is this a run directory?)")
    out = Path(args.out) if args.out else run_dir / DEFAULT_NAMES[args.format]
    why = unwritable(out)
    if why:
        return _bad_input(f"--out {out}: {why}")
    try:
        check_writer(args.format)
    except ExportError as error:
        return _bad_input(str(error))
    try:
        recovered = recover(results_file(run_dir))
        if recovered:
            print(f"recovered {recovered} steps from the journal of an interrupted plant")
        path = export_run(run_dir, args.format, out)
    except RunDataError as error:
        print(f"sff: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as error:
        return _bad_input(f"--out {out}: cannot be written ({error.strerror or error})")
    print(path)
    return EXIT_OK


def unwritable(out: Path) -> str | None:
    """Why a file cannot be written at out (None: it can), before any work is done."""
    if out.is_dir():
        return "is a directory (give a file name)"
    parent = out.parent
    if not parent.is_dir():
        return f"{parent} is not a directory" if parent.exists() else f"no directory {parent}"
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        return "not writable"
    return None


def cmd_sweep(args: argparse.Namespace) -> int:
    from sff.scenarios.launch.montecarlo import MonteCarlo, parse_random
    from sff.scenarios.launch.sweep import default_sweep_dir, is_sweep_file, read_sweep_file, run_sweep
    from sff.scenarios.spec.loader import ScenarioError

    out = Path(args.out) if args.out else default_sweep_dir(args.scenario, args.resume)
    try:
        scenario, grid, sets, monte_carlo = args.scenario, list(args.grid), list(args.set), None
        if is_sweep_file(args.scenario):
            scenario, file_grid, file_sets, monte_carlo = read_sweep_file(args.scenario)
            grid, sets = file_grid + grid, file_sets + sets
        if args.random or args.samples is not None:
            if not args.random or args.samples is None:
                raise ScenarioError("a Monte Carlo needs --samples N and at least one --random KEY=DIST:ARGS")
            keys = (monte_carlo.keys if monte_carlo else ()) + tuple(parse_random(r) for r in args.random)
            monte_carlo = MonteCarlo(args.samples, args.seed if args.seed is not None else 1, keys)
        elif args.seed is not None:
            if monte_carlo is None:
                raise ScenarioError("--seed is the Monte Carlo's (with --samples and --random); the scenario's "
                                    "is sim.seed (--set sim.seed=S, or --grid sim.seed=1,2,3)")
            monte_carlo = MonteCarlo(monte_carlo.samples, args.seed, monte_carlo.keys)
        code, table = run_sweep(scenario, grid, sets, out, args.jobs, show_progress=not args.quiet,
                                figures=not args.no_figures, resume=args.resume, monte_carlo=monte_carlo,
                                scheduler=args.scheduler, certs=args.certs, insecure=args.insecure, warm=not args.cold)
    except ScenarioError as error:
        return _bad_input(str(error))
    except KeyboardInterrupt:  # before the runs started (validating the points)
        return EXIT_INTERRUPTED
    print(table.read_text(), end="")
    stats = out / "sweep_stats.csv"
    print(f"table: {table}; " + (f"statistics: {stats}; " if stats.exists() else "") + f"figures: {out}/sweep_*.png")
    if code > 128:
        import signal

        print(f"sff: sweep stopped by {signal.Signals(code - 128).name}: every run stopped; the table holds the points "
              f"that ran (interrupted: stopped mid-run; not run: never started); `sff sweep ... --out {out} --resume` "
              f"completes it", file=sys.stderr)
    return code


@dataclass(frozen=True)
class PlantInputs:
    """What ``sff plant`` makes of its scenario before it starts: the scenario's name, the plant's
    settings, the resolved scenario's text and the checks' warnings. ``sff run`` makes them from the
    scenario it has validated for the plant it started early (scenarios.launch.early), which then
    never imports the scenario's models (pydantic, 0.2 s of its CPU before step 0)."""

    name: str
    settings: object  # plant.settings.PlantSettings
    text: str
    warnings: list[str]


def plant_inputs_of(scenario) -> PlantInputs:
    """The plant's inputs of a validated scenario: what ``plant_inputs`` makes of the scenario's
    resolved file (``dump_scenario``) without reading it again (tests/unit/test_early_plant.py holds
    the two equal for every shipped preset)."""
    from sff.scenarios.spec.checks import scenario_warnings
    from sff.scenarios.spec.loader import dump_scenario
    from sff.scenarios.spec.model import plant_settings

    return PlantInputs(scenario.name, plant_settings(scenario), dump_scenario(scenario), scenario_warnings(scenario))


def plant_inputs(args: argparse.Namespace) -> PlantInputs:
    """The scenario of ``sff plant ARGS`` read, validated and made the plant's (ScenarioError)."""
    from sff.scenarios.spec.loader import load_scenario

    return plant_inputs_of(load_scenario(args.scenario, args.set + _realtime_sets(args.realtime)))


def cmd_plant(args: argparse.Namespace, inputs: PlantInputs | None = None) -> int:
    """``sff plant``; ``inputs``: its scenario already read (``plant_inputs``, by sff run)."""
    from sff.bus.process import READY_LINE, die_with_parent, install_signal_handlers, setup_logging
    from sff.scenarios.launch.children import CLAIMED_ENV

    setup_logging("plant")
    install_signal_handlers()
    die_with_parent()
    if inputs is None:
        from sff.scenarios.spec.loader import ScenarioError

        try:
            inputs = plant_inputs(args)
        except ScenarioError as error:
            return _bad_input(str(error))
    from sff.bus.auth import RunKey, RunKeyError, nonce_from_environment
    from sff.bus.session import SessionError, file_endpoints
    from sff.plant.process import PlantProcess

    try:
        run_key = RunKey.from_environment(args.run_key_file)
        nonce = nonce_from_environment()  # sff run's choice of the run instance, else the plant draws one
    except RunKeyError as error:
        return _bad_input(f"sff plant: {error}")
    out = Path(args.out) if args.out else Path("runs") / f"{inputs.name}-{args.run_id}"
    text = inputs.text
    if os.environ.get(CLAIMED_ENV) != str(out.resolve()):  # sff run claimed it for this plant already
        from sff.scenarios.launch.launcher import claim_run_dir
        from sff.scenarios.spec.loader import ScenarioError

        try:
            claim_run_dir(out, text)
        except ScenarioError as error:
            return _bad_input(str(error))
    try:
        listen = [args.listen] if args.listen else []
        if not listen and not file_endpoints(args.zenoh_config, "listen", "peer"):
            listen = [DEFAULT_PLANT_LISTEN]
    except SessionError as error:
        print(f"sff plant: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    plant = PlantProcess(inputs.settings, text, out, args.run_id, listen=listen, connect=args.connect, bare=args.bare,
                         warnings=inputs.warnings, zenoh_config=args.zenoh_config, run_key=run_key, nonce=nonce)
    try:
        # The session opens inside run(); announce readiness from its first moment.
        # The marker is for a launcher reading the plant's stdout (a pipe), not for a person's terminal.
        marker = (lambda: print(f"{READY_LINE} {' '.join(listen) or 'as configured'}", flush=True)) \
            if sys.stdout is not None and not sys.stdout.isatty() else None
        code = plant.run(on_listening=marker)
    except SessionError as error:
        print(f"sff plant: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if os.environ.get(CLAIMED_ENV) != str(out.resolve()):  # started by hand: the result as sff run shows it
        import json

        try:
            summary = json.loads((out / "summary.json").read_text())
        except (OSError, ValueError):
            summary = {}
        print_result(out, summary, summary.get("error") or "")
        print(f"figures: sff plot {out}")
    return code


def cmd_agent(args: argparse.Namespace) -> int:
    from sff.agents.process import AgentHost
    from sff.bus.auth import RunKey, RunKeyError
    from sff.bus.process import die_with_parent, install_signal_handlers, setup_logging
    from sff.bus.session import SessionError, file_endpoints

    if len(set(args.id)) != len(args.id):
        return _bad_input(f"--id: each follower once, found {args.id}")
    setup_logging("agent-" + id_list(args.id, limit=3).replace(" ", ""))
    install_signal_handlers()
    die_with_parent()
    try:
        host = AgentHost(
            args.id, args.run_id, connect=args.connect, listen=args.listen, lease_s=args.lease_s,
            startup_timeout_s=args.startup_timeout_s, bare=args.bare, mode=args.mode, zenoh_config=args.zenoh_config,
            run_key=RunKey.from_environment(args.run_key_file),
        )
        if not args.connect and not file_endpoints(args.zenoh_config, "connect", host.mode):
            return _bad_input("sff agent: give --connect ENDPOINT (the plant's), or a --zenoh-config that lists "
                              "connect endpoints")
    except (SessionError, RunKeyError) as error:
        return _bad_input(f"sff agent: {error}")
    from sff.bus.process import AGENT_READY_LINE

    def declared() -> None:
        try:  # one write: the launcher closes its end once it has read the line
            os.write(sys.stdout.fileno(), f"{AGENT_READY_LINE}\n".encode())
        except OSError:
            pass

    # The marker is for a launcher reading the agent's stdout (a pipe), not for a person's terminal.
    return host.run(on_declared=declared if sys.stdout is not None and not sys.stdout.isatty() else None)


def cmd_router(args: argparse.Namespace) -> int:
    import threading

    from sff.bus.process import Terminated, install_signal_handlers, setup_logging
    from sff.bus.session import SessionError, file_endpoints, open_session
    from sff.bus.session import close as close_session

    setup_logging("router")
    install_signal_handlers()
    try:
        listen = args.listen + [e for e in file_endpoints(args.zenoh_config, "listen", "router") if e not in args.listen]
        if not listen:
            return _bad_input("sff router: give --listen ENDPOINT, or a --zenoh-config that lists listen endpoints")
        session = open_session(listen=args.listen, connect=args.connect, mode="router", zenoh_config=args.zenoh_config)
    except SessionError as error:
        print(f"sff router: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"router listening on {', '.join(listen)}; Ctrl-C to stop", flush=True)
    try:
        threading.Event().wait()
    except (KeyboardInterrupt, Terminated):
        pass
    finally:
        close_session(session)
    return EXIT_OK


def cmd_watch(args: argparse.Namespace) -> int:
    from sff.bus.auth import RunKey, RunKeyError
    from sff.bus.process import Terminated, install_signal_handlers
    from sff.bus.session import SessionError, file_endpoints, open_session
    from sff.bus.session import close as close_session
    from sff.scenarios.ops.watch import watch

    install_signal_handlers()
    try:
        if not args.connect and not file_endpoints(args.zenoh_config, "connect", "client"):
            return _bad_input("sff watch: give --connect ENDPOINT (a plant's or a router's), or a --zenoh-config that "
                              "lists connect endpoints")
        run_key = RunKey.from_file(args.run_key_file) if args.run_key_file is not None else None
        session = open_session(connect=args.connect, mode="client", zenoh_config=args.zenoh_config,
                               connect_timeout_s=args.connect_timeout_s)
    except SessionError as error:
        unreached = "Unable to connect" in str(error)  # nothing listens there (yet), as against a bad locator
        return _bad_input(f"sff watch: {error}" + (
            f"\nnothing listened on {' '.join(args.connect) or 'the endpoints'} within {args.connect_timeout_s:g} s "
            "(--connect-timeout-s): a run's plant listens only once it has started (sff run: after it compiled its "
            "numeric core, if it had to), so try again, or give the plant's or a router's endpoint" if unreached else ""))
    except RunKeyError as error:
        return _bad_input(f"sff watch: {error}")
    try:
        return watch(session, " ".join(args.connect) or "(from --zenoh-config)", args.run_id, args.once,
                     args.interval_s, sys.stdout, run_key)
    except (KeyboardInterrupt, Terminated):
        return EXIT_OK
    finally:
        close_session(session)


def cmd_certs(args: argparse.Namespace) -> int:
    from sff.scenarios.ops.certs import CertsError, make_deployment
    from sff.scenarios.spec.loader import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario, [])
        k = args.followers_per_process or scenario.processes.followers_per_process
        written = make_deployment(args.directory, [f.id for f in scenario.follower], args.plant_endpoint,
                                  args.router_endpoint, k)
    except (ScenarioError, CertsError) as error:
        return _bad_input(str(error))
    except OSError as error:
        return _bad_input(f"{args.directory}: {error.strerror or error}")
    print(f"wrote a certificate authority, a certificate per role and {len(written)} Zenoh configs to "
          f"{args.directory.resolve()}:")
    for path in written:
        print(f"  {path.name}")
    print("keep ca.key offline; give each host its own .json5 with the files it names")
    print(f"and Dask's TLS material in {args.directory.resolve() / 'dask'} (its own CA; sff cluster ... --certs DIR, "
          f"sff sweep --scheduler tls://... --certs DIR)")
    return EXIT_OK


def cmd_cluster(args: argparse.Namespace) -> int:
    import importlib.util

    from sff.scenarios.launch.cluster_node import become, scheduler_argv, worker_argv
    from sff.scenarios.ops.dask_tls import DaskTLSError

    if importlib.util.find_spec("distributed") is None:
        return _bad_input("sff cluster needs Dask: pip install 'sff[cluster]'")
    try:
        if args.role == "scheduler":
            argv = scheduler_argv(args.certs, args.host, args.port)
        else:
            argv = worker_argv(args.scheduler, args.certs, args.host, args.swarms, args.name, args.local_directory)
    except DaskTLSError as error:
        return _bad_input(str(error))
    become(argv)  # Dask's own command from here on (its Ctrl-C and SIGTERM handlers stop it cleanly)
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    from sff.scenarios.bench.speed import run_bench

    if args.trust:
        from sff.scenarios.bench.trust import run_trust

        if args.flood_s < 0:
            return _bad_input(f"--flood-s: expected seconds >= 0, found {args.flood_s:g}")
        out = args.out or Path("runs") / f"trust-{time.strftime('%Y%m%d-%H%M%S')}.json"
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        report = run_trust(trials=args.trials, flood_s=args.flood_s, out=Path(out))
        if args.json:
            print(json.dumps(report, indent=2))
        from sff.scenarios.bench.trust import silent_trials

        return EXIT_FAILED if silent_trials(report) else EXIT_OK
    if args.peers:
        from sff.scenarios.bench.peers import run_peers_bench

        out = args.out or Path("runs") / f"peers-{time.strftime('%Y%m%d-%H%M%S')}.json"
        try:
            report = run_peers_bench(args.repeats or 5, helics=args.helics_python, out=Path(out), steps=args.steps)
        except ValueError as error:
            return _bad_input(str(error))
        if args.json:
            print(json.dumps(report, indent=2))
        return EXIT_OK
    if args.startup:
        from sff.scenarios.bench.startup import print_report, run_startup

        out = args.out or Path("runs") / f"startup-{time.strftime('%Y%m%d-%H%M%S')}.json"
        print_report(run_startup(args.repeats or 5, Path(out)))
        print(f"report: {out}")
        return EXIT_OK
    if args.soak:
        from sff.scenarios.bench.soak import print_report, run_soak

        if args.soak_s <= 0 or args.soak_factor <= 0 or args.soak_sample_s <= 0:
            return _bad_input("--soak-s, --soak-factor and --soak-sample-s must be > 0")
        out = args.out or Path("runs") / f"soak-{time.strftime('%Y%m%d-%H%M%S')}.json"
        report = run_soak(args.soak_scenario, args.soak_s, args.soak_factor, args.soak_sample_s, out=Path(out))
        print_report(report)
        print(f"report: {out}")
        return EXIT_OK if report["flat"] else EXIT_FAILED
    if args.campaign:
        from sff.scenarios.bench.campaign import run_campaign_bench

        out = args.out or Path("runs") / f"campaign-{time.strftime('%Y%m%d-%H%M%S')}.json"
        report = run_campaign_bench(args.samples or 20, repeats=args.repeats or 2, cluster=not args.no_cluster,
                                    out=Path(out))
        print(f"report: {out}")
        if args.json:
            print(json.dumps(report, indent=2))
        return EXIT_OK if report["warm_digests_equal_cold"] else EXIT_FAILED
    if args.cluster:
        from sff.scenarios.bench.cluster import run_cluster_bench

        out = args.out or Path("runs") / f"cluster-{time.strftime('%Y%m%d-%H%M%S')}.json"
        report = run_cluster_bench(args.samples or 40, out=Path(out), netns=args.netns)
        print(f"report: {out}")
        if args.json:
            print(json.dumps(report, indent=2))
        return EXIT_OK
    if args.sparse:
        from sff.scenarios.bench.speed import SPARSE, run_sparse_bench

        try:
            sizes = [int(n) for n in args.sizes.split(",")] if args.sizes else [300]
        except ValueError:
            sizes = []
        if not sizes or not set(sizes) <= set(SPARSE):
            return _bad_input(f"--sparse --sizes: expected some of {','.join(map(str, SPARSE))}, found {args.sizes!r}")
        report = run_sparse_bench(sizes, repeats=args.ring_repeats, out=args.out)
        if args.json:
            print(json.dumps(report, indent=2))
        return EXIT_OK
    if args.perturbed:
        from sff.scenarios.bench.perturbed import run_perturbed

        if not args.orbits > 0:
            return _bad_input(f"--orbits: expected a number > 0, found {args.orbits:g}")
        out = args.out or Path("runs") / f"perturbed-{time.strftime('%Y%m%d-%H%M%S')}.json"
        report = run_perturbed(args.orbits, args.repeats or 3, out=Path(out))
        print(f"report: {out}")
        if args.json:
            print(json.dumps(report, indent=2))
        return EXIT_OK
    if args.floor is not None and not args.floor.is_file():
        return _bad_input(f"--floor {args.floor}: no such file")
    try:
        sizes = [int(n) for n in args.sizes.split(",")] if args.sizes else None
    except ValueError:
        return _bad_input(f"--sizes: expected some of 3,10,30,100,1000 separated by commas, found {args.sizes!r}")
    try:
        factors = [float(f) for f in args.realtime_factors.split(",") if f.strip()]
    except ValueError:
        return _bad_input(f"--realtime-factors: expected numbers separated by commas, found {args.realtime_factors!r}")
    if any(not f > 0 for f in factors):
        return _bad_input(f"--realtime-factors: every factor must be > 0, found {args.realtime_factors!r}")
    if sizes and not set(sizes) <= {3, 10, 30, 100, 1000}:
        return _bad_input(f"--sizes: expected some of 3,10,30,100,1000, found {args.sizes}")
    report = run_bench(steps=args.steps, repeats=args.repeats or 5, ring_repeats=args.ring_repeats, sizes=sizes,
                       floor=args.floor, out=args.out, per_process=args.per_process, realtime_factors=factors,
                       delay_only=args.delay)
    if args.json:
        print(json.dumps(report, indent=2))
    return EXIT_OK


def _realtime_sets(factor: float | None) -> list[str]:
    """--realtime [FACTOR] as scenario overrides."""
    return [] if factor is None else ["sim.realtime=true", f"sim.real_time_factor={factor!r}"]


REALTIME_HELP = ("real-time mode: pace simulated time to the wall clock at FACTOR (default 1), no lockstep barrier "
                 "(the agents act on what has arrived; a control later than its step is a deadline miss, handled "
                 "by degraded.thrust); not bit-reproducible (sim.realtime, sim.real_time_factor)")


def _run_id(text: str) -> str:
    from sff.bus.keys import check_run_id

    try:
        return check_run_id(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _follower_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a follower id (an integer >= 1), found {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a follower id >= 1, found {value}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found {value}")
    return value


def _port(text: str) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise argparse.ArgumentTypeError(f"expected a port in 1-65535, found {text!r}")
    return int(text)


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, found {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, found {value}")
    return value


ZENOH_CONFIG_HELP = ("a Zenoh JSON5 config file (TLS, authentication, access control, ...), merged under the "
                     "settings sff owns (mode, lease); its endpoints are added to the command line's")
RUN_KEY_HELP = ("the run key (64 hex digits; `sff certs` writes one as run.key): every message and query of the "
                "run is signed with it and unsigned ones are refused; the same file for the plant and every agent "
                "(default: $SFF_RUN_KEY, which sff run sets for its processes; neither: unsigned)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sff", description="Distributed spacecraft formation flying simulator.")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scenario on this machine (plant + one process per follower)")
    run.add_argument("scenario", nargs="?", default="paper", help="scenario file or shipped preset (default: paper)")
    run.add_argument("--out", type=Path, help="run directory (default runs/<scenario>-<timestamp>)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a scenario key by its dotted path, e.g. sim.duration_s=30 (repeatable)")
    run.add_argument("--listen", help="the plant's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (default: a free port)")
    run.add_argument("--fault", action="append", default=[], metavar="FAULT",
                     help="schedule a fault: kill:ID@T, freeze:ID@T1-T2, restart:ID@T, kill_plant@T (repeatable)")
    run.add_argument("--followers-per-process", type=_positive_int, metavar="K",
                     help="followers hosted by one agent process (default 1; processes.followers_per_process)")
    run.add_argument("--quiet", action="store_true", help="no progress bar; only the result (the faults as one count line)")
    run.add_argument("--label", metavar="TEXT",
                     help="how the figures' titles and sff compare name this run (default: the scenario, its law and "
                          "the keys that differ from the preset; the scenario's label key)")
    run.add_argument("--no-figures", action="store_true",
                     help="do not draw the figures at the end (sff plot DIR draws them later)")
    run.add_argument("--realtime", type=_positive, nargs="?", const=1.0, metavar="FACTOR", help=REALTIME_HELP)
    run.add_argument("--zenoh-config", type=Path, metavar="FILE", help=ZENOH_CONFIG_HELP + "; for sff run it must not "
                     "list endpoints (the launcher chooses them) and goes to every process")
    run.set_defaults(func=cmd_run)

    plot = sub.add_parser("plot", help="redraw the figures of a run directory")
    plot.add_argument("run_dir", help="a run directory (recovers an interrupted plant's journal first)")
    plot.set_defaults(func=cmd_plot)

    compare = sub.add_parser("compare", help="plot the position errors of several runs together (cf. the paper's Fig. 2)")
    compare.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directories, one column each")
    compare.add_argument("--out", help="PNG of |e_i1| to write, the paper-style figures beside it "
                         "(default: <last run>/figures/compare.png)")
    compare.set_defaults(func=cmd_compare)

    export = sub.add_parser("export", help="a run's ephemerides as CCSDS OEM 2.0 (EME2000, UTC) or its relative "
                            "states as CSV (leader frame and RTN)")
    export.add_argument("run_dir", metavar="RUN", help="a run directory (an interrupted run: the steps it completed)")
    export.add_argument("--format", required=True, choices=("oem", "csv"),
                        help="oem: one segment per spacecraft, km and km/s in EME2000; csv: one row per step and "
                             "follower, m and m/s")
    export.add_argument("--out", metavar="FILE", help="the file to write (default RUN/ephemeris.oem or RUN/relative.csv)")
    export.set_defaults(func=cmd_export)

    sweep = sub.add_parser("sweep", help="run a scenario over a grid of overrides (in parallel)")
    sweep.add_argument("scenario", help="a scenario (then give --grid) or a sweep definition (e.g. delay-margin)")
    sweep.add_argument("--grid", action="append", default=[], metavar="KEY=v1,v2,...", help="one axis (repeatable)")
    sweep.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="fixed override for every run")
    sweep.add_argument("--out", help="sweep directory, new or empty (default runs/sweep-<scenario>, or -2, -3, ... "
                                     "if that holds one)")
    sweep.add_argument("--resume", action="store_true",
                       help="complete the sweep in --out (default runs/sweep-<scenario>): points whose run there is "
                            "of the same resolved scenario and finished are kept, the others run again")
    sweep.add_argument("--jobs", type=int, default=None, help="runs at once (default: number of cores)")
    sweep.add_argument("--samples", type=_positive_int, default=None,
                       help="Monte Carlo: runs of every grid point with the --random keys drawn anew")
    sweep.add_argument("--random", action="append", default=[], metavar="KEY=DIST:ARGS",
                       help="Monte Carlo: a drawn key (repeatable): uniform:LO,HI normal:MEAN,SD lognormal:MU,SIGMA "
                            "choice:A,B,... int:LO,HI")
    sweep.add_argument("--seed", type=int, default=None, help="Monte Carlo: the draws' seed (default 1)")
    sweep.add_argument("--scheduler", metavar="tls://HOST:8786",
                       help="run the points on this Dask cluster (sff cluster scheduler|worker; pip install "
                            "'sff[cluster]'), the run directories brought back to --out")
    sweep.add_argument("--certs", type=Path, metavar="DIR",
                       help="--scheduler tls://...: the directory `sff certs` wrote (the client's certificate in "
                            "DIR/dask)")
    sweep.add_argument("--insecure", action="store_true",
                       help="accept a plain tcp:// --scheduler, which authenticates no one: anyone who reaches it "
                            "runs code on the workers")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--cold", action="store_true",
                       help="start every point's processes anew (default: forked from a process that has imported "
                            "everything once: the same results, without seconds of start-up per point)")
    sweep.add_argument("--no-figures", action="store_true",
                       help="no figures for each run (the sweep's heat maps are drawn all the same)")
    sweep.set_defaults(func=cmd_sweep)

    plant = sub.add_parser("plant", help="the plant process alone (for several machines)")
    plant.add_argument("scenario", help="scenario file or shipped preset; the agents fetch it from the plant")
    plant.add_argument("--run-id", required=True, type=_run_id,
                       help="names the run on the bus (sff/<run-id>/...); every agent gives the same")
    plant.add_argument("--listen", help=f"endpoint the agents connect to (default {DEFAULT_PLANT_LISTEN}, or the "
                       "--zenoh-config file's listen endpoints)")
    plant.add_argument("--connect", action="append", default=[], help="an endpoint to connect to, e.g. a router "
                       "(repeatable)")
    plant.add_argument("--out", help="run directory (default runs/<scenario>-<run-id>)")
    plant.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a scenario key by its dotted path (repeatable)")
    plant.add_argument("--bare", action="store_true", help="messaging only, no physics (benchmark)")
    plant.add_argument("--realtime", type=_positive, nargs="?", const=1.0, metavar="FACTOR", help=REALTIME_HELP)
    plant.add_argument("--zenoh-config", type=Path, metavar="FILE", help=ZENOH_CONFIG_HELP)
    plant.add_argument("--run-key-file", type=Path, metavar="FILE", help=RUN_KEY_HELP)
    plant.set_defaults(func=cmd_plant)

    agent = sub.add_parser("agent", help="the agent process of one or more followers (for several machines)")
    agent.add_argument("--id", required=True, type=_follower_id, action="append",
                       help="a follower this process runs (repeat to host several in one process)")
    agent.add_argument("--run-id", required=True, type=_run_id, help="the run to join (the plant's --run-id)")
    agent.add_argument("--connect", action="append", default=[],
                       help="the plant's endpoint, and those of the neighbours' agent processes (repeatable); "
                            "with --mode client the plant's (or a router's) only; may come from --zenoh-config")
    agent.add_argument("--listen", action="append", default=None,
                       help="endpoint neighbours connect to (default tcp/127.0.0.1:0; none in client mode)")
    agent.add_argument("--mode", choices=("peer", "client"), default=None,
                       help="peer (links of its own to the neighbours it --connects to or that connect to its "
                            "--listen) or client of the plant or a router, which then routes for it (required for "
                            "bus.topology = star); default: the --zenoh-config file's mode, else peer when it has "
                            "--listen, else client: the plant's address is enough")
    agent.add_argument("--lease-s", type=_positive, default=10.0,
                       help="Zenoh transport lease in s: a link silent this long is closed (default 10; the run's "
                            "bus.lease_s)")
    agent.add_argument("--startup-timeout-s", type=_positive, default=60.0,
                       help="how long to wait for the plant and the neighbours at start-up (default 60)")
    agent.add_argument("--bare", action="store_true", help="messaging only, no control law (benchmark)")
    agent.add_argument("--zenoh-config", type=Path, metavar="FILE", help=ZENOH_CONFIG_HELP)
    agent.add_argument("--run-key-file", type=Path, metavar="FILE", help=RUN_KEY_HELP)
    agent.set_defaults(func=cmd_agent)

    router = sub.add_parser("router", help="a Zenoh router for deployments across machines")
    router.add_argument("--listen", action="append", default=[],
                        help="an endpoint to listen on (repeatable; may come from --zenoh-config)")
    router.add_argument("--connect", action="append", default=[], help="another router's endpoint (repeatable)")
    router.add_argument("--zenoh-config", type=Path, metavar="FILE", help=ZENOH_CONFIG_HELP)
    router.set_defaults(func=cmd_router)

    watch = sub.add_parser("watch", help="live status of the runs on a bus (liveliness, step rate, errors, misses)")
    watch.add_argument("--connect", action="append", default=[],
                       help="a plant's or a router's endpoint (repeatable; may come from --zenoh-config)")
    watch.add_argument("--run-id", type=_run_id, help="watch this run only (default: every run on the bus)")
    watch.add_argument("--interval-s", type=_positive, default=1.0, help="refresh interval in s (default 1)")
    watch.add_argument("--once", action="store_true",
                       help="print one status after --interval-s and exit (0 if a run was seen, else 1)")
    watch.add_argument("--connect-timeout-s", type=_positive, default=10.0,
                       help="how long to try to reach the endpoint (default 10)")
    watch.add_argument("--zenoh-config", type=Path, metavar="FILE", help=ZENOH_CONFIG_HELP)
    watch.add_argument("--run-key-file", type=Path, metavar="FILE",
                       help="the run's key: every Progress, scenario and live answer is checked against it (without "
                            "it, a keyed run's Progress that carries no signature is not shown, and counted)")
    watch.set_defaults(func=cmd_watch)

    certs = sub.add_parser("certs", help="a CA, a certificate per role and secured Zenoh configs for a deployment")
    certs.add_argument("directory", type=Path, metavar="DIR", help="an empty (or new) directory to write into")
    certs.add_argument("--scenario", default="paper", help="the scenario whose followers get a certificate each "
                       "(default: paper)")
    certs.add_argument("--plant-endpoint", default="tls/127.0.0.1:7447", metavar="tls/HOST:PORT",
                       help="where the plant listens and the agents connect (default tls/127.0.0.1:7447); HOST goes "
                            "into the plant's certificate")
    certs.add_argument("--router-endpoint", metavar="tls/HOST:PORT",
                       help="where router.json5 listens; when given, the agents connect to the router instead of "
                            "the plant (default: router.json5 listens on tls/127.0.0.1:7448, the agents connect to "
                            "the plant)")
    certs.add_argument("--followers-per-process", type=_positive_int, metavar="K",
                       help="followers one agent process flies, grouped as `sff run --followers-per-process K` groups "
                            "them: one agent-I.json5 per process, I its first follower (default: the scenario's "
                            "processes.followers_per_process)")
    certs.set_defaults(func=cmd_certs)

    cluster = sub.add_parser("cluster", help="Dask's scheduler or worker for sff sweep --scheduler, mutual TLS "
                             "required (certificates of sff certs DIR)")
    roles = cluster.add_subparsers(dest="role", required=True, help="scheduler (one machine) or worker (each machine)")
    scheduler = roles.add_parser("scheduler", help="the scheduler: listens on tls://HOST:PORT")
    scheduler.add_argument("--certs", type=Path, required=True, metavar="DIR",
                           help="the directory sff certs wrote (DIR/dask: ca.pem, scheduler.pem, scheduler.key)")
    scheduler.add_argument("--host", default="127.0.0.1",
                           help="the address to listen on, which workers and clients connect to (default 127.0.0.1)")
    scheduler.add_argument("--port", type=_port, default=8786, help="the port (default 8786)")
    scheduler.set_defaults(func=cmd_cluster)
    worker = roles.add_parser("worker", help="a worker that runs sweep points (SWARM resources)")
    worker.add_argument("scheduler", metavar="tls://HOST:PORT", help="the scheduler's address")
    worker.add_argument("--certs", type=Path, required=True, metavar="DIR",
                        help="the directory sff certs wrote (DIR/dask: ca.pem, worker.pem, worker.key)")
    worker.add_argument("--host", help="the address this worker listens on (default: Dask's choice, the interface "
                                       "towards the scheduler)")
    worker.add_argument("--swarms", type=_positive_int, default=1, metavar="K",
                        help="runs at once, the worker's SWARM resources (default 1; one per few cores)")
    worker.add_argument("--name", help="the worker's name in the sweep's worker column (default: its address)")
    worker.add_argument("--local-directory", type=Path, metavar="DIR",
                        help="where the points' runs are written before they go back (default: Dask's)")
    worker.set_defaults(func=cmd_cluster)

    bench = sub.add_parser("bench", help="the benchmark suite: the messaging floor, and rings of 3 to 100 followers")
    bench.add_argument("--steps", type=_positive_int, default=3000, help="steps of each paper/floor run (default 3000)")
    bench.add_argument("--repeats", type=_positive_int, default=None,
                       help="alternated paper/floor pairs (default 5); with --perturbed, alternated pairs (default 3)")
    bench.add_argument("--ring-repeats", type=_positive_int, default=3, help="repeats of each ring size (default 3)")
    bench.add_argument("--sizes", help="ring sizes to measure, a subset of 3,10,30,100,1000 (default 3,10,30,100; "
                       "1000: ten processes of 100 followers against N = 100 in ten of 10)")
    bench.add_argument("--per-process", type=_positive_int, default=10,
                       help="followers per process for the extra N = 100 run (default 10)")
    bench.add_argument("--floor", type=Path, default=None,
                       help="the minimal protocol to compare with (default ../shared/bench/floor.py)")
    bench.add_argument("--out", type=Path, default=None, help="report directory (default runs/bench-<time>)")
    bench.add_argument("--realtime-factors", default="1,2,4,8,16,32,64", metavar="F1,F2,...",
                       help="real-time factors to try, rising, for the sustained factor (default 1,2,4,8,16,32,64; "
                            "empty: skip)")
    bench.add_argument("--json", action="store_true", help="also print the report as JSON")
    bench.add_argument("--delay", action="store_true",
                       help="only the two-phase step: paper-delay against paper (and paper-delay forced to three "
                            "phases), alternated rounds of --steps steps, --repeats of them; the ratio of steps/s")
    bench.add_argument("--peers", action="store_true",
                       help="only sff against floor.py and the HELICS peer (../shared/bench/helics/helics_step.py): "
                            "N = 3 and a ring of 10, alternated rounds, --repeats of them (default 5)")
    bench.add_argument("--helics-python", type=Path, default=None, metavar="PYTHON",
                       help="--peers: an interpreter that imports helics (default $SFF_HELICS_PYTHON, else this one)")
    bench.add_argument("--trust", action="store_true",
                       help="instead of speed: whether this machine gives the clean lockstep result under stress "
                            "(load, a second run, a stopped agent, a loaded start-up, a flood of forged puts)")
    bench.add_argument("--trials", type=_positive_int, default=10, help="--trust: trials of each case (default 10)")
    bench.add_argument("--flood-s", type=float, default=300.0,
                       help="--trust: seconds of the flood case, each with and without the flood (default 300; 0 skips)")
    bench.add_argument("--startup", action="store_true",
                       help="instead of speed: cold `sff run paper` runs (caches warm): the time from the command "
                            "to step 0 and from the last step to exit, medians of --repeats (default 5)")
    bench.add_argument("--soak", action="store_true",
                       help="instead of speed: one long paced run, the RSS of each of its processes sampled, and "
                            "their growth per 100,000 steps (target: at most 1 MB)")
    bench.add_argument("--soak-s", type=float, default=3600.0, help="--soak: wall seconds of the run (default 3600)")
    bench.add_argument("--soak-factor", type=float, default=1.0,
                       help="--soak: real-time factor (default 1: an hour of flight in an hour)")
    bench.add_argument("--soak-sample-s", type=float, default=60.0, help="--soak: seconds between samples (default 60)")
    bench.add_argument("--soak-scenario", default="paper", help="--soak: the scenario (default paper)")
    bench.add_argument("--sparse", action="store_true",
                       help="instead of the rings: random_sparse of degree 4 at --sizes 300 (K = 30; default) and/or "
                            "1000 (K = 100), its s_i in Batches and one by one, against the ring of the same size, "
                            "alternated --ring-repeats times")
    bench.add_argument("--perturbed", action="store_true",
                       help="one orbit at control_period_s = 0.1 with J2 and drag against the two-body plant")
    bench.add_argument("--orbits", type=float, default=1.0, help="--perturbed: orbits of each run (default 1)")
    bench.add_argument("--campaign", action="store_true",
                       help="a Monte Carlo of --samples (default 20) 10 s paper runs at --jobs 1, warm (forked from a "
                            "zygote) against cold, alternated --repeats (default 2) times, and warm on a two-worker "
                            "Dask cluster on loopback (mutual TLS): wall time against the points' stepping, the "
                            "overhead per point, and warm digests = cold")
    bench.add_argument("--no-cluster", action="store_true", help="--campaign: the local sweeps only")
    bench.add_argument("--cluster", action="store_true",
                       help="a Monte Carlo of paper runs on a local Dask cluster of two workers (sff cluster, TLS) "
                            "against --jobs 2")
    bench.add_argument("--netns", action="store_true",
                       help="--cluster: the scheduler and the client on one network namespace, a worker on each of "
                            "two others (three machines; needs root and `ip netns`)")
    bench.add_argument("--samples", type=_positive_int, default=None,
                       help="--cluster: runs of 10 s (default 40); --campaign: (default 20)")
    bench.set_defaults(func=cmd_bench)
    return parser


@functools.cache
def parser() -> argparse.ArgumentParser:
    """The command line's parser, built once per process (10-17 ms): a campaign's zygote builds it
    before it forks, so a point's launcher, plant and agents parse at once."""
    return build_parser()


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    command_line = parser()
    args, unknown = command_line.parse_known_args(argv)
    if unknown:  # argparse would name them under the top-level usage: show the subcommand's own
        subcommands = next(a for a in command_line._actions if isinstance(a, argparse._SubParsersAction))
        subcommands.choices[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    # (a list left at its default is the parser's own object: each parse gets a copy of its own)
    return argparse.Namespace(**{k: list(v) if isinstance(v, list) else v for k, v in vars(args).items()})


def main(argv: list[str] | None = None, inputs: PlantInputs | None = None) -> int:
    """``sff ARGV``; ``inputs``: an ``sff plant``'s scenario, already read (``plant_inputs``)."""
    args = parse(argv)
    try:
        return cmd_plant(args, inputs) if inputs is not None and args.func is cmd_plant else args.func(args)
    except KeyboardInterrupt:  # before a command's own handling of it (importing, reading): a line, not a traceback
        print(f"sff {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


class ReaderMayLeave:
    """Standard output or error whose reader may leave before we are done (`sff run ... | head -1`):
    what we still print there goes nowhere, and the command goes on - its other stream, its figures,
    its exit code (a command that prints for as long as it runs, `sff watch`, stops at ``cut``)."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.cut = False

    def write(self, text: str) -> int:
        if not self.cut:
            try:
                return self.stream.write(text)
            except BrokenPipeError:
                self._cut()
        return len(text)

    def flush(self) -> None:
        if not self.cut:
            try:
                self.stream.flush()
            except BrokenPipeError:
                self._cut()

    def _cut(self) -> None:
        self.cut = True
        devnull = os.open(os.devnull, os.O_WRONLY)  # what the stream still buffers goes there at exit, silently
        os.dup2(devnull, self.stream.fileno())
        os.close(devnull)

    def __getattr__(self, name: str):
        return getattr(self.stream, name)


def command() -> None:
    """The ``sff`` command, and ``python -m sff.scenarios.cli`` (how sff run starts its processes).

    Its work done, the process leaves without the interpreter's last collection over every object
    it still holds (``gc.freeze``), which is time after the run's results were written: measured on
    2 cores, the exit of a process holding the launcher's imports and a scenario took 0.07-0.16 s
    with it and 0.02-0.03 s without; one holding the plant's loaded numeric core 0.45 s and 0.04 s.
    A reader of its output that left makes a command that did its work end with 141, as SIGPIPE would;
    any other code stands."""
    streams = []
    for name in ("stdout", "stderr"):
        if getattr(sys, name) is not None:  # (None: the descriptor was closed; print then writes nothing)
            streams.append(ReaderMayLeave(getattr(sys, name)))
            setattr(sys, name, streams[-1])
    code = main()
    for stream in streams:
        stream.flush()
    finish(EXIT_BROKEN_PIPE if code == EXIT_OK and any(stream.cut for stream in streams) else code)


def finish(code: int) -> None:
    """Leave with ``code``, skipping the last collection (``command``)."""
    gc.freeze()
    sys.exit(code)


if __name__ == "__main__":
    command()
