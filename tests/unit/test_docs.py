"""The documentation documents every scenario key, and the README stays a front page: the two
commands first, at most 150 lines, every page it links to there."""

import re
from pathlib import Path

from pydantic import BaseModel

from sff.scenarios.spec.schema import Scenario

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
REFERENCE = ROOT / "docs" / "scenario-reference.md"


def leaf_keys(model: type[BaseModel], prefix: str = "") -> list[str]:
    keys = []
    for field_name, field in model.model_fields.items():
        name = field.alias or field_name  # the key as written in TOML
        annotation = field.annotation
        inner = getattr(annotation, "__args__", ())
        nested = annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None
        items = [a for a in inner if isinstance(a, type) and issubclass(a, BaseModel)]
        if nested is not None:
            keys += leaf_keys(nested, f"{prefix}{name}.")
        elif items:
            keys += leaf_keys(items[0], f"{prefix}{name}.")
        else:
            keys.append(f"{prefix}{name}")
    return keys


def documented_keys(section: str) -> set[str]:
    """The full dotted keys a reference table documents. In each row's first cell the first key
    names the table (``controller.a`` -> ``controller``; ``formation`` is one); a bare name after
    it, in any cell of the row, is a key of that table (``controller.a``, ``b`` -> ``controller.b``);
    ``[[follower]] id`` is ``follower.id``."""
    keys = set()
    for row in section.splitlines():
        if not row.startswith("| `") and not row.startswith("| [[") and not row.startswith("| `[["):
            continue
        items = re.findall(r"`([^`]+)`", row)
        if not items:
            continue
        first = items[0]
        table = re.fullmatch(r"\[\[(\w+)\]\] (\w+)", first)
        if table:
            keys.add(f"{table.group(1)}.{table.group(2)}")
            prefix = table.group(1)
        else:
            prefix = first.rsplit(".", 1)[0] if "." in first else first
            keys.add(first)  # a top-level key (`name`) or a whole table (`formation`)
        for item in items:
            if re.fullmatch(r"[a-z_][a-z0-9_.]*", item):
                keys.add(item if "." in item else f"{prefix}.{item}")
    return keys


def test_every_scenario_key_is_in_the_scenario_reference():
    documented = documented_keys(REFERENCE.read_text())
    missing = [key for key in leaf_keys(Scenario) if key not in documented]
    assert not missing, f"scenario keys missing from docs/scenario-reference.md: {missing}"


def test_the_scenario_reference_is_the_generators_output():
    """docs/scenario-reference.md is generated from the schema (scenarios/spec/reference.py): a key, type,
    default or bound changed in the schema without regenerating the page fails here."""
    from sff.scenarios.spec.reference import render

    assert REFERENCE.read_text() == render(), (
        "docs/scenario-reference.md differs from the schema's reference; regenerate it with "
        "`python -m sff.scenarios.spec.reference docs/scenario-reference.md` (a new key needs its meaning in "
        "scenarios/spec/reference.py MEANINGS)")


def test_the_reference_gives_every_key_a_type_default_and_meaning():
    from sff.scenarios.spec.reference import render

    rows = [r.split(" | ") for r in render().splitlines() if r.startswith("| `") and r.count(" | ") == 5]
    assert len(rows) > 150
    assert all(r[1] and r[2] and r[5].strip(" |") for r in rows), [r for r in rows if not (r[1] and r[2] and r[5])]
    by_key = {r[0].strip("| `"): r for r in rows}
    assert by_key["sim.dt_s"][1:5] == ["float", "0.01", "s", "> 0"]
    assert by_key["orbit.inclination_deg"][3:5] == ["deg", "0 to 180"]
    assert by_key["plant.thrust_limit_mode"][4] == '"per_axis", "norm"'


def test_the_reference_check_reads_full_keys_not_last_parts():
    rows = "| `controller.a`, `b` | 1, 2 | x |\n| `[[follower]] id` | required | `mass_kg` |\n"
    assert documented_keys(rows) == {"controller.a", "controller.b", "follower.id", "follower.mass_kg"}
    assert "orbit.b" not in documented_keys(rows)  # a last part alone documents nothing elsewhere


def test_readme_starts_with_the_two_commands_and_is_a_front_page():
    lines = README.read_text().splitlines()
    head = lines[:12]
    assert any("sff run" in line for line in head)
    assert any("pytest" in line for line in head)
    assert len(lines) <= 150, len(lines)
    for target in re.findall(r"\]\((docs/[^)#]+)", README.read_text()):
        assert (ROOT / target).is_file(), target


def test_ci_runs_the_readmes_test_command():
    """.ci/run runs what the README's second command runs (the docs build among it)."""
    command = README.read_text().splitlines()[8].strip()
    ci = (ROOT / ".ci" / "run").read_text().replace("\\\n", " ")
    for step in ("pip install --quiet '.[test,docs]'", "ruff check .", "mkdocs build --strict", "python -m pytest"):
        assert step.split()[-1] in command and " ".join(step.split()[-2:]) in " ".join(ci.split()), step
