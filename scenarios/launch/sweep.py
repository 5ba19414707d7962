"""``sff sweep``: run a scenario over a grid of overrides and map where the formation converges.

    sff sweep paper-delay --grid network.delay_scale=0,1,2,4 --grid network.default.loss={kind="bernoulli",p=0.5}
    sff sweep delay-margin          (a shipped sweep definition: scenarios/spec/sweeps/delay-margin.toml)

Every grid point is a full swarm (its own launcher, plant, agents and ports), run in parallel up
to ``--jobs`` (default: the number of cores). The sweep writes ``sweep.csv`` (one row per point:
the grid values, status, convergence, the worst final |e_i1| and settle time) and heat maps of
the worst final error and settle time over the first two grid keys (one panel per value of
any further keys).

A row is only ever a run of its point: a ``--out`` that holds anything is refused before any run
starts, unless ``--resume`` says to complete it - then a point whose run directory holds a
finished run of exactly the point's resolved scenario is kept (``reused`` in the table), and
every other point runs again (an earlier run directory that does not match is moved aside, never
overwritten).
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sff.bus.process import EXIT_INTERRUPTED, exit_code_of_signal
from sff.scenarios.launch.children import child_environment, python_command
from sff.scenarios.launch.montecarlo import MAX_SAMPLES, MonteCarlo, parse_random, split_values
from sff.scenarios.launch.zygote import ForkedProcess, Zygote
from sff.scenarios.report.sweep_figures import STATISTICS, error_bands, heat_maps, point_label, statistics
from sff.scenarios.spec.loader import ScenarioError, dump_scenario, load_scenario, parse_override


@dataclass(frozen=True)
class GridAxis:
    key: str
    values: tuple[str, ...]  # the raw texts, each a TOML value (or, for a level axis, the levels' names)
    # A level axis (a sweep definition's [levels.KEY]): each value names a list of KEY=VALUE overrides
    levels: dict[str, tuple[str, ...]] | None = None

    def overrides(self, value: str) -> list[str]:
        return list(self.levels[value]) if self.levels is not None else [f"{self.key}={value}"]


def parse_grid(text: str) -> GridAxis:
    """KEY=v1,v2,... ; commas inside brackets or braces do not split (TOML arrays, tables)."""
    if "=" not in text:
        raise ScenarioError(f"--grid {text!r}: expected KEY=v1,v2,...")
    key, _, raw = text.partition("=")
    values = split_values(raw)
    if not key.strip() or not all(values):
        raise ScenarioError(f"--grid {text!r}: expected KEY=v1,v2,... with no empty value")
    for v in values:
        parse_override(f"{key.strip()}={v}")
    return GridAxis(key.strip(), tuple(values))


def toml_value(value) -> str:
    """A TOML value as inline text (for --set)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ScenarioError(f"sweep: cannot use {value!r} as a value")


def read_sweep_file(ref: str) -> tuple[str, list, list[str], MonteCarlo | None]:
    """A sweep definition: scenario, set (list of KEY=VALUE), [grid] KEY = [values] and [levels.NAME]
    tables (each key a level's name, its value the list of KEY=VALUE overrides it stands for: an
    axis NAME whose values are the levels, in their order), and for a Monte Carlo ``samples``,
    ``seed`` and a [random] table (KEY = "DIST:ARGS"). Returns the scenario, the axes, the --set
    texts and the Monte Carlo (or None). ``ref`` is a path or a shipped sweep's name."""
    import tomllib
    from importlib import resources

    path = Path(ref)
    if not path.is_file():
        path = Path(str(resources.files("sff.scenarios.spec.sweeps") / f"{str(ref).removesuffix('.toml')}.toml"))
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise ScenarioError(f"{path}: cannot read the sweep ({error})") from None
    unknown = set(data) - {"scenario", "set", "grid", "levels", "samples", "seed", "random"}
    if unknown or not isinstance(data.get("scenario"), str) or not isinstance(data.get("grid", {}), dict) \
            or not (data.get("grid") or data.get("levels") or data.get("random")):
        raise ScenarioError(f"{path}: a sweep has `scenario`, optional `set`, a [grid] table and/or [levels.NAME] "
                            f"tables; found {sorted(data)}")
    grid = []
    for name, levels in data.get("levels", {}).items():
        if not isinstance(levels, dict) or not levels or not all(
                isinstance(v, list) and all(isinstance(x, str) for x in v) for v in levels.values()):
            raise ScenarioError(f"{path}: levels.{name}: expected level = [\"KEY=VALUE\", ...] entries, found "
                                f"{levels!r}")
        for level, overrides in levels.items():
            for text in overrides:
                try:
                    parse_override(text)
                except ScenarioError as error:
                    raise ScenarioError(f"{path}: levels.{name}.{level}: {error}") from None
        grid.append(GridAxis(name, tuple(levels), {k: tuple(v) for k, v in levels.items()}))
    for key, values in data.get("grid", {}).items():
        if not isinstance(values, list) or not values:
            raise ScenarioError(f"{path}: grid.{key}: expected a non-empty list of values, found {values!r}")
        grid.append(GridAxis(key, tuple(toml_value(v) for v in values)))
    sets = data.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(x, str) for x in sets):
        raise ScenarioError(f"{path}: set: expected a list of KEY=VALUE strings")
    monte_carlo = None
    if "random" in data or "samples" in data:
        random, samples, seed = data.get("random", {}), data.get("samples"), data.get("seed", 1)
        if not isinstance(random, dict) or not all(isinstance(v, str) for v in random.values()) \
                or not isinstance(samples, int) or isinstance(samples, bool) \
                or not isinstance(seed, int) or isinstance(seed, bool):
            raise ScenarioError(f"{path}: a Monte Carlo has samples (an integer >= 1), seed (>= 0) and a [random] "
                                f"table of KEY = \"DIST:ARGS\"; found samples = {samples!r}, seed = {seed!r}")
        try:
            keys = tuple(parse_random(f"{k}={v}") for k, v in random.items())
        except ScenarioError as error:
            raise ScenarioError(f"{path}: random.{error}".replace("--random ", "")) from None
        try:
            monte_carlo = MonteCarlo(samples, seed, keys)
        except ScenarioError as error:  # samples or seed out of bounds
            raise ScenarioError(f"{path}: {str(error).removeprefix('--')}") from None
    return data["scenario"], grid, sets, monte_carlo


def is_sweep_file(ref: str) -> bool:
    """A file with a top-level ``scenario`` and a [grid] (or [levels]) table, or a shipped sweep's name."""
    import tomllib
    from importlib import resources

    path = Path(ref)
    if path.is_file():
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
            return False
        return "scenario" in data and any(isinstance(data.get(t), dict) for t in ("grid", "levels", "random"))
    return (resources.files("sff.scenarios.spec.sweeps") / f"{str(ref).removesuffix('.toml')}.toml").is_file()


def sweep_definitions() -> list[str]:
    """The names of the sweep definitions shipped inside the package (``sff sweep NAME``)."""
    from importlib import resources

    return sorted(p.name[:-5] for p in resources.files("sff.scenarios.spec.sweeps").iterdir() if p.name.endswith(".toml"))


def _summary(run_dir: Path) -> dict:
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {}
    return summary if isinstance(summary, dict) else {}


def _comparable(text: str) -> dict | None:
    """A resolved scenario as data, without what changes how a run is placed but not its result."""
    import tomllib

    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError):
        return None
    data.get("processes", {}).pop("pin_cpus", None)
    return data


def _finished_run_of(run_dir: Path, scenario_text: str) -> bool:
    """Whether run_dir holds a run of exactly this resolved scenario that came to an end
    (completed, degraded or failed; not interrupted, not still without a summary)."""
    try:
        held = (run_dir / "scenario.toml").read_text()
    except OSError:
        return False
    status = _summary(run_dir).get("status")
    return status in ("completed", "degraded", "failed") and _comparable(held) == _comparable(scenario_text)


def _set_aside(run_dir: Path) -> None:
    n = 1
    while (aside := run_dir.with_name(f"{run_dir.name}.replaced-{n}")).exists():
        n += 1
    run_dir.rename(aside)


def default_sweep_dir(scenario: str, resume: bool = False) -> Path:
    """runs/sweep-<scenario> (with --resume that one; otherwise the first of -2, -3, ... that is free)."""
    base = Path("runs") / f"sweep-{Path(scenario).stem}"
    if resume:
        return base
    path, n = base, 1
    while path.exists() and any(path.iterdir()):
        n += 1
        path = Path(f"{base}-{n}")
    return path


def point_row(point: dict[str, str], run_dir: Path, code: int, reused: bool = False,
              wall_time_s: float | None = None) -> dict:
    """A point's row of sweep.csv; ``wall_time_s``: its ``sff run`` from start to exit (start-up,
    stepping - ``stepping_time_s`` - and the end)."""
    row = dict(point)
    summary = _summary(run_dir)
    followers = summary.get("followers", [])
    errors = [f.get("final_position_error_m") for f in followers]
    settles = [f.get("settle_time_s") for f in followers]
    delta_v = [(f.get("effort") or {}).get("delta_v_m_s") for f in followers]
    safety = summary.get("safety") or {}
    # a run stopped by the sweep's Ctrl-C while it was starting has no summary: it was interrupted, not failed
    stopped = code in (EXIT_INTERRUPTED, -signal.SIGINT)
    row.update(
        status=summary.get("status", "interrupted" if stopped else f"failed (exit {code})"),
        converged=bool(summary.get("converged", False)),
        final_position_error_m=max(errors) if errors and None not in errors else "",
        settle_time_s=max(settles) if settles and None not in settles else "",
        delta_v_m_s=max(delta_v) if delta_v and None not in delta_v else "",  # the worst follower's
        delta_v_total_m_s=sum(delta_v) if delta_v and None not in delta_v else "",
        min_distance_m="" if safety.get("min_distance_m") is None else safety["min_distance_m"],  # the closest pair's
        keep_out_violated=safety.get("violated", ""),  # "" without a keep-out (plant.safety)
        steps_per_s=round(summary.get("steps_per_s", 0.0), 1),
        stepping_time_s=round(summary.get("stepping_time_s", 0.0), 4),
        wall_time_s="" if wall_time_s is None else round(wall_time_s, 4),
        warnings=len(summary.get("warnings") or []),
        run_dir=str(run_dir),
        reused=reused,
    )
    return row


def run_sweep(scenario: str, grid: list, sets: list[str], out: Path, jobs: int | None = None,
              show_progress: bool = True, figures: bool = True, resume: bool = False,
              monte_carlo: MonteCarlo | None = None, scheduler: str | None = None, certs: Path | None = None,
              insecure: bool = False, warm: bool = True) -> tuple[int, Path]:
    """grid: --grid texts (KEY=v1,v2,...) or GridAxis objects; figures: each run draws its own;
    resume: complete the sweep in ``out`` (see the module's docstring) instead of refusing it;
    monte_carlo: random keys, ``samples`` runs of each grid point (scenarios.launch.montecarlo);
    scheduler: a Dask scheduler's address, whose workers run the points (scenarios.launch.cluster): tls://
    with ``certs`` (the directory of ``sff certs``), tcp:// only with ``insecure``; warm: the points' processes
    forked from a zygote that has imported everything (scenarios.launch.zygote), else each started cold."""
    security = None
    if scheduler is not None:
        from sff.scenarios.launch.cluster import cluster_security

        security = cluster_security(scheduler, certs, insecure)
    elif certs is not None or insecure:
        raise ScenarioError("--certs and --insecure are for a cluster sweep (--scheduler)")
    axes = [g if isinstance(g, GridAxis) else parse_grid(g) for g in grid]
    if not axes and monte_carlo is None:
        raise ScenarioError(f"sweep: give at least one --grid KEY=v1,v2,... (or --samples N with --random), or name a "
                            f"sweep definition ({', '.join(sweep_definitions())})")
    runs = math.prod(len(a.values) for a in axes) * (monte_carlo.samples if monte_carlo is not None else 1)
    if runs > MAX_RUNS:
        raise ScenarioError(f"sweep: {runs:,} runs (grid points x --samples); expected at most {MAX_RUNS:,}, each a swarm "
                            f"validated before anything starts")
    points = [dict(zip([a.key for a in axes], combo)) for combo in itertools.product(*[a.values for a in axes])]
    draws = monte_carlo.draws() if monte_carlo is not None else []
    if draws:  # every grid point at every sample: the drawn values are columns
        points = [{**point, "sample": str(n), **draw} for point in points for n, draw in enumerate(draws)]
    jobs = jobs or os.cpu_count() or 1
    # Runs side by side would pin their plants to the same CPU (measured, 2 jobs of the paper
    # example on 2 cores: 294-353 steps/s pinned against 342-391 not); a --set of the user's,
    # which comes later, still decides.
    placement = ["processes.pin_cpus=false"] if jobs > 1 and scheduler is None else []
    by_key = {a.key: a for a in axes}
    overrides = [placement + [o for k, v in point.items() if k in by_key for o in by_key[k].overrides(v)]
                 + [f"{k}={v}" for k, v in point.items() if k not in by_key and k != "sample"] + list(sets)
                 for point in points]
    # Every point must be a valid scenario before anything starts; its resolved text is what a
    # resumed sweep compares with the run it finds.
    resolved = []
    for point, o in zip(points, overrides):
        try:
            resolved.append(dump_scenario(load_scenario(scenario, o)))
        except ScenarioError as error:
            # Named by where its values came from: the grid point (--grid), the draw (--random), --set.
            grid = ", ".join(f"{k}={v}" for k, v in point.items() if k in by_key)
            where = f"--grid point {grid}" if grid else "--set"
            if "sample" in point:
                drawn = ", ".join(f"{k}={v}" for k, v in point.items() if k not in by_key and k != "sample")
                where = f"sample {point['sample']} (--random {drawn})" + (f", {where}" if grid else "")
            raise ScenarioError(str(error).replace("(with --set)", f"(with {where})")) from None
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out {out}: exists and is not a directory")
    if out.exists() and any(out.iterdir()) and not resume:
        raise ScenarioError(f"--out {out}: already holds a sweep (or other files); give --resume to complete it "
                            f"(points whose runs match are kept, the others run again), or another --out")
    out.mkdir(parents=True, exist_ok=True)
    reuse = set()
    if resume:
        for index, text in enumerate(resolved):
            run_dir = out / f"run-{index:03d}"
            if _finished_run_of(run_dir, text):
                reuse.add(index)
            elif run_dir.exists():
                _set_aside(run_dir)

    if scheduler is not None:  # the cluster's SWARM resources decide how many run at once
        from sff.scenarios.launch.cluster import ClusterRunner

        runner = ClusterRunner(scheduler, security, out, resolved, figures)
        jobs = min(len(points), CLUSTER_WAITERS)
    else:
        runner = PointRunner(scenario, out, overrides, figures, warm=warm)
    rows: list[dict] = [{}] * len(points)
    try:
        _run_points(runner, points, reuse, jobs, show_progress, rows)
    finally:
        runner.close()
    table = out / "sweep.csv"
    with table.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    if draws:  # several rows per grid cell: the statistics over the samples, not a heat map
        run_statistics(rows, [a.key for a in axes], out, over="samples")
    else:
        if axes:
            heat_maps(rows, [a.key for a in axes], out)
        if SEED_KEY in by_key and len(by_key[SEED_KEY].values) > 1:
            run_statistics(rows, [a.key for a in axes if a.key != SEED_KEY], out)
    if runner.stopped_by is not None:
        return exit_code_of_signal(runner.stopped_by), table
    failed = sum(1 for r in rows if r["status"] != "completed")
    return (1 if failed else 0), table


MAX_RUNS = MAX_SAMPLES  # grid points x samples: the same bound as the samples alone (montecarlo.MAX_SAMPLES)
SEED_KEY = "sim.seed"


QUANTILES = (0.05, 0.5, 0.95)


def run_statistics(rows: list[dict], keys: list[str], out: Path, over: str = "seeds") -> Path:
    """With a sim.seed axis, or the samples of a Monte Carlo: per point of the other axes, the mean,
    standard deviation, minimum, quantiles (5, 50, 95 %) and maximum over the seeds (samples) of each
    metric (a run that has a final error but never settled counts in ``never_settled``, not in the
    settle time's statistics), as sweep_stats.csv and its figure sweep_stats.png; and each point's
    worst |e_i1| against time over its seeds (samples), median and 5-95 % band, read from the runs'
    results.h5, as sweep_error_bands.png (scenarios.report.sweep_figures)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    table = []
    for point, members in groups.items():
        entry = dict(zip(keys, point), runs=len(members),
                     completed=sum(1 for r in members if r.get("status") == "completed"),
                     never_settled=sum(1 for r in members if r.get("settle_time_s", "") == ""
                                       and r.get("final_position_error_m", "") != ""))
        for metric, _ in STATISTICS:
            values = np.array([float(r[metric]) for r in members if r.get(metric, "") != ""])
            stats = [("mean", np.mean), ("sd", np.std), ("min", np.min)]
            stats += [(f"p{round(100 * q):02d}", lambda v, q=q: np.quantile(v, q)) for q in QUANTILES] + [("max", np.max)]
            for name, fn in stats:
                entry[f"{metric}_{name}"] = float(fn(values)) if len(values) else ""
        table.append(entry)
    path = out / "sweep_stats.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    statistics(table, keys, out / "sweep_stats.png", over)
    bands = [(point_label(keys, point), [Path(r["run_dir"]) / "results.h5" for r in members
                                         if r.get("run_dir") and (Path(r["run_dir"]) / "results.h5").is_file()],
              len(members)) for point, members in groups.items()]
    error_bands(bands, out / "sweep_error_bands.png", over)
    return path


CLUSTER_WAITERS = 256  # points awaited at once on a cluster (each a thread blocked on its Dask future)


def _run_points(runner, points: list[dict], reuse: set[int], jobs: int, show_progress: bool, rows: list[dict]) -> None:
    """Every point through the runner, ``jobs`` at a time, with the progress bar; rows in point order."""
    with stopping_on_signals(runner), ThreadPoolExecutor(max_workers=jobs) as pool, \
            tqdm(total=len(points), unit="run", desc="sweep", disable=not show_progress, file=sys.stderr) as bar:
        futures = {pool.submit(runner.run, i, p, i in reuse): i for i, p in enumerate(points)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for future in done:
                rows[futures[future]] = future.result()
                bar.update(1)
            runner.enforce_stop()


@contextlib.contextmanager
def stopping_on_signals(runner):
    """SIGINT and SIGTERM stop the sweep (``runner.stop``) while it runs (in the main thread only:
    elsewhere, as from a Python caller's thread, they keep their handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, runner.stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


STOP_WAIT_S = 10.0  # after SIGINT or SIGTERM, how long the runs may take to stop (then SIGKILL)


class PointRunner:
    """Runs the sweep's points, each an ``sff run`` in a process group of its own (so that a
    terminal's Ctrl-C reaches only the sweep), and stops them all on SIGINT or SIGTERM: each run
    gets SIGINT (it stops its processes and keeps its completed steps: status interrupted), points
    not started are not started ("not run" in the table), and what still runs after STOP_WAIT_S
    is killed (its processes die with their launcher)."""

    def __init__(self, scenario: str, out: Path, overrides: list[list[str]], figures: bool, warm: bool = True) -> None:
        self.scenario, self.out, self.overrides, self.figures = scenario, out, overrides, figures
        self.running: dict[int, subprocess.Popen | ForkedProcess] = {}
        self.lock = threading.Lock()
        self.stopped_by: int | None = None  # the signal that stops the sweep
        self.stop_deadline = 0.0
        self.warm = warm  # each point's processes forked from a zygote (scenarios.launch.zygote), not started cold
        self.zygote: Zygote | None = None

    def _start(self, index: int, args: list[str], output) -> subprocess.Popen | ForkedProcess:
        """The point's ``sff run``: forked from the sweep's zygote (started at the first point), or
        a cold interpreter when it is off or cannot be had (said once)."""
        if self.warm and self.zygote is None:
            try:
                self.zygote = Zygote()
            except OSError as error:
                print(f"sff sweep: warning: no warm processes ({error}); every point starts cold", file=sys.stderr)
                self.warm = False
        if self.zygote is not None:
            return self.zygote.fork(args, child_environment(), stdout=output, stderr=output)
        return subprocess.Popen(python_command("sff.scenarios.cli", *args), stdout=output, stderr=subprocess.STDOUT,
                                start_new_session=True, env=child_environment())

    def close(self) -> None:
        if self.zygote is not None:
            self.zygote.close()
            self.zygote = None

    def run(self, index: int, point: dict, reused: bool) -> dict:
        run_dir = self.out / f"run-{index:03d}"
        if reused:
            return point_row(point, run_dir, 0, reused=True)
        args = ["run", self.scenario, "--out", str(run_dir), "--quiet"]
        if not self.figures:
            args.append("--no-figures")
        for override in self.overrides[index]:
            args += ["--set", override]
        with tempfile.TemporaryFile() as output:
            with self.lock:
                if self.stopped_by is not None:
                    return point_row(point, run_dir, 0) | {"status": "not run"}
                started = time.perf_counter()
                process = self._start(index, args, output)
                self.running[index] = process
            process.wait()
            wall_time_s = time.perf_counter() - started
            with self.lock:
                del self.running[index]
            output.seek(0)
            (run_dir / "logs").mkdir(parents=True, exist_ok=True)
            (run_dir / "logs" / "launcher.log").write_bytes(output.read())
        return point_row(point, run_dir, process.returncode, wall_time_s=wall_time_s)

    def stop(self, signum: int, frame=None) -> None:
        """SIGINT or SIGTERM: every run stops as on Ctrl-C; nothing more starts."""
        with self.lock:
            if self.stopped_by is None:
                self.stopped_by = signum
                self.stop_deadline = time.monotonic() + STOP_WAIT_S
            for process in self.running.values():
                signal_group(process, signal.SIGINT)

    def enforce_stop(self) -> None:
        """Once the runs have had STOP_WAIT_S to stop, kill those that did not."""
        if self.stopped_by is None or time.monotonic() < self.stop_deadline:
            return
        with self.lock:
            for process in self.running.values():
                signal_group(process, signal.SIGKILL)



def signal_group(process: subprocess.Popen, sig: int) -> None:
    """Send sig to the process group a run was started in (gone already, or - forked - never
    started: nothing to do)."""
    with contextlib.suppress(OSError):
        os.killpg(process.pid, sig)
