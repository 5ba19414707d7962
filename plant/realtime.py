"""What the plant measures in real-time mode (``sim.realtime``): per follower, the control
latency (wall time from the plant's State(k) to the follower's Control(k)), the deadline misses
(no Control(k) before step k + 1 was due) and the late controls (a Control for a step already
integrated); and how late the plant itself began its steps.

Memory does not grow with the run: latencies go into a fixed log-spaced histogram (quantiles
are read off it, to within a bin of 1.86 %), misses into counts per span of simulated time (1 s,
or longer for runs over MISS_BUCKETS seconds).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

LATENCY_BINS_S = np.geomspace(1e-6, 100.0, 1001)  # edges; a bin spans 1.86 %
_EDGES = LATENCY_BINS_S.tolist()
MISS_BUCKETS = 1000  # misses are counted in at most this many spans of simulated time


class DeadlineLog:
    def __init__(self, n_followers: int, dt_s: float, steps: int, factor: float) -> None:
        self.dt_s, self.steps, self.factor = dt_s, steps, factor
        self._counts = [[0] * (len(_EDGES) + 1) for _ in range(n_followers)]
        self._max = [0.0] * n_followers
        self.misses = np.zeros(n_followers, dtype=np.int64)
        self.late = np.zeros(n_followers, dtype=np.int64)
        duration_s = steps * dt_s
        self.bucket_s = max(1.0, float(math.ceil(duration_s / MISS_BUCKETS)))
        self.misses_per_bucket = np.zeros((n_followers, max(1, math.ceil(duration_s / self.bucket_s))), dtype=np.int64)
        self.max_start_lag_s = 0.0
        self.lagging_steps = 0  # steps the plant began more than half a step late

    def control(self, i: int, latency_s: float) -> None:
        """Once per control message, under the plant's lock: plain Python, no numpy."""
        self._counts[i][bisect.bisect_left(_EDGES, latency_s)] += 1
        if latency_s > self._max[i]:
            self._max[i] = latency_s

    def miss(self, i: int, step: int) -> None:
        self.misses[i] += 1
        buckets = self.misses_per_bucket
        buckets[i, min(int(step * self.dt_s / self.bucket_s), buckets.shape[1] - 1)] += 1

    def started(self, lag_s: float) -> None:
        if lag_s > self.max_start_lag_s:
            self.max_start_lag_s = lag_s
        if lag_s > 0.5 * self.dt_s / self.factor:
            self.lagging_steps += 1

    @property
    def histogram(self) -> np.ndarray:
        """[follower, bin] counts (bin 0 below 1 us, the last above 100 s)."""
        return np.array(self._counts, dtype=np.int64)

    def quantile_s(self, i: int, q: float) -> float | None:
        counts = np.asarray(self._counts[i])
        total = counts.sum()
        if total == 0:
            return None
        n = int(np.searchsorted(np.cumsum(counts), q * total))
        n = min(max(n, 1), len(LATENCY_BINS_S) - 1)
        return float(math.sqrt(LATENCY_BINS_S[n - 1] * LATENCY_BINS_S[n]))  # the bin's geometric centre

    def summary(self, ids: list[int], steps_done: int) -> dict:
        followers = {}
        for i, fid in enumerate(ids):
            followers[str(fid)] = {
                "deadline_misses": int(self.misses[i]),
                "miss_fraction": float(self.misses[i] / steps_done) if steps_done else 0.0,
                "late_controls": int(self.late[i]),
                "latency_median_s": self.quantile_s(i, 0.5),
                "latency_p99_s": self.quantile_s(i, 0.99),
                "latency_max_s": self._max[i] if any(self._counts[i]) else None,
            }
        total = int(self.misses.sum())
        return {
            "factor": self.factor,
            "reproducible": False,
            "note": "real-time mode: no lockstep barrier, results depend on timing and are not bit-reproducible",
            "deadline_s": self.dt_s / self.factor,
            "deadline_misses": total,
            "miss_fraction": total / (steps_done * len(ids)) if steps_done and ids else 0.0,
            "max_start_lag_s": self.max_start_lag_s,
            "lagging_steps": self.lagging_steps,
            "followers": followers,
            "miss_bucket_s": self.bucket_s,
            "misses_per_bucket": self.misses_per_bucket.tolist(),
            "latency_histogram": {"edges_s": [float(e) for e in LATENCY_BINS_S[::10]],
                                  "counts": [self._coarse(i) for i in range(len(ids))]},
        }

    def _coarse(self, i: int) -> list[int]:
        """The histogram in bins ten times wider (101 edges -> 100 bins; under- and overflow dropped)."""
        inner = np.asarray(self._counts[i][1:-1])
        return [int(c) for c in inner.reshape(-1, 10).sum(axis=1)]
