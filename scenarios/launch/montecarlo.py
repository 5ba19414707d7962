"""Monte Carlo sweeps: random scenario keys drawn beside a sweep's grid.

    sff sweep paper --grid controller.law=nftsm-cnn,nftsm --samples 40 --seed 7 \\
        --random network.default.delay.value_s=uniform:0,1.5 --random follower.1.mass_kg=normal:1.0,0.05

``--random KEY=DIST:ARGS`` draws KEY from one of

* ``uniform:LO,HI``    - uniform on [LO, HI);
* ``normal:MEAN,SD``   - Gaussian;
* ``lognormal:MU,SIGMA`` - exp of a Gaussian (MU, SIGMA of the logarithm);
* ``choice:A,B,...``   - one of the TOML values given, each equally likely;
* ``int:LO,HI``        - an integer from LO to HI, both included.

Each of the ``--samples`` N samples is a full swarm at every grid point. The draws come from
one generator seeded by ``--seed``, key after key in the order given, N each, and every grid
point gets the same N samples (common random numbers: two grid points differ by their grid
values alone, so their comparison carries less noise). The same seed gives the same draws.
Every drawn value is a column of sweep.csv; a drawn value the scenario does not allow (a
negative delay from a normal) is refused before anything runs, naming the sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sff.scenarios.spec.loader import ScenarioError, parse_override
from sff.scenarios.spec.schema import MAX_SEED

DISTRIBUTIONS = ("uniform", "normal", "lognormal", "choice", "int")
# Each sample is a full swarm at every grid point, validated before anything runs (about 3 ms
# each) and run for seconds to hours: 10,000 is days of runs on a workstation, and a larger
# --samples spent minutes of CPU validating before a single run started.
MAX_SAMPLES = 10_000


def split_values(raw: str) -> list[str]:
    """Split on commas outside brackets and braces (TOML arrays and tables stay whole)."""
    values, depth, current = [], 0, ""
    for ch in raw:
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth == 0:
            values.append(current.strip())
            current = ""
        else:
            current += ch
    values.append(current.strip())
    return values


@dataclass(frozen=True)
class RandomKey:
    key: str
    distribution: str
    args: tuple[str, ...]  # TOML values (numbers, or choice's values)

    def draw(self, rng: np.random.Generator, n: int) -> list[str]:
        """n values as TOML texts."""
        d, a = self.distribution, self.args
        if d == "choice":
            return [a[int(i)] for i in rng.integers(0, len(a), size=n)]
        if d == "int":
            return [str(int(v)) for v in rng.integers(int(a[0]), int(a[1]) + 1, size=n)]
        x, y = float(a[0]), float(a[1])
        values = {"uniform": lambda: rng.uniform(x, y, size=n), "normal": lambda: rng.normal(x, y, size=n),
                  "lognormal": lambda: rng.lognormal(x, y, size=n)}[d]()
        return [repr(float(v)) for v in values]


def parse_random(text: str) -> RandomKey:
    """KEY=DIST:ARGS, refused with a message that names what is wrong."""
    where = f"--random {text!r}"
    key, sep, spec = text.partition("=")
    key = key.strip()
    dist, colon, raw = spec.partition(":")
    if not sep or not key or not colon:
        raise ScenarioError(f"{where}: expected KEY=DIST:ARGS, e.g. network.default.delay.value_s=uniform:0,1.5")
    dist = dist.strip()
    if dist not in DISTRIBUTIONS:
        raise ScenarioError(f"{where}: unknown distribution {dist!r}; expected one of {', '.join(DISTRIBUTIONS)}")
    args = tuple(split_values(raw))
    if not all(args):
        raise ScenarioError(f"{where}: an empty argument")
    if dist == "choice":
        for value in args:
            parse_override(f"{key}={value}")  # each a TOML value
        return RandomKey(key, dist, args)
    if len(args) != 2:
        raise ScenarioError(f"{where}: {dist} takes two numbers, found {len(args)}: {', '.join(args)}")
    try:
        lo, hi = (int(v) for v in args) if dist == "int" else (float(v) for v in args)
    except ValueError:
        kind = "integers" if dist == "int" else "numbers"
        raise ScenarioError(f"{where}: {dist} takes two {kind}, found {', '.join(args)}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ScenarioError(f"{where}: the arguments must be finite")
    if dist in ("uniform", "int") and hi < lo:
        raise ScenarioError(f"{where}: {dist} needs LO <= HI, found {args[0]} > {args[1]}")
    if dist in ("normal", "lognormal") and hi < 0:
        raise ScenarioError(f"{where}: {dist}'s spread must be >= 0, found {args[1]}")
    parse_override(f"{key}=0")  # the key itself is well formed
    return RandomKey(key, dist, args)


@dataclass(frozen=True)
class MonteCarlo:
    samples: int
    seed: int
    keys: tuple[RandomKey, ...]

    def __post_init__(self) -> None:
        if not 1 <= self.samples <= MAX_SAMPLES:
            raise ScenarioError(f"--samples: expected 1 to {MAX_SAMPLES:,} runs of each grid point, found "
                                f"{self.samples:,}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ScenarioError(f"--seed: expected an integer from 0 to 2**63 - 1 (numpy takes no negative seed, TOML no "
                                f"larger integer), found {self.seed}")

    def draws(self) -> list[dict[str, str]]:
        """One {key: TOML text} per sample, in sample order."""
        rng = np.random.default_rng(self.seed)
        columns = {k.key: k.draw(rng, self.samples) for k in self.keys}
        return [{key: values[n] for key, values in columns.items()} for n in range(self.samples)]
