"""``sff bench``: the benchmark suite (not part of the tests).

1. **The messaging floor**: the paper preset against ``floor.py 3`` (a minimal Python + Zenoh
   implementation of the same three-phase step, kept outside the project in
   ``shared/bench/floor.py``), alternated in one session so both see the same machine load.
2. **Scale**: rings of N = 3, 10, 30, 100 followers, one process per follower, in full mode
   (physics, law, network emulation, recording), bare mode (the same processes, keys, message
   types, sizes and validation; no physics, no law, no recording) and the ring floor
   (``scenarios.bench.ringfloor``: the step's messages alone on the same ring and transport settings),
   alternated; and N = 100 with 10 followers per process. For each: time per step, peak RSS of
   all the run's processes together, threads and sockets per agent process, and the wall time
   from launch to step 0. The floor's own N30/N10 and N100/N10 say what the machine allows.
   ``--sparse``: random_sparse of degree 4 at N = 300 (K = 30) and 1,000 (K = 100), its s_i in
   Batches and one put per s_i, against the ring of the same N and K (issue 27).
3. **The two-phase step** (``--delay``): the paper-delay preset (every link delayed by about 1 s,
   so its step can be two-phase: docs/PROTOCOL.md) against the paper preset (three phases: its
   links have no delay), alternated, each pair's ratio of steps/s; and, where the scenario key
   exists, paper-delay forced to three phases (``sim.phases = "three"``) in the same pairs, the
   speed of the same run before the two-phase step, and paper-delay with each s_i put in its own
   step (``bus.batch_sliding = false``: no held Slidings), the two-phase step before them.
4. **Real time**: the paper preset in real-time mode (``sim.realtime``) at rising factors, each
   for about ``REALTIME_WALL_S`` of wall time (at least 1,000 steps): deadline misses, control
   latency (median, p99) and the plant's start lag; the highest factor with at most 0.1 % of the
   controls late is the sustained factor.

Every figure is a median over repeats; steps/s is the plant's own count over its stepping loop
(start-up and shutdown excluded). A warm-up run first fills numba's on-disk cache. The report
goes to the terminal as tables, to JSON (for history) and to a plot of time per step against N.
"""

from __future__ import annotations

import json
import os
import random
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from sff.scenarios.launch.children import python_command
from sff.scenarios.launch.launcher import ephemeral_port_range, run_scenario

_RANDOM = random.SystemRandom()

RING_STEPS = {3: 3000, 10: 2000, 30: 600, 100: 200}
REALTIME_FACTORS = (1, 2, 4, 8, 16, 32, 64)
REALTIME_WALL_S = 10.0
SUSTAINED_MISS_FRACTION = 1e-3
FLOOR_LINE = re.compile(r"floor N=(\d+): (\d+) steps in ([0-9.]+) s")
RING_MODES = ("full", "bare", "floor")


def default_floor() -> Path | None:
    """shared/bench/floor.py beside the checkout (or beside the working directory)."""
    for base in (Path(__file__).resolve().parents[2], Path.cwd()):
        candidate = base.parent / "shared" / "bench" / "floor.py"
        if candidate.is_file():
            return candidate
    return None


def free_port_block(count: int, within: tuple[int, int] | None = None) -> int:
    """A base port with ``count`` consecutive free ports after it (floor.py and the ring floor
    listen on port + i), below the kernel's ephemeral range: a port in that range can be taken as
    the source port of one of the connections the first processes open before a later one binds it
    (seen at N = 100: "Address already in use"). See ``launcher.free_listen_port``. ``within``: the
    (first, last) ports a tool accepts (the HELICS peer's)."""
    low, _ = ephemeral_port_range()
    first, last = within or (10000, low - 1)
    for _ in range(50):
        base = _RANDOM.randrange(first, max(first + 1, last - count))
        probes = []
        try:
            for port in range(base, base + count + 1):
                p = socket.socket()
                probes.append(p)
                p.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for p in probes:
                p.close()
    raise RuntimeError(f"no block of {count + 1} free ports below {low}")


def run_floor(floor: Path, n: int, steps: int) -> float:
    """steps/s of floor.py N STEPS PORT."""
    port = free_port_block(n + 1)
    out = subprocess.run([sys.executable, str(floor), str(n), str(steps), str(port)], capture_output=True, text=True,
                         timeout=600)
    m = FLOOR_LINE.search(out.stdout)
    if out.returncode != 0 or not m:
        raise RuntimeError(f"floor.py failed: {out.stdout}{out.stderr}")
    return int(m[2]) / float(m[3])


def run_ring_floor(n: int, steps: int) -> dict:
    """The ring floor (``scenarios.bench.ringfloor``) at N, with the Zenoh runtimes sff's processes get
    and, where ``sff run`` would pin a ring of N (processes.pin_cpus = "auto"), the same CPUs."""
    from sff.scenarios.launch.children import child_environment
    from sff.scenarios.launch.launcher import RunsHere, placement

    port = free_port_block(n + 1)
    runs = RunsHere()
    runs.enter()
    try:
        cpus = placement("auto", n, n, runs)
        pinning = [",".join(map(str, cpus))] if cpus else []
        out = subprocess.run(python_command("sff.scenarios.bench.ringfloor", str(n), str(steps), str(port), *pinning),
                             capture_output=True, text=True, timeout=900, env=child_environment(),
                             cwd=Path(__file__).resolve().parents[2])
    finally:
        runs.leave()
    m = FLOOR_LINE.search(out.stdout)
    if out.returncode != 0 or not m:
        raise RuntimeError(f"the ring floor failed at N = {n}: {out.stdout}{out.stderr}")
    elapsed_s = float(m[3])
    return {"steps_per_s": int(m[2]) / elapsed_s, "time_per_step_ms": 1e3 * elapsed_s / int(m[2]), "pinned": bool(cpus)}


def sockets_of(pid: int) -> int:
    """The sockets a process holds (listening and connected)."""
    count = 0
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            count += os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:")
        except OSError:
            pass
    return count


def process_status(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM (kB) and Threads of a process, from /proc (OSError once it is gone)."""
    fields = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM", "Threads"):
                fields[key] = int(value.split()[0])
    return fields


class ProcessSampler:
    """Samples the run's processes (processes.json) from /proc while it runs: the peak of the
    summed RSS, each process's own peak (VmHWM), its threads and its sockets."""

    def __init__(self, run_dir: Path, interval_s: float = 0.25) -> None:
        self.run_dir = run_dir
        self.interval_s = interval_s
        self.peak_rss_total_b = 0
        self.peak_pss_total_b = 0
        self.hwm_b: dict[int, int] = {}
        self.threads: dict[str, int] = {}
        self.sockets: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> ProcessSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    @staticmethod
    def _pss_kb(pid: int) -> int:
        """Proportional set size: shared pages (the libraries every process maps) counted once."""
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
        return 0

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                table = json.loads((self.run_dir / "processes.json").read_text())
            except (OSError, ValueError):
                continue
            total = pss = 0
            for role, pid in table.get("processes", {}).items():
                try:
                    status = process_status(pid)
                    sockets = sockets_of(pid)
                    pss += self._pss_kb(pid) * 1024
                except (OSError, ValueError):
                    continue
                total += status.get("VmRSS", 0) * 1024
                self.hwm_b[pid] = max(self.hwm_b.get(pid, 0), status.get("VmHWM", 0) * 1024)
                self.threads[role] = max(self.threads.get(role, 0), status.get("Threads", 0))
                self.sockets[role] = max(self.sockets.get(role, 0), sockets)
            self.peak_rss_total_b = max(self.peak_rss_total_b, total)
            self.peak_pss_total_b = max(self.peak_pss_total_b, pss)

    def figures(self) -> dict:
        agents = [r for r in self.threads if r.startswith("agent")]
        return {
            "peak_rss_total_mb": self.peak_rss_total_b / 2**20,
            "peak_pss_total_mb": self.peak_pss_total_b / 2**20,
            "sum_of_process_peaks_mb": sum(self.hwm_b.values()) / 2**20,
            "max_threads_per_agent": max((self.threads[r] for r in agents), default=0),
            "max_sockets_per_agent": max((self.sockets[r] for r in agents), default=0),
            "plant_threads": self.threads.get("plant", 0),
            "plant_sockets": self.sockets.get("plant", 0),
        }


def one_run(scenario: str, overrides: list[str], workdir: Path, tag: str, bare: bool = False) -> dict:
    out = workdir / tag
    launched = time.time()
    with ProcessSampler(out) as sampler:
        result = run_scenario(scenario, overrides, out=out, bare=bare, show_progress=False, figures=False)
    if result.exit_code != 0:
        raise RuntimeError(f"{scenario} {overrides} ({'bare' if bare else 'full'}) failed: {result.message}")
    s = result.summary
    step0 = s.get("step0_wall_time")
    return {"steps_per_s": s["steps"] / s["stepping_time_s"], "time_per_step_ms": 1e3 * s["stepping_time_s"] / s["steps"],
            "launch_to_step0_s": (step0 - launched) if step0 else None, **sampler.figures()}


def _median(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(values) if values else None


def measure_floor(floor: Path, steps: int, repeats: int, workdir: Path, log) -> dict:
    """The paper preset against floor.py 3 and, where a Python with helics is found
    (``bench.peers.helics_python``), the HELICS peer at N = 3, alternated rounds."""
    from sff.scenarios.bench.peers import alternated_rounds, default_helics_step, helics_python, run_helics

    overrides = [f"sim.duration_s={steps * 0.01!r}"]
    one_run("paper", overrides, workdir, "paper-warmup")
    script = default_helics_step()
    python = helics_python() if script is not None else None
    runs = iter(range(repeats))
    cases = {"floor.py 3": lambda: run_floor(floor, 3, steps),
             "sff paper": lambda: one_run("paper", overrides, workdir, f"paper-{next(runs)}")["steps_per_s"]}
    if python is not None:
        cases["helics 3"] = lambda: run_helics(python, script, 3, steps, "complete")
    rates = alternated_rounds(cases, repeats, log)
    full, bare, helics = rates["sff paper"], rates["floor.py 3"], rates.get("helics 3", [])
    result = {"steps": steps, "repeats": repeats, "paper_steps_per_s": full, "floor_steps_per_s": bare,
              "paper_median": statistics.median(full), "floor_median": statistics.median(bare),
              "ratio": statistics.median(full) / statistics.median(bare)}
    if helics:
        result.update(helics_steps_per_s=helics, helics_median=statistics.median(helics),
                      ratio_to_helics=statistics.median(full) / statistics.median(helics))
    return result


def measure_ring(n: int, k: int, repeats: int, workdir: Path, log, modes=RING_MODES) -> dict:
    steps = RING_STEPS[n]
    overrides = [f"formation.followers={n}", f"sim.duration_s={steps * 0.01!r}", f"processes.followers_per_process={k}",
                 "sim.startup_timeout_s=300"]
    rows: dict[str, list[dict]] = {m: [] for m in modes}
    for r in range(repeats):
        for mode in modes if r % 2 == 0 else modes[::-1]:
            if mode == "floor":
                row = run_ring_floor(n, steps)
                rows[mode].append(row)
                log(f"  ring N={n:3d}      floor run {r + 1}/{repeats}: {row['time_per_step_ms']:7.2f} ms/step")
                continue
            row = one_run("ring30", overrides, workdir, f"ring{n}-k{k}-{mode}-{r}", bare=(mode == "bare"))
            rows[mode].append(row)
            log(f"  ring N={n:3d} K={k:2d} {mode:4s} run {r + 1}/{repeats}: {row['time_per_step_ms']:7.2f} ms/step, "
                f"step 0 after {row['launch_to_step0_s']:.1f} s, RSS {row['sum_of_process_peaks_mb']:.0f} MB")
    result = {"n": n, "k": k, "steps": steps, "repeats": repeats, "runs": rows}
    for mode, mode_rows in rows.items():
        result[mode] = {key: _median(mode_rows, key) for key in mode_rows[0]}
    return result


THOUSAND = {"n": 1000, "k": 100, "steps": 100}  # issue 19: ten processes of 100 followers
HUNDRED = {"n": 100, "k": 10, "steps": 200}  # what N = 1,000 is measured against
THOUSAND_TARGETS = {"step0_s": 120.0, "ratio": 12.0, "peak_rss_mb": 6 * 1024.0}


DELAY_CASES = (("paper", "paper", []), ("paper-delay", "paper-delay", []),
               ("paper-delay-three", "paper-delay", ["sim.phases=three"]),
               ("paper-delay-unheld", "paper-delay", ["bus.batch_sliding=false"]))
DELAY_RATIO_TARGET = 1.2  # issue 27: paper-delay / paper steps per second, in the same minutes


def measure_delay(steps: int, repeats: int, workdir: Path, log, cases=DELAY_CASES) -> dict:
    """The paper-delay preset against the paper preset (and paper-delay forced to three phases),
    the cases alternated in rotating order so that every case sees the same minutes of machine
    load; each round's ratios to that round's paper run, and their medians."""
    overrides = [f"sim.duration_s={steps * 0.01!r}"]
    one_run("paper-delay", overrides, workdir, "delay-warmup")  # numba's cache, the page cache
    rows: dict[str, list[float]] = {name: [] for name, _, _ in cases}
    phases: dict[str, int | None] = {}
    held: dict[str, int] = {}
    for r in range(repeats):
        order = list(cases[r % len(cases):]) + list(cases[:r % len(cases)])
        for name, scenario, extra in order:
            out = workdir / f"{name}-{r}"
            result = run_scenario(scenario, overrides + extra, out=out, show_progress=False, figures=False)
            if result.exit_code != 0:
                raise RuntimeError(f"{scenario} {extra} failed: {result.message}")
            s = result.summary
            rows[name].append(s["steps"] / s["stepping_time_s"])
            phases[name] = s.get("phases")  # absent before the two-phase step existed
            held[name] = s.get("sliding_hold_steps", 1)  # ... and before held Slidings
            log(f"  {name:18s} round {r + 1}/{repeats}: {rows[name][-1]:7.0f} steps/s (phases {phases[name]}, "
                f"s_i held for {held[name]})")
    ratios = {name: [x / p for x, p in zip(values, rows["paper"])] for name, values in rows.items() if name != "paper"}
    result = {"steps": steps, "repeats": repeats, "steps_per_s": rows, "phases": phases, "sliding_hold_steps": held,
              "median_steps_per_s": {name: statistics.median(v) for name, v in rows.items()},
              "ratios_to_paper": ratios, "median_ratio_to_paper": {n: statistics.median(v) for n, v in ratios.items()}}
    if "paper-delay-three" in rows:  # the same run in one sitting, three phases against two
        speedups = [a / b for a, b in zip(rows["paper-delay"], rows["paper-delay-three"])]
        result["two_over_three"] = speedups
        result["median_two_over_three"] = statistics.median(speedups)
    if "paper-delay-unheld" in rows:  # held Slidings against each s_i in its own put
        speedups = [a / b for a, b in zip(rows["paper-delay"], rows["paper-delay-unheld"])]
        result["held_over_unheld"] = speedups
        result["median_held_over_unheld"] = statistics.median(speedups)
    ratio = result["median_ratio_to_paper"]["paper-delay"]
    result["target"] = {"measured": ratio, "target": DELAY_RATIO_TARGET, "met": ratio >= DELAY_RATIO_TARGET}
    return result


def measure_thousand(repeats: int, workdir: Path, log) -> dict:
    """N = 1,000 followers in ten processes of 100 against N = 100 in ten of 10, alternated: step 0,
    time per step (and their ratio) and the peak of all processes' RSS."""
    rows: dict[str, list[dict]] = {"1000": [], "100": []}
    for r in range(repeats):
        for size in (THOUSAND, HUNDRED) if r % 2 == 0 else (HUNDRED, THOUSAND):
            n, k, steps = size["n"], size["k"], size["steps"]
            overrides = [f"formation.followers={n}", f"sim.duration_s={steps * 0.01!r}",
                         f"processes.followers_per_process={k}", "sim.startup_timeout_s=300"]
            row = one_run("ring30", overrides, workdir, f"ring{n}-k{k}-{r}")
            rows[str(n)].append(row)
            log(f"  ring N={n:4d} K={k:3d} run {r + 1}/{repeats}: {row['time_per_step_ms']:7.2f} ms/step, step 0 after "
                f"{row['launch_to_step0_s']:.1f} s, RSS {row['peak_rss_total_mb']:.0f} MB at once "
                f"({row['sum_of_process_peaks_mb']:.0f} MB summing each process's peak)")
    result = {"repeats": repeats, "sizes": [THOUSAND, HUNDRED], "runs": rows,
              **{n: {key: _median(runs, key) for key in runs[0]} for n, runs in rows.items()}}
    big = result["1000"]
    result["ratio"] = big["time_per_step_ms"] / result["100"]["time_per_step_ms"]
    figures = {"step0_s": big["launch_to_step0_s"], "ratio": result["ratio"], "peak_rss_mb": big["sum_of_process_peaks_mb"]}
    result["targets"] = {name: {"measured": figures[name], "target": limit, "met": figures[name] <= limit}
                         for name, limit in THOUSAND_TARGETS.items()}
    return result


SPARSE = {300: 30, 1000: 100}  # N -> followers per process of the random_sparse case (issue 27)
SPARSE_STEPS = 200
SPARSE_CASES = {  # what each run of the case sets beyond N and K
    "sparse": ["formation.kind=random_sparse", "formation.degree=4"],
    "sparse-unbatched": ["formation.kind=random_sparse", "formation.degree=4", "bus.batch_sliding=false"],
    "ring": [],
}


def measure_sparse(n: int, repeats: int, workdir: Path, log) -> dict:
    """random_sparse of degree 4 at N followers, K = SPARSE[N] per process, with its s_i in Batches
    (bus.batch_sliding, the default) and one put per s_i, against the ring of the same N and K,
    alternated: time per step of each, and each sparse one over the ring's."""
    k = SPARSE[n]
    base = [f"formation.followers={n}", f"sim.duration_s={SPARSE_STEPS * 0.01!r}",
            f"processes.followers_per_process={k}", "sim.startup_timeout_s=300"]
    rows: dict[str, list[dict]] = {case: [] for case in SPARSE_CASES}
    for r in range(repeats):
        for case in SPARSE_CASES if r % 2 == 0 else list(SPARSE_CASES)[::-1]:
            row = one_run("ring100", base + SPARSE_CASES[case], workdir, f"{case}{n}-k{k}-{r}")
            rows[case].append(row)
            log(f"  N={n:4d} K={k:3d} {case:16s} run {r + 1}/{repeats}: {row['time_per_step_ms']:7.2f} ms/step")
    result = {"n": n, "k": k, "steps": SPARSE_STEPS, "repeats": repeats, "runs": rows,
              **{case: _median(case_rows, "time_per_step_ms") for case, case_rows in rows.items()}}
    result["ratios_to_ring"] = {case: result[case] / result["ring"] for case in ("sparse", "sparse-unbatched")}
    return result


def run_sparse_bench(sizes: list[int], repeats: int = 3, out: Path | None = None) -> dict:
    """``sff bench --sparse``: the random_sparse case at each N of ``sizes`` (300 and 1,000)."""
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    report: dict = {"machine": {"cores": os.cpu_count(), "python": sys.version.split()[0]}, "sparse": []}
    with tempfile.TemporaryDirectory(prefix="sff-bench-") as tmp:
        one_run("ring100", ["formation.followers=30", "sim.duration_s=0.1"], Path(tmp), "warmup")  # numba's cache
        for n in sizes:
            log(f"random_sparse of degree 4 against the ring, N = {n}, K = {SPARSE[n]} (alternated):")
            report["sparse"].append(measure_sparse(n, repeats, Path(tmp), log))
    out = out or Path("runs") / f"sparse-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"\n{'N':>5} {'K':>4} {'sparse ms':>10} {'unbatched ms':>13} {'ring ms':>8} {'sparse/ring':>12} "
          f"{'unbatched/ring':>15}")
    for m in report["sparse"]:
        ratios = m["ratios_to_ring"]
        print(f"{m['n']:5d} {m['k']:4d} {m['sparse']:10.1f} {m['sparse-unbatched']:13.1f} {m['ring']:8.1f} "
              f"{ratios['sparse']:12.2f} {ratios['sparse-unbatched']:15.2f}")
    print(f"report: {out}")
    return report


def measure_realtime(factors, workdir: Path, log) -> dict:
    """The paper preset in real-time mode at each factor, rising, until one misses more than
    0.1 % of its deadlines (and the next one up, to show the edge)."""
    rows, sustained, failed = [], None, 0
    for factor in factors:
        duration_s = max(10.0, REALTIME_WALL_S * factor)
        out = workdir / f"realtime-{factor}"
        result = run_scenario("paper", ["sim.realtime=true", f"sim.real_time_factor={float(factor)!r}",
                                        f"sim.duration_s={duration_s!r}"], out=out, show_progress=False, figures=False)
        rt = (result.summary or {}).get("realtime")
        if result.exit_code != 0 or not rt:
            raise RuntimeError(f"real-time run at factor {factor} failed: {result.message}")
        p99 = max(f["latency_p99_s"] or 0.0 for f in rt["followers"].values())
        median = max(f["latency_median_s"] or 0.0 for f in rt["followers"].values())
        row = {"factor": factor, "steps": result.summary["steps"], "deadline_ms": 1e3 * rt["deadline_s"],
               "deadline_misses": rt["deadline_misses"], "miss_fraction": rt["miss_fraction"],
               "latency_median_ms": 1e3 * median, "latency_p99_ms": 1e3 * p99,
               "max_start_lag_ms": 1e3 * rt["max_start_lag_s"], "lagging_steps": rt["lagging_steps"],
               "achieved_factor": result.summary["sim_time_s"] / result.summary["stepping_time_s"]}
        rows.append(row)
        log(f"  real time x{factor:<3}: {row['deadline_misses']:5d} misses ({100 * row['miss_fraction']:.3f} %), "
            f"latency median {row['latency_median_ms']:.2f} ms, p99 {row['latency_p99_ms']:.2f} ms "
            f"(deadline {row['deadline_ms']:.3g} ms), plant lag max {row['max_start_lag_ms']:.1f} ms")
        if row["miss_fraction"] <= SUSTAINED_MISS_FRACTION:
            sustained = factor
        else:
            failed += 1
            if failed >= 2:
                break
    return {"rows": rows, "sustained_factor": sustained, "criterion": f"miss fraction <= {SUSTAINED_MISS_FRACTION:g}"}


def _has_phases_key() -> bool:
    from sff.scenarios.spec.schema import Sim

    return "phases" in Sim.model_fields


def print_tables(report: dict) -> None:
    f = report.get("floor")
    if f:
        print(f"\nmessaging floor (medians of {f['repeats']} alternated pairs, {f['steps']} steps):")
        print(f"  sff run paper {f['paper_median']:7.0f} steps/s   floor.py 3 {f['floor_median']:7.0f} steps/s   "
              f"ratio {f['ratio']:.2f}")
        if "helics_median" in f:
            print(f"  HELICS peer 3 {f['helics_median']:7.0f} steps/s   sff / HELICS {f['ratio_to_helics']:.2f}")
    if report.get("rings"):
        print(f"\n{'N':>4} {'K':>3} {'mode':5} {'steps/s':>8} {'ms/step':>8} {'step0 s':>8} {'RSS MB':>8} "
              f"{'threads':>8} {'sockets':>8}")
    for ring in report.get("rings", []):
        for mode in RING_MODES:
            m = ring.get(mode)
            if m and mode == "floor":  # messages only: no RSS, threads or step 0 of sff's to show
                share = m["time_per_step_ms"] / ring["full"]["time_per_step_ms"] if "full" in ring else float("nan")
                print(f"{ring['n']:4d} {ring['k']:3d} {mode:5} {m['steps_per_s']:8.1f} {m['time_per_step_ms']:8.2f}   "
                      f"the ring floor; sff full runs at {share:.2f} of its rate")
            elif m:
                print(f"{ring['n']:4d} {ring['k']:3d} {mode:5} {m['steps_per_s']:8.1f} {m['time_per_step_ms']:8.2f} "
                      f"{m['launch_to_step0_s']:8.1f} {m['sum_of_process_peaks_mb']:8.0f} "
                      f"{m['max_threads_per_agent']:8.0f} {m['max_sockets_per_agent']:8.0f}")
    big = report.get("thousand")
    if big:
        print(f"\nN = 1,000, K = 100 against N = 100, K = 10 (medians of {big['repeats']}):")
        for n in ("1000", "100"):
            m = big[n]
            print(f"  N = {n:>4}: {m['time_per_step_ms']:7.1f} ms/step, step 0 after {m['launch_to_step0_s']:5.1f} s, "
                  f"peak RSS {m['peak_rss_total_mb']:6.0f} MB at once, {m['sum_of_process_peaks_mb']:6.0f} MB summing "
                  f"each process's peak")
        for name, t in big["targets"].items():
            print(f"  {name}: {t['measured']:.4g} (target at most {t['target']:g}): {'met' if t['met'] else 'NOT met'}")
    d = report.get("delay")
    if d:
        print(f"\nthe two-phase step (medians of {d['repeats']} alternated rounds, {d['steps']} steps):")
        for name, median in d["median_steps_per_s"].items():
            ratio = d["median_ratio_to_paper"].get(name)
            print(f"  {name:18s} {median:7.0f} steps/s  phases {d['phases'].get(name)}, "
                  f"s_i held for {d.get('sliding_hold_steps', {}).get(name, 1)}"
                  + (f"  ratio to paper {ratio:.2f}" if ratio is not None else ""))
        if "median_two_over_three" in d:
            print(f"  paper-delay two phases / three phases: {d['median_two_over_three']:.2f}")
        if "median_held_over_unheld" in d:
            print(f"  paper-delay s_i held / each in its step: {d['median_held_over_unheld']:.2f}")
        t = d["target"]
        print(f"  paper-delay / paper {t['measured']:.2f} (target at least {t['target']:g}): "
              f"{'met' if t['met'] else 'NOT met'}")
    rt = report.get("realtime")
    if rt:
        print(f"\nreal time (paper preset, dt 0.01 s): sustained factor {rt['sustained_factor']} ({rt['criterion']})")
        print(f"{'factor':>7} {'steps':>7} {'deadline ms':>12} {'misses':>7} {'miss %':>7} {'median ms':>10} "
              f"{'p99 ms':>7} {'lag ms':>7}")
        for row in rt["rows"]:
            print(f"{row['factor']:7g} {row['steps']:7d} {row['deadline_ms']:12.3g} {row['deadline_misses']:7d} "
                  f"{100 * row['miss_fraction']:7.3f} {row['latency_median_ms']:10.2f} {row['latency_p99_ms']:7.2f} "
                  f"{row['max_start_lag_ms']:7.1f}")
    for n, ratios in scale_ratios(report).items():
        floor = f"; the ring floor's: {ratios['floor']:.2f}" if "floor" in ratios else ""
        print(f"time per step at N={n} / N=10 (K=1): sff full {ratios['full']:.2f}{floor}")


def scale_ratios(report: dict) -> dict[int, dict[str, float]]:
    """Time per step at N = 30 and 100 over that at N = 10 (K = 1), for sff full and the ring floor."""
    by_n = {r["n"]: r for r in report.get("rings", []) if r["k"] == 1 and "full" in r}
    ratios: dict[int, dict[str, float]] = {}
    for n in (30, 100):
        if n in by_n and 10 in by_n:
            ratios[n] = {mode: by_n[n][mode]["time_per_step_ms"] / by_n[10][mode]["time_per_step_ms"]
                         for mode in ("full", "floor") if mode in by_n[n] and mode in by_n[10]}
    return ratios


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for k, marker in ((1, "o"), (10, "s")):
        for mode, style in (("full", "-"), ("bare", "--"), ("floor", "-.")):
            rows = sorted((r for r in report.get("rings", []) if r["k"] == k and mode in r), key=lambda r: r["n"])
            if rows:
                ax.loglog([r["n"] for r in rows], [r[mode]["time_per_step_ms"] for r in rows], style, marker=marker,
                          label="the ring floor (messages only)" if mode == "floor" else
                          f"{mode}, {k} follower{'s' if k > 1 else ''} per process")
    rows = [r for r in report.get("rings", []) if r["k"] == 1 and "full" in r]
    if rows:
        n0 = min(rows, key=lambda r: r["n"])
        ns = [r["n"] for r in rows]
        ax.loglog(ns, [n0["full"]["time_per_step_ms"] * n / n0["n"] for n in ns], ":", color="grey", label="linear in N")
    ax.set_xlabel("followers N (ring graph)")
    ax.set_ylabel("time per step (ms)")
    ax.set_title("sff bench: lockstep step time against formation size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_bench(steps: int = 3000, repeats: int = 5, ring_repeats: int = 3, sizes: list[int] | None = None,
              floor: Path | None = None, out: Path | None = None, per_process: int = 10,
              realtime_factors=REALTIME_FACTORS, delay_only: bool = False) -> dict:
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    sizes = sizes or list(RING_STEPS)
    floor = floor or default_floor()
    report: dict = {"machine": {"cores": os.cpu_count(), "python": sys.version.split()[0]}, "rings": []}
    with tempfile.TemporaryDirectory(prefix="sff-bench-") as tmp:
        workdir = Path(tmp)
        if delay_only:
            log("paper-delay against paper (alternated rounds):")
            cases = DELAY_CASES if _has_phases_key() else DELAY_CASES[:2]
            report["delay"] = measure_delay(steps, repeats, workdir, log, cases)
        elif floor is not None:
            log(f"paper preset against {floor} (alternated pairs):")
            report["floor"] = measure_floor(floor, steps, repeats, workdir, log)
        else:
            log("floor.py not found (give --floor PATH): the messaging-floor comparison is skipped")
        for n in ([] if delay_only else sizes):
            if n in RING_STEPS:  # one process per follower
                report["rings"].append(measure_ring(n, 1, ring_repeats, workdir, log))
        if 100 in sizes and per_process > 1 and not delay_only:
            report["rings"].append(measure_ring(100, per_process, ring_repeats, workdir, log, modes=("full",)))
        if THOUSAND["n"] in sizes and not delay_only:
            log("N = 1,000 in ten processes of 100 against N = 100 in ten of 10 (alternated):")
            report["thousand"] = measure_thousand(ring_repeats, workdir, log)
        if realtime_factors and not delay_only:
            log("paper preset in real time, rising factors:")
            report["realtime"] = measure_realtime(realtime_factors, workdir, log)
    out = out or Path("runs") / f"bench-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    report["scale_ratios"] = scale_ratios(report)
    (out / "bench.json").write_text(json.dumps(report, indent=2))
    if report["rings"]:
        plot(report, out / "time_per_step.png")
    print_tables(report)
    print(f"\nreport: {out / 'bench.json'}" + (f"; plot: {out / 'time_per_step.png'}" if report["rings"] else ""))
    return report
