"""[formation] tables: expansion into followers and a graph, and their errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomli_w

from sff.plant.desired import DesiredMotion
from sff.scenarios.spec.loader import ScenarioError, dump_scenario, load_scenario, load_scenario_text


def scenario_with(formation: dict, **extra) -> str:
    return tomli_w.dumps({"name": "f", "formation": formation, **extra})


def test_ring30_expands_into_30_followers_on_a_ring():
    s = load_scenario("ring30")
    assert s.follower_ids == list(range(1, 31))
    a = s.adjacency_matrix()
    assert np.array_equal(a, a.T) and set(np.unique(a)) == {0.0, 1.1}
    assert all(sorted(j for j, _ in s.neighbours(i)) == sorted({(i % 30) + 1, ((i - 2) % 30) + 1}) for i in s.follower_ids)
    phases = [f.desired.phase_deg for f in s.follower]
    assert phases == pytest.approx([12.0 * i for i in range(30)])
    n = s.mean_motion_rad_s
    for f in s.follower:
        x0 = DesiredMotion.from_spec(f.desired.model_dump()).motion(0.0, n)[:6]
        offsets = np.abs(np.array(f.initial_state) - x0)
        assert np.all(offsets[:3] >= 8.0 - 1e-9) and np.all(offsets[:3] <= 12.0 + 1e-9)
        assert np.all(offsets[3:] >= 0.02 - 1e-12) and np.all(offsets[3:] <= 0.05 + 1e-12)


def test_the_resolved_scenario_lists_every_follower_and_reloads_to_the_same():
    s = load_scenario("ring100")
    text = dump_scenario(s)
    assert "formation" not in text and text.count("[[follower]]") == 100
    assert load_scenario_text(text, "resolved") == s


def test_formation_draws_depend_on_the_seed_only():
    base = {"kind": "ring", "followers": 5}
    a = load_scenario_text(scenario_with(base), "a")
    b = load_scenario_text(scenario_with(base), "b")
    c = load_scenario_text(scenario_with({**base, "seed": 2}), "c")
    assert a == b
    assert a.follower[0].initial_state != c.follower[0].initial_state


def test_complete_and_random_sparse_graphs():
    complete = load_scenario_text(scenario_with({"kind": "complete", "followers": 4, "a_ij": 0.5}), "x")
    a = complete.adjacency_matrix()
    assert np.array_equal(a, 0.5 * (1 - np.eye(4)))
    sparse = load_scenario_text(scenario_with({"kind": "random_sparse", "followers": 40, "degree": 5}), "x")
    a = sparse.adjacency_matrix() > 0
    degree = a.sum(axis=1)
    assert np.array_equal(a, a.T) and degree.min() >= 4 and degree.max() <= 6  # the draw fills most to 5
    seen, frontier = {0}, [0]
    while frontier:
        frontier = [j for i in frontier for j in np.flatnonzero(a[i]) if j not in seen and not seen.add(j)]
    assert len(seen) == 40  # connected


@pytest.mark.parametrize("formation, where", [
    ({"kind": "star", "followers": 3}, "formation.kind"),
    ({"kind": "ring", "followers": 0}, "formation.followers"),
    ({"kind": "ring", "followers": 2}, "a ring needs at least 3"),
    ({"kind": "ring", "followers": 5, "degree": 3}, "degree belongs to random_sparse"),
    ({"kind": "random_sparse", "followers": 5}, "needs `degree`"),
    ({"kind": "random_sparse", "followers": 5, "degree": 5}, "degree (5) must be below"),
    ({"kind": "ring", "followers": 5, "position_offset_m": [3.0, 1.0]}, "low <= high"),
    ({"kind": "ring", "followers": 5, "rho_m": -1.0}, "formation.rho_m"),
    ({"kind": "ring", "followers": 5, "radius": 1.0}, "formation.radius: unknown key"),
])
def test_bad_formations_name_the_key(formation, where):
    with pytest.raises(ScenarioError, match=re_escape(where)):
        load_scenario_text(scenario_with(formation), "bad.toml")


def test_formation_and_follower_list_together_is_an_error():
    text = scenario_with({"kind": "ring", "followers": 3}, graph={"adjacency": [[0.0]]})
    with pytest.raises(ScenarioError, match="either \\[formation\\] or"):
        load_scenario_text(text, "bad.toml")


def test_set_overrides_apply_before_the_expansion():
    s = load_scenario("ring30", ["formation.followers=12", "formation.rho_m=50.0"])
    assert len(s.follower) == 12 and s.follower[3].desired.rho_m == 50.0
    assert s.follower[1].desired.phase_deg == pytest.approx(30.0)
    assert math.isclose(s.follower[0].desired.rho_m, 50.0)


def re_escape(text: str) -> str:
    import re

    return re.escape(text)


@pytest.mark.parametrize("radius, says", [(0.0, "greater than 0"), (-5.0, "greater than 0"), ("big", "a valid number")])
def test_a_formation_on_a_bad_orbit_is_one_line_naming_the_orbit_key(radius, says):
    """Issue 17: ZeroDivisionError / ValueError tracebacks from the expansion, before validation."""
    with pytest.raises(ScenarioError, match=rf"bad.toml: orbit.radius_m: .*{says}"):
        load_scenario_text(scenario_with({"kind": "ring", "followers": 5}, orbit={"radius_m": radius}), "bad.toml")


@pytest.mark.parametrize("formation", [{"kind": "random_sparse", "followers": 1000, "degree": 999},
                                       {"kind": "complete", "followers": 1000},
                                       {"kind": "random_sparse", "followers": 1000, "degree": 11}])
def test_a_formation_too_dense_for_a_swarm_of_processes_is_refused_naming_the_limit(formation):
    """random_sparse 1,000 / 999 spent 158 s in the loader silently; complete 1,000 was not refused."""
    with pytest.raises(ScenarioError, match=r"formation: 1000 followers of degree \d+ make [\d,]+ links; a swarm of "
                                            r"processes takes at most 10,000"):
        load_scenario_text(scenario_with(formation), "dense.toml")


def test_a_large_sparse_formation_draws_each_follower_its_degree():
    s = load_scenario_text(scenario_with({"kind": "random_sparse", "followers": 1000, "degree": 10}), "x")
    degree = (s.adjacency_matrix() > 0).sum(axis=1)
    assert degree.max() == 10 and (degree == 10).mean() > 0.99 and degree.min() >= 8
