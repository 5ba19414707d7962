"""Monte Carlo draws: reproducible from the seed, distributed as asked (a few hundred draws, not
runs), and bad specifications refused with what is wrong."""

from __future__ import annotations

import collections

import numpy as np
import pytest
from scipy import stats

from sff.scenarios.launch.montecarlo import MonteCarlo, parse_random
from sff.scenarios.spec.loader import ScenarioError

N = 2000


def draws(*specs, samples=N, seed=1):
    return MonteCarlo(samples, seed, tuple(parse_random(s) for s in specs)).draws()


def column(rows, key, kind=float):
    return np.array([kind(r[key]) for r in rows])


def test_the_same_seed_gives_the_same_draws_and_another_seed_others():
    specs = ("network.default.delay.value_s=uniform:0,1.5", "follower.1.mass_kg=normal:1.0,0.05")
    assert draws(*specs) == draws(*specs)
    assert draws(*specs) != draws(*specs, seed=2)
    first = draws(*specs, samples=10)
    assert draws(*specs, samples=10) == first and len(first) == 10
    assert set(first[0]) == {"network.default.delay.value_s", "follower.1.mass_kg"}


@pytest.mark.parametrize("spec, reference", [
    ("k=uniform:0,1.5", stats.uniform(0.0, 1.5)),
    ("k=normal:1.0,0.05", stats.norm(1.0, 0.05)),
    ("k=lognormal:-1.0,0.5", stats.lognorm(0.5, scale=np.exp(-1.0))),
])
def test_continuous_draws_follow_their_distribution(spec, reference):
    values = column(draws(spec), "k")
    assert stats.kstest(values, reference.cdf).pvalue > 0.001
    other = stats.norm(values.mean() + 3 * values.std(), values.std())  # and a test that can fail does fail
    assert stats.kstest(values, other.cdf).pvalue < 1e-6


def test_choice_and_int_draw_every_value_about_equally():
    choice = collections.Counter(r["k"] for r in draws('k=choice:"nftsm","pd",{kind = "none"}'))
    assert set(choice) == {'"nftsm"', '"pd"', '{kind = "none"}'}
    integers = column(draws("k=int:2,5"), "k", int)
    assert set(integers) == {2, 3, 4, 5}  # both ends included
    for counts in (list(choice.values()), list(collections.Counter(integers).values())):
        assert stats.chisquare(counts).pvalue > 0.001


@pytest.mark.parametrize("text, expected", [
    ("k", "expected KEY=DIST:ARGS"),
    ("k=gauss:0,1", "unknown distribution 'gauss'"),
    ("k=uniform:0", "uniform takes two numbers, found 1"),
    ("k=uniform:2,1", "LO <= HI"),
    ("k=normal:0,-1", "spread must be >= 0"),
    ("k=int:0.5,2", "int takes two integers"),
    ("k=uniform:a,b", "uniform takes two numbers"),
    ("k=uniform:0,inf", "finite"),
    ("k=choice:a,,b", "an empty argument"),
])
def test_bad_specifications_are_refused_naming_the_problem(text, expected):
    with pytest.raises(ScenarioError, match=expected):
        parse_random(text)
