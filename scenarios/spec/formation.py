"""Formations instead of hand-written lists: the ``[formation]`` table of a scenario.

    [formation]
    kind = "ring"                        # "ring", "complete" or "random_sparse"
    followers = 30
    degree = 4                           # random_sparse: every follower has at least this many neighbours
    a_ij = 1.1                           # weight of every edge
    rho_m = 200.0                        # projected circular orbits of this radius, phases spread evenly
    phase_offset_deg = 0.0
    mass_kg = 1.0
    position_offset_m = [8.0, 12.0]      # initial state = desired(0) + offsets, magnitudes drawn per axis
    velocity_offset_m_s = [0.02, 0.05]   #   from these ranges, with random signs
    seed = 1

The loader expands it, before validation, into ``[[follower]]`` blocks (ids 1..N) and
``graph.edges``; the resolved scenario.toml lists them all and no longer holds the table.
The draws use numpy's PCG64 seeded by ``seed``, so a formation is the same on every machine.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from sff.scenarios.spec.schema import EARTH_MU_M3_S2, NonNegativeFloat, PositiveFloat, Section

Range = Annotated[list[NonNegativeFloat], Field(min_length=2, max_length=2)]
# A follower subscribes to each neighbour's s_j and (graph topology) holds a link to it: a swarm of
# processes takes at most this many directed links in all (complete up to N = 100, degree 20 at N = 1,000).
MAX_LINKS = 10_000


class Formation(Section):
    kind: Literal["ring", "complete", "random_sparse"]
    followers: Annotated[int, Field(ge=1, le=1000)]
    degree: Annotated[int, Field(ge=2)] | None = None
    a_ij: PositiveFloat = 1.1
    rho_m: NonNegativeFloat = 100.0
    phase_offset_deg: Annotated[float, Field(allow_inf_nan=False)] = 0.0
    mass_kg: PositiveFloat = 1.0
    position_offset_m: Range = [8.0, 12.0]
    velocity_offset_m_s: Range = [0.02, 0.05]
    seed: Annotated[int, Field(ge=0)] = 1

    @model_validator(mode="after")
    def _consistent(self) -> Formation:
        for name in ("position_offset_m", "velocity_offset_m_s"):
            low, high = getattr(self, name)
            if high < low:
                raise ValueError(f"{name} = [{low}, {high}]: expected [low, high] with low <= high")
        if self.kind == "random_sparse":
            if self.degree is None:
                raise ValueError("a random_sparse formation needs `degree`")
            if self.degree >= self.followers:
                raise ValueError(f"degree ({self.degree}) must be below the number of followers ({self.followers})")
        elif self.degree is not None:
            raise ValueError(f"degree belongs to random_sparse formations, not {self.kind}")
        if self.kind == "ring" and self.followers < 3:
            raise ValueError(f"a ring needs at least 3 followers; found {self.followers}")
        degree = {"ring": 2, "complete": self.followers - 1}.get(self.kind, self.degree)
        if self.followers * degree > MAX_LINKS:
            raise ValueError(f"{self.followers} followers of degree {degree} make {self.followers * degree:,} links; a "
                             f"swarm of processes takes at most {MAX_LINKS:,} (each follower subscribes to and links "
                             f"with every neighbour): fewer followers, or a lower degree")
        return self


def adjacency(formation: Formation) -> np.ndarray:
    """The symmetric weighted adjacency of the formation's graph (always connected)."""
    n, a = formation.followers, np.zeros((formation.followers, formation.followers))
    if formation.kind == "complete":
        a[:] = 1.0
        np.fill_diagonal(a, 0.0)
        return a * formation.a_ij
    if n >= 3:
        for i in range(n):  # the ring; random_sparse adds chords to it, so it stays connected
            a[i, (i + 1) % n] = a[(i + 1) % n, i] = 1.0
    elif n == 2:
        a[0, 1] = a[1, 0] = 1.0
    if formation.kind == "random_sparse":
        # In a random order each follower takes the chords it still needs, at once, among the
        # followers not yet linked to it that still have room: one vectorised pass per follower.
        rng = np.random.Generator(np.random.PCG64([formation.seed, 7]))
        wanted = formation.degree
        degree = a.sum(axis=1)
        for _ in range(4):  # a later pass gives the followers left short another chance
            for i in rng.permutation(np.flatnonzero(degree < wanted)):
                need = int(wanted - degree[i])
                free = np.flatnonzero((a[i] == 0.0) & (degree < wanted))
                free = free[free != i]
                if need <= 0 or len(free) == 0:
                    continue
                chosen = rng.choice(free, size=min(need, len(free)), replace=False)
                a[i, chosen] = a[chosen, i] = 1.0
                degree[i] += len(chosen)
                degree[chosen] += 1
    return a * formation.a_ij


def followers(formation: Formation, orbit: dict) -> list[dict]:
    """[[follower]] tables: ids 1..N on projected circular orbits, phases spread evenly, initial
    states at the desired state plus bounded random offsets."""
    from sff.plant.desired import DesiredMotion, mean_motion_rad_s

    mu = float(orbit.get("mu_m3_s2", EARTH_MU_M3_S2)) if isinstance(orbit, dict) else EARTH_MU_M3_S2
    radius = float(orbit.get("radius_m", 6728e3)) if isinstance(orbit, dict) else 6728e3
    n_rad_s = mean_motion_rad_s(mu, radius)
    rng = np.random.Generator(np.random.PCG64([formation.seed, 11]))
    out = []
    for i in range(formation.followers):
        phase = formation.phase_offset_deg + 360.0 * i / formation.followers
        desired = {"kind": "pco", "rho_m": formation.rho_m, "phase_deg": round(phase, 9)}
        x0 = DesiredMotion.from_spec(desired).motion(0.0, n_rad_s)[:6]
        offsets = [rng.uniform(*formation.position_offset_m) for _ in range(3)]
        offsets += [rng.uniform(*formation.velocity_offset_m_s) for _ in range(3)]
        signs = rng.choice([-1.0, 1.0], size=6)
        state = [float(x + s * d) for x, s, d in zip(x0, signs, offsets)]
        out.append({"id": i + 1, "mass_kg": formation.mass_kg, "initial_state": state, "desired": desired})
    return out


def expand(data: dict, formation: Formation) -> None:
    """Replace data["formation"] by the [[follower]] list and the graph's edges it describes."""
    data.pop("formation")
    data["follower"] = followers(formation, data.get("orbit", {}))
    graph = data.get("graph") if isinstance(data.get("graph"), dict) else {}
    a = adjacency(formation)
    edges = [[int(i) + 1, int(j) + 1, float(a[i, j])] for i, j in zip(*np.nonzero(np.triu(a)))]
    data["graph"] = {**graph, "edges": edges}
