"""Scenario loading, --set overrides and validation errors (scenarios.spec.loader, scenarios.spec.schema, the CLI).

Every bad input must raise ``ScenarioError`` (the CLI: exit code 2, ``sff: error: ...``, no
traceback) with a message naming the file, the key and what was found.
"""

from __future__ import annotations

import copy
import math
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sff.scenarios.spec import loader
from sff.scenarios.spec.loader import ScenarioError, dump_scenario, load_scenario, load_scenario_text, preset_names, validate
from sff.scenarios.spec.schema import Scenario

REPO = Path(__file__).resolve().parents[2]
PAPER_PATH = REPO / "scenarios" / "spec" / "presets" / "paper.toml"
PAPER_TEXT = PAPER_PATH.read_text(encoding="utf-8")
PAPER = tomllib.loads(PAPER_TEXT)
VENV_BIN = Path(sys.executable).parent
SFF = VENV_BIN / "sff"


def paper() -> dict:
    return copy.deepcopy(PAPER)


def write(tmp_path: Path, data: dict, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def error_of(ref, overrides=None) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(ref, overrides)
    return str(info.value)


# --------------------------------------------------------------------------------------------
# Presets and dump round trip


def test_there_are_presets():
    names = preset_names()
    assert "paper" in names
    assert names == sorted(names)


@pytest.mark.parametrize("name", preset_names())
def test_every_preset_loads_and_validates(name):
    scenario = load_scenario(name)
    assert isinstance(scenario, Scenario)
    assert scenario.name
    assert scenario.adjacency_matrix().shape == (len(scenario.follower), len(scenario.follower))
    # the same preset by its file name, and by its path
    assert load_scenario(f"{name}.toml") == scenario
    path = loader.resolve_path(name)
    assert path.is_file()
    assert load_scenario(path) == scenario


def test_paper_values():
    s = load_scenario("paper")
    assert s.name == "paper"
    assert s.follower_ids == [1, 2, 3]
    assert s.sim.steps == 6000
    assert s.controller.nu == pytest.approx(10.0 / 9.0)  # resolved default p/q
    assert s.controller.switch_threshold == 2.0
    assert s.neighbours(1) == [(2, 1.1), (3, 1.1)]
    assert s.mean_motion_rad_s == pytest.approx(math.sqrt(3.986004418e14 / 6728e3**3))


@pytest.mark.parametrize("name", preset_names())
def test_dump_round_trips(name):
    scenario = load_scenario(name)
    text = dump_scenario(scenario)
    again = load_scenario_text(text, "dumped")
    assert again == scenario
    assert dump_scenario(again) == text  # idempotent
    # the dump is fully resolved: every section is present
    data = tomllib.loads(text)
    for section in ("sim", "orbit", "leader", "plant", "disturbance", "controller", "bus", "graph", "follower"):
        assert section in data


def test_dump_round_trips_with_optional_keys_set():
    scenario = load_scenario(
        "paper",
        [
            "controller.chebyshev.position_scale_m=50.0",
            "controller.chebyshev.velocity_scale_m_s=0.1",
            "controller.nu=1.05",
            "controller.law=nftsm-cnn-delay",
            'description="with \\"quotes\\" and unicode é"',
        ],
    )
    assert scenario.controller.chebyshev.position_scale_m == 50.0
    assert scenario.description == 'with "quotes" and unicode é'
    again = load_scenario_text(dump_scenario(scenario), "dumped")
    assert again == scenario
    assert again.controller.nu == 1.05
    assert again.controller.chebyshev.acceleration_scale_m_s2 is None


def test_dump_of_minimal_scenario_fills_defaults():
    minimal = {
        "name": "tiny",
        "graph": {"adjacency": [[0.0]]},
        "follower": [{"id": 7, "initial_state": [1.0, 2, 3, 0, 0, 0], "desired": {}}],
    }
    s = validate(minimal, "minimal")
    assert s.sim.dt_s == 0.01 and s.sim.duration_s == 60.0
    assert s.follower[0].initial_state == [1.0, 2.0, 3.0, 0.0, 0.0, 0.0]
    assert load_scenario_text(dump_scenario(s), "dumped") == s


# --------------------------------------------------------------------------------------------
# --set overrides


def test_override_float():
    s = load_scenario("paper", ["sim.duration_s=30.0"])
    assert s.sim.duration_s == 30.0
    assert s.sim.steps == 3000


def test_override_int_given_for_float():
    s = load_scenario("paper", ["sim.duration_s=30", "plant.thrust_limit_n=3"])
    assert s.sim.duration_s == 30.0
    assert s.plant.thrust_limit_n == 3.0
    assert s.sim.steps == 3000


def test_override_bare_string():
    s = load_scenario("paper", ["controller.law=none"])
    assert s.controller.law == "none"


def test_override_quoted_string():
    s = load_scenario("paper", ['disturbance.kind="none"', "name = renamed "])
    assert s.disturbance.kind == "none"
    assert s.name == "renamed"


def test_override_nested_key():
    s = load_scenario("paper", ["controller.chebyshev.order=3"])
    assert s.controller.chebyshev.order == 3


def test_override_array_of_tables_index():
    s = load_scenario("paper", ["follower.1.mass_kg=2.0", "follower.3.desired.phase_deg=10"])
    assert [f.mass_kg for f in s.follower] == [2.0, 1.0, 1.0]
    assert s.follower[2].desired.phase_deg == 10.0


def test_override_list_value():
    s = load_scenario("paper", ["controller.k1=[0.1,0.1,0.1]"])
    assert s.controller.k1 == [0.1, 0.1, 0.1]


def test_override_list_element():
    s = load_scenario("paper", ["controller.k2.1=0.5"])
    assert s.controller.k2 == [0.02, 0.5, 0.02]


def test_override_adds_a_section_absent_from_the_file():
    s = load_scenario("paper", ["bus.lease_s=1.5"])
    assert s.bus.lease_s == 1.5


def test_later_override_wins():
    s = load_scenario("paper", ["sim.seed=5", "sim.seed=9"])
    assert s.sim.seed == 9


def test_overrides_do_not_touch_the_file(tmp_path):
    path = write(tmp_path, paper(), "ok.toml")
    before = path.read_text()
    assert load_scenario(path, ["sim.seed=42"]).sim.seed == 42
    assert path.read_text() == before
    assert load_scenario(path).sim.seed == 1


@pytest.mark.parametrize(
    "override, must_contain",
    [
        ("sim.duration_s", ["sim.duration_s", "KEY=VALUE"]),  # missing '='
        ("sim.bogus=1", ["sim.bogus", "unknown key"]),  # unknown key
        ("bogus=1", ["bogus", "unknown key"]),
        ("controller.chebyshev.nope=2", ["controller.chebyshev.nope", "unknown key"]),
        ("sim.dt_s=abc", ["sim.dt_s", "'abc'"]),  # wrong type
        ("sim.seed=1.5", ["sim.seed", "1.5"]),
        ("sim.seed=true", ["sim.seed", "True"]),
        ("controller.law=fancy", ["controller.law", "'fancy'"]),
        ("follower.10.mass_kg=1", ["follower.10", "'10'", "expected a follower id (1, 2, 3)"]),  # no such id
        ("follower.0.mass_kg=1", ["follower.0", "follower ids start at 1"]),  # ids count from 1, as everywhere
        ("follower.x.mass_kg=1", ["follower.x", "'x'"]),
        ("follower.-1.mass_kg=1", ["follower.-1", "'-1'"]),
        ("controller.k1.3=0.1", ["controller.k1.3", "'3'"]),
        ("controller.k1.0.x=1", ["controller.k1.0", "not a table"]),
        ("sim.dt_s.x=1", ["sim.dt_s"]),
        ("follower.1.mass_kg=-2.0", ["follower.1.mass_kg", "-2.0"]),
        ("controller.k1=[0.1,0.1]", ["controller.k1", "2"]),
        ("=3", ["=3"]),
        ("sim..dt_s=1", ["sim..dt_s"]),
        ("sim.dt_s=0.007", ["sim", "dt_s", "duration_s"]),
    ],
)
def test_bad_override(override, must_contain):
    message = error_of("paper", [override])
    for text in must_contain:
        assert text in message, (text, message)


def test_bad_override_names_the_preset_or_the_file_when_validation_fails(tmp_path):
    message = error_of("paper", ["sim.dt_s=abc"])
    assert message.startswith("paper (with --set): sim.dt_s") and str(PAPER_PATH) not in message  # not a path never opened
    path = tmp_path / "mine.toml"
    path.write_text(PAPER_PATH.read_text())
    assert error_of(str(path), ["sim.dt_s=abc"]).startswith(f"{path} (with --set): sim.dt_s")


def test_bad_override_on_missing_scenario():
    message = error_of("/nonexistent/x.toml", ["sim.seed=1"])
    assert "/nonexistent/x.toml" in message


def test_override_index_with_a_unicode_digit_is_a_scenario_error():
    message = error_of("paper", ["follower.².mass_kg=1"])
    assert "follower.²" in message


@pytest.mark.parametrize(
    "overrides",
    [["sim.duration_s=1e308"], ["sim.duration_s=1e300", "sim.dt_s=1e-10"], ["sim.dt_s=5e-324"]],
)
def test_overflowing_step_count_is_a_scenario_error(overrides):
    message = error_of("paper", overrides)
    assert "sim" in message and "duration_s" in message


@pytest.mark.parametrize("where", ["text", "file", "override"])
def test_deeply_nested_toml_is_a_scenario_error(where, tmp_path):
    deep = "[" * 5000
    with pytest.raises(ScenarioError):
        if where == "text":
            load_scenario_text(f"name = {deep}", "deep")
        elif where == "file":
            path = tmp_path / "deep.toml"
            path.write_text(f"name = {deep}")
            load_scenario(path)
        else:
            load_scenario("paper", [f"name={deep}"])


# --------------------------------------------------------------------------------------------
# Bad scenario files


def _mut(fn):
    def build():
        data = paper()
        fn(data)
        return data

    return build


def _set(path, value):
    def fn(data):
        node = data
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value

    return _mut(fn)


def _delete(key):
    return _mut(lambda d: d.pop(key))


# (case id, builder of the TOML data, strings the message must contain besides the file path)
BAD_FILES = [
    ("unknown-top-level", _set(["bogus_key"], 1), ["bogus_key", "unknown key", "found 1"]),
    ("unknown-in-sim", _set(["sim", "stepsize"], 0.1), ["sim.stepsize", "unknown key", "found 0.1"]),
    ("unknown-in-follower", _set(["follower", 1, "colour"], "red"), ["follower.2.colour", "unknown key", "'red'"]),
    ("string-dt", _set(["sim", "dt_s"], "fast"), ["sim.dt_s", "valid number", "found 'fast'"]),
    ("bool-dt", _set(["sim", "dt_s"], True), ["sim.dt_s", "found True"]),
    ("string-seed", _set(["sim", "seed"], "1"), ["sim.seed", "found '1'"]),
    ("zero-dt", _set(["sim", "dt_s"], 0.0), ["sim.dt_s", "greater than 0", "found 0.0"]),
    ("negative-dt", _set(["sim", "dt_s"], -0.01), ["sim.dt_s", "greater than 0", "found -0.01"]),
    ("duration-not-multiple", _set(["sim", "duration_s"], 60.005), ["sim", "duration_s", "dt_s", "6000.5"]),
    ("initial-state-5", _set(["follower", 0, "initial_state"], [1.0, 2.0, 3.0, 4.0, 5.0]),
     ["follower.1.initial_state", "6", "5"]),
    ("initial-state-string", _set(["follower", 2, "initial_state"], [1.0, 2.0, "x", 4.0, 5.0, 6.0]),
     ["follower.3.initial_state.2", "'x'"]),
    ("adjacency-2x2", _set(["graph", "adjacency"], [[0.0, 1.0], [1.0, 0.0]]),
     ["graph.adjacency", "2x2", "3 [[follower]]"]),
    ("too-few-followers", _mut(lambda d: d["follower"].pop()), ["graph.adjacency", "3x3", "2 [[follower]]"]),
    ("non-square", _set(["graph", "adjacency"], [[0.0, 1.0, 1.0], [1.0, 0.0], [1.0, 1.0, 0.0]]),
     ["graph", "adjacency", "square", "row 1 has 2"]),
    ("non-symmetric", _set(["graph", "adjacency"], [[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [1.0, 1.0, 0.0]]),
     ["graph", "adjacency", "symmetric", "a[0][2] = 2.0"]),
    ("non-zero-diagonal", _set(["graph", "adjacency"], [[0.0, 1.1, 1.1], [1.1, 0.5, 1.1], [1.1, 1.1, 0.0]]),
     ["graph", "adjacency", "diagonal", "0.5"]),
    ("negative-weight", _set(["graph", "adjacency", 0, 1], -1.1), ["graph.adjacency.0.1", "-1.1"]),
    ("both-graph-forms", _set(["graph", "edges"], [[1, 2, 1.1]]), ["graph", "adjacency", "edges", "not both"]),
    ("edge-self-loop", _set(["graph"], {"edges": [[1, 2, 1.1], [3, 3, 1.1]]}), ["graph", "edges.1", "self-loops"]),
    ("edge-twice", _set(["graph"], {"edges": [[1, 2, 1.1], [2, 1, 1.1]]}), ["graph", "edges.1", "between 2 and 1",
                                                                          "twice"]),
    ("edge-unknown-follower", _set(["graph"], {"edges": [[1, 2, 1.1], [2, 7, 1.1]]}), ["graph.edges.1", "follower 7"]),
    ("edge-zero-weight", _set(["graph"], {"edges": [[1, 2, 0.0]]}), ["graph", "edges.0", "a_ij > 0", "[1, 2, 0.0]"]),
    ("edge-float-id", _set(["graph"], {"edges": [[1, 2.0, 1.1]]}), ["graph", "edges.0", "follower ids"]),
    ("duplicate-ids", _set(["follower", 2, "id"], 1), ["follower", "id", "unique", "[1]"]),
    ("id-zero", _set(["follower", 0, "id"], 0), ["follower.0.id", "found 0"]),
    ("p-over-q-too-big", _set(["controller", "p"], 20.0), ["controller", "p/q", "(1, 2)", "20"]),
    ("p-over-q-one", _set(["controller", "p"], 9.0), ["controller", "p/q", "(1, 2)", "9.0/9.0"]),
    ("p-over-q-below-one", _set(["controller", "q"], 11.0), ["controller", "p/q", "(1, 2)", "11"]),
    ("g-over-h-too-small", _set(["controller", "g"], 1.05), ["controller", "g/h", "p/q", "1.05"]),
    ("missing-graph", _delete("graph"), ["graph", "required key is missing"]),
    ("missing-follower", _delete("follower"), ["follower", "required key is missing"]),
    ("missing-name", _delete("name"), ["name", "required key is missing"]),
    ("missing-initial-state", _mut(lambda d: d["follower"][1].pop("initial_state")),
     ["follower.2", "gives neither initial_state nor initial_roe_m; expected exactly one"]),
    ("nan-dt", _set(["sim", "dt_s"], math.nan), ["sim.dt_s", "finite", "found nan"]),
    ("inf-mu", _set(["orbit", "mu_m3_s2"], math.inf), ["orbit.mu_m3_s2", "finite", "found inf"]),
    ("minus-inf-offset", _set(["follower", 0, "initial_state", 3], -math.inf),
     ["follower.1.initial_state.3", "found -inf"]),
    ("nan-thrust", _set(["leader", "thrust_n"], [0.0, math.nan, 0.0]), ["leader.thrust_n.1", "found nan"]),
    ("bad-literal", _set(["plant", "thrust_limit_mode"], "box"), ["plant.thrust_limit_mode", "'box'"]),
    ("bad-name", _set(["name"], "has space"), ["name", "'has space'"]),
    ("table-for-value", _set(["sim", "dt_s"], {"value": 0.01}), ["sim.dt_s", "valid number"]),
    ("value-for-table", _set(["sim"], 3), ["sim", "found 3"]),
]


@pytest.mark.parametrize("build, must_contain", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_bad_scenario_file(tmp_path, build, must_contain):
    path = write(tmp_path, build())
    message = error_of(path)
    assert message.startswith(str(path)), message
    for text in must_contain:
        assert text in message, (text, message)
    # the same data given as text names the origin given instead
    text_message = str(pytest.raises(ScenarioError, load_scenario_text, path.read_text(), "ORIGIN").value)
    assert text_message.startswith("ORIGIN:")


def test_every_error_is_reported_not_just_the_first(tmp_path):
    data = paper()
    data["sim"]["dt_s"] = "x"
    data["orbit"]["radius_m"] = -1.0
    data["zzz"] = 1
    message = error_of(write(tmp_path, data))
    assert "sim.dt_s" in message and "orbit.radius_m" in message and "zzz" in message
    assert len(message.splitlines()) == 3


def test_toml_syntax_error(tmp_path):
    path = tmp_path / "syntax.toml"
    lines = PAPER_TEXT.splitlines()
    at = lines.index("dt_s = 0.01")
    lines[at] = "dt_s = = 0.01"
    path.write_text("\n".join(lines))
    message = error_of(path)
    assert message.startswith(str(path))
    assert "TOML syntax error" in message
    assert f"line {at + 1}" in message  # tomllib gives the place, not the key


def test_unclosed_table_header(tmp_path):
    path = tmp_path / "header.toml"
    path.write_text(PAPER_TEXT.replace("[orbit]", "[orbit"))
    message = error_of(path)
    assert str(path) in message and "TOML syntax error" in message


def test_duplicate_key_is_a_syntax_error(tmp_path):
    path = tmp_path / "dup.toml"
    text = PAPER_TEXT.replace("seed = 1\n", "seed = 1\nseed = 2\n")
    path.write_text(text)
    line = text.splitlines().index("seed = 2") + 1
    message = error_of(path)
    assert str(path) in message and "TOML syntax error" in message
    assert f"line {line}," in message  # tomllib names the place, not the key


def test_nan_and_inf_written_as_toml_literals(tmp_path):
    for literal, key in (("nan", "dt_s"), ("inf", "duration_s"), ("-inf", "tolerance_m")):
        path = tmp_path / f"{literal}.toml"
        path.write_text(PAPER_TEXT.replace(f"{key} = ", f"{key} = {literal} #", 1))
        message = error_of(path)
        assert str(path) in message and f"sim.{key}" in message and f"found {literal}" in message


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    message = error_of(path)
    assert str(path) in message
    assert "no such scenario file" in message
    assert "paper" in message  # lists the presets


def test_missing_preset_name():
    message = error_of("no-such-preset")
    assert "no-such-preset" in message and "not a shipped preset" in message


def test_directory_instead_of_file(tmp_path):
    directory = tmp_path / "adir.toml"
    directory.mkdir()
    message = error_of(directory)
    assert str(directory) in message and "not a file" in message


def test_non_utf8_file(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(PAPER_TEXT.replace('name = "paper"', 'name = "p\xe4per"').encode("latin-1"))
    message = error_of(path)
    assert str(path) in message and "UTF-8" in message


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads everything")
def test_unreadable_file(tmp_path):
    path = write(tmp_path, paper(), "locked.toml")
    path.chmod(0)
    try:
        message = error_of(path)
    finally:
        path.chmod(0o644)
    assert str(path) in message and "cannot read" in message


def test_empty_file(tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("")
    message = error_of(path)
    assert str(path) in message
    for key in ("name", "graph", "follower"):
        assert f"{key}: required key is missing" in message


def test_validate_rejects_non_dict():
    for data in ([], None, 3, "text"):
        with pytest.raises(ScenarioError, match="origin"):
            validate(data, "origin")


# --------------------------------------------------------------------------------------------
# Command line (validation failures only: no swarm is started)

CLI_BAD_FILES = {c[0]: c for c in BAD_FILES if c[0] in ("unknown-in-sim", "string-dt", "adjacency-2x2", "nan-dt")}


def run_cli(args, cwd, module=False):
    command = [sys.executable, "-m", "sff.scenarios.cli", *args] if module else [str(SFF), *args]
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=60)


# Each case starts an interpreter (0.7 s): one in the unit tier, the others in the slow tier (CI runs both).
@pytest.mark.parametrize("case", [pytest.param(case, marks=() if n == 0 else pytest.mark.slow)
                                  for n, case in enumerate(sorted(CLI_BAD_FILES))])
def test_cli_run_bad_file_exits_2(tmp_path, case):  # `python -m sff.scenarios.cli` too: test_cli_run_bad_set_exits_2
    _, build, must_contain = CLI_BAD_FILES[case]
    path = write(tmp_path, build(), f"{case}.toml")
    out = tmp_path / "out"
    result = run_cli(["run", str(path), "--out", str(out), "--quiet"], tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("sff: error: ")
    assert path.name in result.stderr
    assert must_contain[0] in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()  # nothing was prepared, nothing started


@pytest.mark.parametrize("module", [False, True], ids=["sff", "python-m"])
def test_cli_run_bad_set_exits_2(tmp_path, module):
    path = write(tmp_path, paper(), "good.toml")
    out = tmp_path / "out"
    result = run_cli(["run", str(path), "--out", str(out), "--quiet", "--set", "sim.dt_s=abc"], tmp_path, module)
    assert result.returncode == 2, result.stderr
    assert "good.toml" in result.stderr and "sim.dt_s" in result.stderr and "'abc'" in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


@pytest.mark.parametrize("sizes", ["1,x", "50", "1000,2000"])
def test_cli_bench_bad_sizes_exit_2_naming_them(tmp_path, sizes, capsys):
    from sff.scenarios.cli import main

    assert main(["bench", "--sizes", sizes, "--out", str(tmp_path / "bench")]) == 2  # in this process: it starts nothing
    stderr = capsys.readouterr().err
    assert "--sizes" in stderr and sizes in stderr and "3,10,30,100,1000" in stderr
    assert "Traceback" not in stderr and not (tmp_path / "bench").exists()


def test_cli_run_bad_index_and_syntax_exit_2(tmp_path):
    out = tmp_path / "out"
    result = run_cli(["run", "paper", "--out", str(out), "--quiet", "--set", "follower.10.mass_kg=1"], tmp_path)
    assert result.returncode == 2 and "follower.10" in result.stderr and "Traceback" not in result.stderr
    path = tmp_path / "syntax.toml"
    path.write_text("name = \n")
    result = run_cli(["run", str(path), "--out", str(out), "--quiet"], tmp_path)
    assert result.returncode == 2 and "syntax.toml" in result.stderr and "TOML syntax error" in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


def test_cli_run_overflowing_duration_exits_2(tmp_path):
    out = tmp_path / "out"
    result = run_cli(["run", "paper", "--out", str(out), "--quiet", "--set", "sim.duration_s=1e308"], tmp_path)
    assert "Traceback" not in result.stderr
    assert result.returncode == 2 and "duration_s" in result.stderr


def test_cli_plot_nonexistent_exits_2(tmp_path):
    result = run_cli(["plot", "/nonexistent"], tmp_path)
    assert result.returncode == 2
    assert result.stderr.startswith("sff: error: ") and "/nonexistent" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("bad_id", ["0", "-3", "x"])
def test_cli_agent_invalid_id_exits_2(tmp_path, bad_id):
    result = run_cli(["agent", "--id", bad_id, "--run-id", "r1", "--connect", "tcp/127.0.0.1:1"], tmp_path)
    assert result.returncode == 2
    assert "--id" in result.stderr and bad_id in result.stderr
    assert "Traceback" not in result.stderr


def test_cli_agent_invalid_run_id_exits_2(tmp_path):
    result = run_cli(["agent", "--id", "1", "--run-id", "a/b", "--connect", "tcp/127.0.0.1:1"], tmp_path)
    assert result.returncode == 2 and "run id" in result.stderr and "Traceback" not in result.stderr


# --------------------------------------------------------------------------------------------
# Property-based: nothing but a Scenario or a ScenarioError, whatever the input


def _schema_keys(model, out: set[str]) -> set[str]:
    for name, field in model.model_fields.items():
        out.add(name)
        annotation = field.annotation
        for candidate in (annotation, *getattr(annotation, "__args__", ())):
            if isinstance(candidate, type) and hasattr(candidate, "model_fields"):
                _schema_keys(candidate, out)
    return out


SCHEMA_KEYS = sorted(_schema_keys(Scenario, set()) | {"follower", "desired", "chebyshev"})
keys = st.one_of(st.sampled_from(SCHEMA_KEYS), st.text(max_size=8))
toml_scalars = st.one_of(
    st.booleans(),
    st.integers(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(),
    st.floats(min_value=1e-6, max_value=1e6),
    st.text(max_size=20),
    st.sampled_from(["paper", "none", "pco", "along_track", "per_axis", "norm", "nftsm-cnn"]),
    st.dates(),
    st.datetimes(),
    st.times(),
)
toml_values = st.recursive(
    toml_scalars,
    lambda children: st.one_of(st.lists(children, max_size=7), st.dictionaries(keys, children, max_size=5)),
    max_leaves=12,
)
toml_documents = st.dictionaries(keys, toml_values, max_size=6)


def check_validate(data, origin="x"):
    """validate() gives a Scenario or a ScenarioError naming the origin; returns the message or None."""
    try:
        scenario = validate(data, origin)
    except ScenarioError as error:
        message = str(error)
        assert message
        assert message.startswith(f"{origin}: "), message
        return message
    assert isinstance(scenario, Scenario)
    return None


FUZZ = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(toml_documents)
def test_validate_never_raises_anything_else(data):
    check_validate(data)


@FUZZ
@given(
    st.fixed_dictionaries(
        {},
        optional={
            "name": toml_values,
            "sim": st.fixed_dictionaries({}, optional={"duration_s": toml_scalars, "dt_s": toml_scalars}),
            "controller": st.dictionaries(st.sampled_from(["p", "q", "g", "h", "nu", "k1", "law"]), toml_values),
            "graph": st.fixed_dictionaries({}, optional={"adjacency": toml_values}),
            "follower": st.lists(st.dictionaries(keys, toml_values, max_size=4), max_size=2),
        },
    )
)
def test_validate_never_raises_anything_else_on_near_scenarios(data):
    check_validate(data)


@st.composite
def mutated_paper_text(draw):
    text = PAPER_TEXT
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(text)))
        j = draw(st.integers(i, min(len(text), i + 20)))
        text = text[:i] + draw(st.text(max_size=10)) + text[j:]
    return text


toml_texts = st.one_of(
    st.text(max_size=200),
    toml_documents.map(tomli_w.dumps),
    mutated_paper_text(),
)


@FUZZ
@given(toml_texts)
def test_load_scenario_text_never_raises_anything_else(text):
    try:
        scenario = load_scenario_text(text, "x")
    except ScenarioError as error:
        assert str(error).startswith("x: ")
        return
    assert isinstance(scenario, Scenario)


def _leaf_paths(node, prefix=()):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaf_paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _leaf_paths(value, (*prefix, i))
    else:
        yield prefix


PAPER_LEAVES = sorted(_leaf_paths(PAPER), key=lambda p: tuple(map(str, p)))


def test_paper_has_many_leaves():
    assert len(PAPER_LEAVES) > 50
    assert ("graph", "adjacency", 1, 2) in PAPER_LEAVES
    assert ("follower", 2, "desired", "phase_deg") in PAPER_LEAVES


@FUZZ
@given(st.sampled_from(PAPER_LEAVES), toml_values)
def test_replacing_one_leaf_gives_a_scenario_or_an_error_naming_the_path(path, value):
    data = paper()
    node = data
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    message = check_validate(data)
    if message is not None:
        named = [str(p) for p in path if isinstance(p, str)]
        assert path[0] in message, (path, message)
        assert any(part in message for part in named)


@FUZZ
@given(st.sampled_from(PAPER_LEAVES), toml_scalars)
def test_set_override_of_one_leaf_gives_a_scenario_or_an_error_naming_the_path(path, value):
    key = ".".join(map(str, path))
    text = tomli_w.dumps({"v": value}).partition("=")[2].strip()
    try:
        scenario = load_scenario("paper", [f"{key}={text}"])
    except ScenarioError as error:
        assert str(path[0]) in str(error), (key, str(error))
        return
    assert isinstance(scenario, Scenario)


@FUZZ
@given(st.text(max_size=40))
def test_arbitrary_override_text_gives_a_scenario_or_an_error(text):
    try:
        scenario = load_scenario("paper", [text])
    except ScenarioError as error:
        assert "--set" in str(error)
        return
    assert isinstance(scenario, Scenario)


def test_cpu_pinning_puts_the_plant_first_and_agents_round_robin_and_auto_only_a_cpu_per_process():
    from sff.scenarios.launch.launcher import cpu_assignment

    assert cpu_assignment(True, 3, 3, [0, 1]) == [0, 1, 0, 1]  # plant, agent processes 1..3
    assert cpu_assignment(True, 10, 4, [2, 5, 7]) == [2, 5, 7, 2, 5]  # the CPUs the launcher may use
    assert cpu_assignment("auto", 3, 3, [0, 1, 2, 3]) == [0, 1, 2, 3]  # a CPU per process
    assert cpu_assignment("auto", 3, 3, [0, 1, 2]) is None  # four processes on three CPUs would share
    assert cpu_assignment("auto", 3, 3, [0, 1]) is None  # the paper's example on two cores: unpinned is faster
    assert cpu_assignment("auto", 100, 1, [0, 1]) == [0, 1]  # one process of 100 beside the plant
    assert cpu_assignment(True, 100, 100, [0, 1]) is not None  # asked for, pinned at any size
    assert cpu_assignment(False, 3, 3, [0, 1]) is None
    assert cpu_assignment(True, 3, 3, [0]) is None  # one CPU: nothing to choose


def test_auto_pins_only_a_run_alone_on_the_machine_and_a_killed_launcher_does_not_count(tmp_path, monkeypatch):
    """Issue 16: processes.pin_cpus = "auto" pinned two runs side by side to the same CPUs."""
    import signal
    import subprocess
    import sys

    from sff.scenarios.launch.launcher import RunsHere, placement

    monkeypatch.setattr("sff.scenarios.launch.launcher.usable_cpus", lambda: [0, 1])
    first, second = RunsHere(tmp_path), RunsHere(tmp_path)
    first.enter()
    assert placement("auto", 3, 1, first) == [0, 1]  # alone, a CPU per process: pinned
    assert placement("auto", 3, 3, first) is None  # alone, but four processes on two CPUs
    second.enter()
    assert first.others() == 1 and second.others() == 1
    assert placement("auto", 3, 1, second) is None  # beside another run: not pinned
    assert placement(True, 3, 3, second) == [0, 1, 0, 1]  # asked for: pinned all the same
    second.leave()
    assert first.others() == 0
    first.leave()
    # A launcher killed during its run: the kernel drops its lock, and its file is cleared away.
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from pathlib import Path; "
                               "from sff.scenarios.launch.launcher import RunsHere; r = RunsHere(Path(sys.argv[1])); r.enter(); "
                               "print('in', flush=True); time.sleep(60)", str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "in"
        assert RunsHere(tmp_path).others() == 1
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=10)
    assert RunsHere(tmp_path).others() == 0 and not list(tmp_path.iterdir())


def test_the_trust_bench_counts_a_silent_trial_wherever_it_is():
    from sff.scenarios.bench.trust import silent_trials

    clean = {"verdict": "clean", "beside": "clean"}
    report = {"loaded": {"paper": [clean, {"verdict": "clean", "beside": "silent"}]}, "stopped": {"ring10": [clean]},
              "flood": {"clean": {"verdict": "clean"}, "forged": {"verdict": "silent"}}}
    assert silent_trials(report) == ["loaded paper 1 (beside)", "flood forged"]
    assert silent_trials({"loaded": {"paper": [clean]}, "stopped": {}}) == []


def test_a_restarted_process_cut_off_by_the_end_of_the_run_is_not_a_failure():
    import subprocess
    import sys
    from types import SimpleNamespace

    from sff.scenarios.launch.launcher import Child, Launcher

    def ended(code: int) -> subprocess.Popen:
        process = subprocess.Popen([sys.executable, "-c", f"raise SystemExit({code})"])
        process.wait()
        return process

    joined = Child("agent-2", ended(1), Path("x.log"), restart_of=2)
    late = Child("agent-3", ended(1), Path("y.log"), restart_of=3)
    owner = SimpleNamespace(children=[joined, late])
    Launcher._excuse_late_restarts(owner, {"faults": [{"kind": "restart", "follower": 2, "rejoined_at_step": 1700},
                                                      {"kind": "restart", "follower": 3}]})
    assert (joined.expected_exit, late.expected_exit) == (False, True)


def test_listen_ports_for_a_large_swarm_are_distinct_and_below_the_ephemeral_range():
    from sff.scenarios.launch.launcher import ephemeral_port_range, free_listen_port

    taken: set[int] = set()
    ports = [free_listen_port(taken) for _ in range(300)]
    assert len(set(ports)) == 300 and set(ports) == taken
    assert max(ports) < ephemeral_port_range()[0]


# --------------------------------------------------------------------------------------------
# Physical bounds at load time (issue 25): values the physics refuses are refused before anything
# starts, in one line naming the key, the bound and what was found.

PHYSICAL_BOUNDS = [
    # a control period longer than the run: the plant crashed in numba (1e302 substeps), "the run failed"
    ("control-period-longer-than-run", ["sim.control_period_s=1e300", "sim.duration_s=0.05"],
     ["sim: control_period_s (1e+300 s) is longer than the run (duration_s = 0.05 s)", "expected duration_s >="]),
    # a run of fewer than one step: one step ran, "completed"
    ("run-shorter-than-a-step", ["sim.duration_s=1e-9"],
     ["sim: dt_s (0.01 s) is longer than the run (duration_s = 1e-09 s)"]),
    ("integration-steps", ["sim.duration_s=1e8", "sim.control_period_s=1", "sim.dt_s=0.01"],
     ["duration_s / dt_s must be at most 1e+09 integration steps; found 1e+10"]),
    # every agent died with an OverflowError traceback
    ("position-bias", ["navigation.position_bias_m=[1e300,0,0]"],
     ["navigation.position_bias_m: |[1e+300, 0.0, 0.0]| = 1e+300 m; expected less than the orbit radius"]),
    ("position-noise", ["navigation.position_noise_m=[5e6,5e6,0]"],
     ["navigation.position_noise_m: |[5000000.0, 5000000.0, 0.0]| = 7.07e+06 m; expected less than the orbit radius"]),
    ("velocity-bias-of-a-follower", ["follower.3.navigation.velocity_bias_m_s=[0,8000,0]"],
     ["follower.3.navigation.velocity_bias_m_s: |[0.0, 8000.0, 0.0]| = 8e+03 m/s; expected less than the orbital "
      "speed (7697 m/s)"]),
    ("velocity-noise", ["navigation.velocity_noise_m_s=[1e4,0,0]"],
     ["navigation.velocity_noise_m_s", "expected less than the orbital speed"]),
    # 5,000 km below the surface, completed, exit 0
    ("perigee-without-drag", ["orbit.eccentricity=0.8"],
     ["orbit.radius_m (1 - orbit.eccentricity) = 6.728e+06 m x (1 - 0.8) = 1.3456e+06 m is 5033 km below the "
      "Earth's surface; expected more than the Earth's radius, 6378136.3 m"]),
    ("circular-orbit-inside-the-earth", ["orbit.radius_m=6.3e6"], ["orbit.radius_m", "78.14 km below the Earth's surface"]),
    ("perigee-with-drag", ["plant.forces.drag=true", "orbit.eccentricity=0.04"],
     ["orbit.eccentricity", "with drag, a perigee", "re-entry"]),
    # 99.9 % of the mass burnt, no word
    ("isp-burns-everything-in-a-step", ["actuator.isp_s=1e-300"],
     ["follower.1: actuator.isp_s = 1e-300 s burns 6.12e+297 kg in one control step at the thrust limit (6 N for "
      "0.01 s), more than its propellant (0.999 kg", "expected isp_s > 0.00612 s"]),
    ("isp-of-one-follower", ["follower.2.actuator.isp_s=0.001", "plant.thrust_limit_mode=norm"],
     ["follower.2: actuator.isp_s = 0.001 s", "(2 N for 0.01 s)", "expected isp_s > 0.00204 s"]),
    ("seed-negative", ["sim.seed=-1"], ["sim.seed", "greater than or equal to 0", "found -1"]),
    ("seed-beyond-toml", [f"sim.seed={2**63}"], ["sim.seed", "less than or equal to 9223372036854775807"]),
]


@pytest.mark.parametrize("overrides, must_contain", [c[1:] for c in PHYSICAL_BOUNDS], ids=[c[0] for c in PHYSICAL_BOUNDS])
def test_a_value_the_physics_refuses_is_refused_before_anything_starts(tmp_path, overrides, must_contain):
    from sff.scenarios.launch.launcher import run_scenario

    out = tmp_path / "out"
    with pytest.raises(ScenarioError) as info:
        run_scenario("paper", overrides, out, show_progress=False)
    message = str(info.value)
    assert len(message.splitlines()) == 1, message
    for text in must_contain:
        assert text in message, (text, message)
    assert not out.exists()  # nothing was prepared, nothing started


def test_a_bound_is_one_line_and_exit_2_from_the_command_line(tmp_path):
    out = tmp_path / "out"
    result = run_cli(["run", "paper", "--out", str(out), "--quiet", "--set", "orbit.eccentricity=0.8"], tmp_path)
    errors = [line for line in result.stderr.splitlines() if not line.startswith("sff: warning")]
    assert result.returncode == 2 and len(errors) == 1 and errors[0].startswith("sff: error: "), result.stderr
    assert "orbit.eccentricity" in errors[0] and "below the Earth's surface" in errors[0]
    assert not out.exists()


def test_an_orbit_just_above_the_surface_and_a_run_of_one_step_are_allowed():
    assert load_scenario("paper", ["orbit.radius_m=6378200"]).orbit.radius_m == 6378200.0
    assert load_scenario("paper", ["sim.duration_s=0.01"]).sim.steps == 1
    assert load_scenario("paper", ["sim.control_period_s=0.05", "sim.duration_s=0.05"]).sim.steps == 1
    assert load_scenario("paper", [f"sim.seed={2**63 - 1}"]).sim.seed == 2**63 - 1


def test_an_isp_that_runs_dry_within_the_run_is_a_warning_naming_the_step():
    """At the thrust limit (3 x 2 N) an Isp of 1 s burns 0.999 kg by step 164 of 6,000."""
    from sff.scenarios.spec.checks import scenario_warnings

    warnings = [w for w in scenario_warnings(load_scenario("paper", ["follower.2.actuator.isp_s=1"])) if "isp_s" in w]
    assert warnings == ["follower 2: actuator.isp_s = 1 s at the thrust limit (6 N) burns its 0.999 kg of propellant by "
                        "step 164 (t = 1.64 s) of the run's 6000; the plant then keeps the dry mass (0.1% of the true "
                        "mass)"]
    assert not [w for w in scenario_warnings(load_scenario("paper", ["actuator.isp_s=220"])) if "isp_s" in w]


@pytest.mark.parametrize("args, must_contain", [
    # 120 s of silent CPU, nothing written
    (["--samples", "1000000000", "--random", "sim.seed=int:1,5"],
     "--samples: expected 1 to 10,000 runs of each grid point, found 1,000,000,000"),
    # a numpy traceback
    (["--samples", "2", "--seed", "-1", "--random", "sim.seed=int:1,5"],
     "--seed: expected an integer from 0 to 2**63 - 1"),
    (["--samples", "2", "--seed", str(2**63), "--random", "sim.seed=int:1,5"], f"found {2**63}"),
    (["--grid", "sim.seed=" + ",".join(map(str, range(1, 101))), "--grid", "controller.rho=" +
      ",".join(map(str, range(1, 102)))], "sweep: 10,100 runs (grid points x --samples); expected at most 10,000"),
], ids=["samples", "seed-negative", "seed-too-large", "grid-times-samples"])
def test_a_sweep_beyond_its_bounds_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, must_contain):
    from sff.scenarios.cli import main

    out = tmp_path / "sweep"
    assert main(["sweep", "paper", "--out", str(out), "--quiet", *args]) == 2
    errors = capsys.readouterr().err.splitlines()
    assert len(errors) == 1 and errors[0].startswith("sff: error: ") and must_contain in errors[0], errors
    assert not out.exists()


@pytest.mark.parametrize("line, must_contain", [("samples = 20000", "samples: expected 1 to 10,000 runs"),
                                                ("samples = 2\nseed = -5", "seed: expected an integer from 0")])
def test_a_sweep_file_beyond_its_bounds_names_the_file_and_the_key(tmp_path, line, must_contain):
    from sff.scenarios.launch.sweep import read_sweep_file

    path = tmp_path / "mc.toml"
    path.write_text(f'scenario = "paper"\n{line}\n[random]\n"sim.seed" = "int:1,5"\n')
    with pytest.raises(ScenarioError, match=re.escape(f"{path}: {must_contain}")):
        read_sweep_file(str(path))


@pytest.mark.parametrize("overrides, message", [
    (["sim.duraton_s=3"], "paper (with --set): sim.duraton_s: unknown key (did you mean sim.duration_s?) (found 3)"),
    (["follower.2.mas_kg=2"], "follower.2.mas_kg: unknown key (did you mean follower.2.mass_kg?)"),
    (["simm.duration_s=3"], "simm: unknown key (did you mean sim?)"),
    (["follower.1.colour=red"], "follower.1.colour: unknown key (found 'red')"),  # nothing close: no guess
    (["sim.duration_s"], "--set 'sim.duration_s': expected KEY=VALUE in one word"),
])
def test_a_bad_key_is_named_as_given_with_the_closest_known_one_and_the_preset_by_its_name(overrides, message):
    with pytest.raises(ScenarioError) as error:
        load_scenario("paper", overrides)
    assert message in str(error.value) and "presets" not in str(error.value)


def test_a_misspelt_preset_and_an_empty_sweep_name_what_there_is():
    with pytest.raises(ScenarioError, match=r"papr: no such scenario file, and not a shipped preset \(did you mean paper\?\)"):
        load_scenario("papr")
    from sff.scenarios.launch.sweep import run_sweep

    with pytest.raises(ScenarioError, match=r"or name a sweep definition \(cnn-ablation, delay-margin, thrusters\)"):
        run_sweep("paper", [], [], Path("unused"))
    with pytest.raises(ScenarioError, match=r"paper \(with --grid point controller.kappa2=a\): controller.kappa2"):
        run_sweep("paper", ["controller.kappa2=a,b"], [], Path("unused"))
