"""Load, override (--set) and validate scenario files; write the resolved scenario.

Every failure raises ``ScenarioError`` whose message names the file, the key, what was
expected and what was found; the command line prints it and exits with code 2.
"""

from __future__ import annotations

import difflib
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from sff.scenarios.spec.schema import Scenario


class SffError(Exception):
    """What sff refuses or cannot read, as one type for Python callers; the message is one line."""


class ScenarioError(SffError):
    """A scenario (file, preset name or --set override) that cannot be used: bad input (exit 2)."""


class RunDataError(SffError):
    """A run directory whose files cannot be read as they should (truncated, not JSON, missing
    what was asked for): exit 1, the message names the file and what is wrong with it."""


def preset_names() -> list[str]:
    """Names of the scenarios shipped inside the package."""
    return sorted(p.name[:-5] for p in resources.files("sff.scenarios.spec.presets").iterdir() if p.name.endswith(".toml"))


def resolve_path(ref: str | Path) -> Path:
    """A scenario reference is a path to a TOML file or the name of a shipped preset."""
    path = Path(ref)
    if path.is_file():
        return path
    name = str(ref).removesuffix(".toml")
    if name in preset_names():
        return Path(str(resources.files("sff.scenarios.spec.presets") / f"{name}.toml"))
    if path.exists():
        raise ScenarioError(f"{path}: not a file")
    raise ScenarioError(f"{ref}: no such scenario file, and not a shipped preset{did_you_mean(name, preset_names())} "
                        f"({', '.join(preset_names())})")


def did_you_mean(given: str, known) -> str:
    """' (did you mean X?)' for the known name closest to ``given``, or '' when none is close."""
    close = difflib.get_close_matches(given, list(known), n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


def scenario_label(ref: str | Path, path: Path) -> str:
    """How messages name a scenario: a shipped preset by its name, a file by its path."""
    return str(ref).removesuffix(".toml") if not Path(ref).is_file() else str(path)


def parse_override(text: str) -> tuple[list[str], Any]:
    """KEY=VALUE with a dotted TOML path; VALUE is read as a TOML value, or else as a string."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected KEY=VALUE in one word, e.g. sim.duration_s=30 (a value given "
                            f"apart, `--set KEY VALUE`, is read as the scenario)")
    key, _, raw = text.partition("=")
    key = key.strip()
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise ScenarioError(f"--set {text!r}: expected a dotted key such as sim.duration_s, found {key!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    except RecursionError:
        raise ScenarioError(f"--set {text!r}: the value is nested too deeply") from None
    return parts, value


def apply_override(data: dict, parts: list[str], value: Any, origin: str) -> None:
    """Set data[parts] = value. A number after ``follower`` is a follower's id (``follower.1.mass_kg``
    is follower 1's, as in faults, logs and links); in other arrays of tables, an index from 0."""
    node: Any = data
    for depth, part in enumerate(parts[:-1]):
        where = ".".join(parts[: depth + 1])
        if isinstance(node, list):
            node = _list_item(node, part, where, origin)
        elif isinstance(node, dict):
            if part not in node or not isinstance(node[part], (dict, list)):
                node[part] = {}
            node = node[part]
        else:
            raise ScenarioError(f"{origin}: {where} is a value, not a table")
    last = parts[-1]
    if isinstance(node, list):
        index = _index(node, last, ".".join(parts), origin)
        node[index] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ScenarioError(f"{origin}: {'.'.join(parts[:-1])} is a value, not a table")


def _index(items: list, part: str, where: str, origin: str) -> int:
    ids = _ids(items)
    if ids is not None:  # [[follower]]: by id
        number = int(part) if part.isascii() and part.isdigit() else None
        if number not in ids:
            start = " (follower ids start at 1)" if number == 0 else ""
            raise ScenarioError(f"{origin}: {where}: expected a follower id ({_id_list(ids)}), found {part!r}{start}")
        return ids.index(number)
    if not (part.isascii() and part.isdigit()) or int(part) >= len(items):
        raise ScenarioError(f"{origin}: {where}: expected an index 0..{len(items) - 1}, found {part!r}")
    return int(part)


def _ids(items: list) -> list[int] | None:
    """The ids of an array of tables that has them ([[follower]]), in order; None for any other array."""
    if items and all(isinstance(item, dict) and isinstance(item.get("id"), int) for item in items):
        return [item["id"] for item in items]
    return None


def _id_list(ids: list[int]) -> str:
    return ", ".join(map(str, ids)) if len(ids) <= 6 else f"{ids[0]}..{ids[-1]}"


def _list_item(items: list, part: str, where: str, origin: str) -> Any:
    return items[_index(items, part, where, origin)]


def format_validation_error(origin: str, error: ValidationError, data: dict | None = None) -> str:
    """One line per error, naming its key as a user writes it: a follower by its id (``follower.2.mass_kg``)."""
    lines = []
    for e in error.errors(include_url=False):
        loc = ".".join(str(p) for p in _by_id(e["loc"], data)) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            lines.append(f"{origin}: {loc}: unknown key{_closest_key(loc)} (found {e['input']!r})")
            continue
        if e["type"] == "missing":
            lines.append(f"{origin}: {loc}: required key is missing")
            continue
        msg = msg.removeprefix("Value error, ")
        found = e.get("input")
        found_text = "" if isinstance(found, dict) else f" (found {found!r})"
        lines.append(f"{origin}: {loc}: {msg}{found_text}")
    return "\n".join(lines)


def scenario_keys() -> list[str]:
    """Every key a scenario may hold, dotted (an array of tables' items as ``follower.ID``)."""
    from pydantic import BaseModel

    from sff.scenarios.spec.schema import Scenario

    def keys(model, prefix: str) -> list[str]:
        found = []
        for name, field in model.model_fields.items():
            key = f"{prefix}{field.alias or name}"
            annotation = field.annotation
            inner = [a for a in getattr(annotation, "__args__", ()) if isinstance(a, type) and issubclass(a, BaseModel)]
            if isinstance(annotation, type) and issubclass(annotation, BaseModel):
                found += keys(annotation, f"{key}.")
            elif inner:
                found += keys(inner[0], f"{key}.ID." if key in ("follower", "faults") else f"{key}.")
            else:
                found.append(key)
        return found

    return keys(Scenario, "")


def _closest_key(loc: str) -> str:
    """' (did you mean K?)' for the known key beside an unknown one (same table) whose name is closest."""
    prefix, _, leaf = loc.rpartition(".")
    generic = _generic(prefix)
    paths = {".".join(k.split(".")[:n]) for k in scenario_keys() for n in range(1, k.count(".") + 2)}
    siblings = [p.rpartition(".")[2] for p in paths if p.rpartition(".")[0] == generic]
    hint = did_you_mean(leaf, siblings)
    return hint.replace("mean ", f"mean {prefix}.") if hint and prefix else hint


def _generic(loc: str) -> str:
    """A key as ``scenario_keys`` writes it: a follower's id (or an item's index) as ID."""
    return re.sub(r"\.\d+(?=\.|$)", ".ID", loc)


def _by_id(loc: tuple, data: dict | None) -> tuple:
    """A validation error's location with a follower's list index replaced by its id."""
    followers = data.get("follower") if isinstance(data, dict) else None
    if len(loc) >= 2 and loc[0] == "follower" and isinstance(loc[1], int) and isinstance(followers, list):
        ids = _ids(followers)
        if ids is not None and loc[1] < len(ids):
            return ("follower", ids[loc[1]], *loc[2:])
    return loc


MAX_NESTING = 8  # a scenario's deepest key is three tables down (network.link.delay.kind)


def _check_nesting(data, origin: str) -> None:
    """Refuse absurdly nested input before validating it (the validator recurses)."""
    stack = [(data, 0, "")]
    while stack:
        value, depth, path = stack.pop()
        if depth > MAX_NESTING:
            raise ScenarioError(f"{origin}: {path[:80]}...: nested more than {MAX_NESTING} levels deep; no scenario "
                                f"key is")
        if isinstance(value, dict):
            stack.extend((v, depth + 1, f"{path}.{k}" if path else str(k)) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, depth + 1, f"{path}[{n}]") for n, v in enumerate(value))


def validate(data: dict, origin: str) -> Scenario:
    _check_nesting(data, origin)
    expand_formation(data, origin)
    try:
        return Scenario.model_validate(data)
    except ValidationError as error:
        raise ScenarioError(format_validation_error(origin, error, data)) from None


def expand_formation(data: dict, origin: str) -> None:
    """A [formation] table becomes [[follower]] blocks and graph.adjacency (scenarios.spec.formation)."""
    if not isinstance(data, dict) or "formation" not in data:
        return
    from sff.scenarios.spec.formation import Formation, expand

    table = data["formation"]
    if not isinstance(table, dict):
        raise ScenarioError(f"{origin}: formation: expected a table, found {table!r:.60}")
    graph = data.get("graph")
    if "follower" in data or (isinstance(graph, dict) and "adjacency" in graph):
        raise ScenarioError(f"{origin}: formation: give either [formation] or [[follower]] with graph.adjacency, not both")
    _check_orbit(data.get("orbit", {}), origin)  # the formation's desired motion needs a valid orbit
    try:
        formation = Formation.model_validate(table)
    except ValidationError as error:
        text = format_validation_error(origin, error)
        text = text.replace(f"{origin}: ", f"{origin}: formation.").replace("formation.(top level)", "formation")
        raise ScenarioError(text) from None
    expand(data, formation)


def _check_orbit(orbit, origin: str) -> None:
    """The [orbit] table alone, with the scenario's own messages (before a formation is expanded on it)."""
    from sff.scenarios.spec.schema import Orbit

    try:
        Orbit.model_validate(orbit)
    except ValidationError as error:
        text = format_validation_error(origin, error)
        raise ScenarioError(text.replace(f"{origin}: ", f"{origin}: orbit.").replace("orbit.(top level)", "orbit")) \
            from None


def read_toml(path: Path) -> dict:
    from sff.bus.files import not_a_regular_file

    why = not_a_regular_file(path)
    if why is not None:
        raise ScenarioError(f"{path}: {why}")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read ({error.strerror})") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not UTF-8 text") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: TOML syntax error: {error}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: TOML nested too deeply") from None


def inline_traces(data: dict, base_dir: Path, origin: str) -> None:
    """Read every delay trace file (relative to the scenario's folder) into times_s/delays_s."""
    from sff.bus.network import read_trace

    network = data.get("network")
    if not isinstance(network, dict):
        return
    default = network.get("default")
    places = [("network.default.delay", default.get("delay") if isinstance(default, dict) else None)]
    links = network.get("link")
    if isinstance(links, list):
        places += [(f"network.link.{k}.delay", link.get("delay")) for k, link in enumerate(links) if isinstance(link, dict)]
    for where, delay in places:
        if not (isinstance(delay, dict) and delay.get("kind") == "trace" and "file" in delay and "times_s" not in delay):
            continue
        if not isinstance(delay["file"], str):
            raise ScenarioError(f"{origin}: {where}.file: expected a path, found {delay['file']!r}")
        path = Path(delay["file"])
        path = path if path.is_absolute() else base_dir / path
        from sff.bus.files import not_a_regular_file

        why = not_a_regular_file(path)
        if why is not None:
            raise ScenarioError(f"{origin}: {where}.file: {path}: {why}")
        try:
            times, delays = read_trace(path)
        except ValueError as error:
            raise ScenarioError(f"{origin}: {where}.file: {error}") from None
        delay["times_s"], delay["delays_s"] = times.tolist(), delays.tolist()


_NUMBER = r"\d+(?:\.\d*)?(?:[eE][+-]?\d+)?"
FAULT_SYNTAX = re.compile(
    rf"^(?P<kind>kill|freeze|restart):(?P<follower>\d+)@(?P<at>{_NUMBER})(?:-(?P<until>{_NUMBER}))?$"
    rf"|^(?P<plant>kill_plant)@(?P<plant_at>{_NUMBER})$"
)


def parse_fault(text: str) -> dict:
    """--fault KIND:FOLLOWER@T (kill, restart), freeze:FOLLOWER@T1-T2, kill_plant@T."""
    m = FAULT_SYNTAX.match(text.strip())
    try:
        if m and m["plant"]:
            return {"kind": "kill_plant", "at_s": float(m["plant_at"])}
        if m:
            fault = {"kind": m["kind"], "follower": int(m["follower"]), "at_s": float(m["at"])}
            if m["until"] is not None:
                fault["until_s"] = float(m["until"])
            return fault
    except ValueError:
        pass
    raise ScenarioError(
        f"--fault {text!r}: expected kill:ID@T, restart:ID@T, freeze:ID@T1-T2 or kill_plant@T (T in seconds of sim time)"
    )


def load_scenario(ref: str | Path, overrides: list[str] | None = None, faults: list[str] | None = None) -> Scenario:
    """Read a scenario file or preset, apply --set overrides and --fault additions, read trace
    files, validate."""
    parsed = [(text, *parse_override(text)) for text in overrides or []]  # a bad --set first: it may have eaten the scenario
    path = resolve_path(ref)
    data = read_toml(path)
    label = scenario_label(ref, path)
    origin = label
    for text, parts, value in parsed:
        apply_override(data, parts, value, f"--set {text}")
        origin = f"{label} (with --set)"
    if faults:
        if not isinstance(data.get("faults", []), list):
            raise ScenarioError(f"{origin}: faults: expected an array of tables")
        data["faults"] = list(data.get("faults", [])) + [parse_fault(text) for text in faults]
        origin = f"{label} (with --fault)"
    inline_traces(data, path.parent, origin)
    return validate(data, origin)


def load_scenario_text(text: str, origin: str) -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{origin}: TOML syntax error: {error}") from None
    except RecursionError:
        raise ScenarioError(f"{origin}: TOML nested too deeply") from None
    return validate(data, origin)


def dump_scenario(scenario: Scenario) -> str:
    """The fully resolved scenario as TOML (defaults filled in; absent optional keys omitted)."""
    return tomli_w.dumps(scenario.model_dump(mode="json", exclude_none=True, by_alias=True))
