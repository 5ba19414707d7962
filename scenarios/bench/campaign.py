"""``sff bench --campaign``: what a Monte Carlo spends besides stepping, warm against cold (issue 27).

The same Monte Carlo (``samples`` paper runs of ``duration_s``, the first follower's mass drawn from
a normal) runs as a local sweep at ``--jobs 1`` with every point's processes forked from the
sweep's zygote (warm, the default; scenarios.launch.zygote) and with each started anew (``--cold``),
alternately ``repeats`` times; and (``cluster``) warm on a two-worker Dask cluster on loopback,
secured as a user's. Per case: the campaign's wall time against the sum of its points' stepping
times (the target: within 1.3 x), the median per-point overhead (a point's wall time from the
start of its ``sff run`` to its exit, less its stepping; target: at most 0.3 s), and whether the
warm and cold points' digests are equal (they must be, point by point).
"""

from __future__ import annotations

import csv
import json
import statistics
import tempfile
import time
from pathlib import Path

from sff.scenarios.launch.montecarlo import MonteCarlo, parse_random
from sff.scenarios.launch.sweep import run_sweep

TARGET_RATIO = 1.3
TARGET_OVERHEAD_S = 0.3


def _campaign(out: Path, samples: int, duration_s: float, warm: bool, scheduler: str | None = None,
              certs: Path | None = None) -> dict:
    monte_carlo = MonteCarlo(samples, 1, (parse_random("follower.1.mass_kg=normal:1.0,0.05"),))
    started = time.perf_counter()
    code, table = run_sweep("paper", [], [f"sim.duration_s={duration_s!r}"], out, jobs=1 if scheduler is None else 2,
                            show_progress=False, figures=False, monte_carlo=monte_carlo, scheduler=scheduler,
                            certs=certs, warm=warm)
    wall_s = time.perf_counter() - started
    if code != 0:
        raise RuntimeError(f"the Monte Carlo in {out} failed (exit {code}): {table}")
    with open(table, newline="") as f:
        rows = list(csv.DictReader(f))
    stepping = [float(r["stepping_time_s"]) for r in rows]
    overhead = [float(r["wall_time_s"]) - float(r["stepping_time_s"]) for r in rows if r["wall_time_s"]]
    digests = [json.loads((Path(r["run_dir"]) / "summary.json").read_text())["digest"] for r in rows]
    return {"wall_s": wall_s, "stepping_sum_s": sum(stepping), "ratio": wall_s / sum(stepping),
            "overhead_median_s": statistics.median(overhead) if overhead else None, "digests": digests}


def run_campaign_bench(samples: int = 20, duration_s: float = 10.0, repeats: int = 2, cluster: bool = False,
                       out: Path | None = None, log=print) -> dict:
    cases: dict[str, list[dict]] = {"warm": [], "cold": []}
    with tempfile.TemporaryDirectory(prefix="sff-bench-campaign-") as tmp:
        work = Path(tmp)
        for n in range(repeats):  # alternated, so that both see the same minutes of a noisy machine
            for case in ("warm", "cold"):
                result = _campaign(work / f"{case}-{n}", samples, duration_s, warm=case == "warm")
                cases[case].append(result)
                log(f"  {case} #{n + 1}: {samples} runs in {result['wall_s']:.1f} s, stepping {result['stepping_sum_s']:.1f} s "
                    f"(x{result['ratio']:.2f}), overhead per point {result['overhead_median_s']:.2f} s (median)")
        if cluster:
            from sff.scenarios.bench.cluster import start_cluster, stop_cluster
            from sff.scenarios.ops.dask_tls import DASK_DIR, DaskTLS, write_dask_tls

            certs = work / "certs"
            write_dask_tls(certs / DASK_DIR)
            address, processes = start_cluster(None, work, certs)
            try:
                from distributed import Client

                with Client(address, security=DaskTLS.of(certs, "client").security(), timeout=60) as client:
                    client.wait_for_workers(2, timeout=60)
                cases["cluster"] = [_campaign(work / "cluster", samples, duration_s, warm=True, scheduler=address,
                                              certs=certs)]
                result = cases["cluster"][0]
                log(f"  cluster (2 workers, warm): {samples} runs in {result['wall_s']:.1f} s, stepping "
                    f"{result['stepping_sum_s']:.1f} s (x{result['ratio']:.2f} of the sum; 2 at a time), overhead per "
                    f"point {result['overhead_median_s']:.2f} s (median)")
            finally:
                stop_cluster(processes)
    same = all(w["digests"] == c["digests"] for w, c in zip(cases["warm"], cases["cold"]))
    summary = {case: {"wall_s": statistics.median(r["wall_s"] for r in runs),
                      "ratio": statistics.median(r["ratio"] for r in runs),
                      "overhead_median_s": statistics.median(r["overhead_median_s"] for r in runs)}
               for case, runs in cases.items()}
    report = {"when": time.strftime("%Y-%m-%d %H:%M:%S"), "samples": samples, "duration_s": duration_s, "jobs": 1,
              "repeats": repeats, "cases": summary, "warm_digests_equal_cold": same,
              "cold_over_warm": summary["cold"]["wall_s"] / summary["warm"]["wall_s"],
              "target_ratio": TARGET_RATIO, "target_overhead_s": TARGET_OVERHEAD_S}
    log(f"warm: x{summary['warm']['ratio']:.2f} of the stepping (target <= {TARGET_RATIO}), overhead "
        f"{summary['warm']['overhead_median_s']:.2f} s per point (target <= {TARGET_OVERHEAD_S}); cold: "
        f"x{summary['cold']['ratio']:.2f}, {summary['cold']['overhead_median_s']:.2f} s; cold / warm "
        f"{report['cold_over_warm']:.2f}; digests warm = cold: {'yes' if same else 'NO'}")
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=2) + "\n")
    return report
