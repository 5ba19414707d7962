"""Reading a run directory that may be damaged - cut short by a full disk or a kill, edited by
hand - with one line naming the file and what is wrong (``RunDataError``) instead of a traceback
from h5py or json. Used by ``sff plot``, ``sff compare`` and the Python API's ``Run``."""

from __future__ import annotations

import contextlib
import json
import re
from pathlib import Path

from sff.scenarios.spec.loader import RunDataError


def results_file(run_dir: Path) -> Path:
    """run_dir/results.h5, checked to open as HDF5 (the journal of an interrupted plant aside)."""
    import h5py

    from sff.bus.files import not_a_regular_file

    path = Path(run_dir) / "results.h5"
    why = "no such file" if not path.exists() else not_a_regular_file(path)
    if why is not None:
        raise RunDataError(f"{path}: {why} (is {run_dir} a run directory?)")
    try:
        with h5py.File(path, "r") as f:
            if "t" not in f:
                raise RunDataError(f"{path}: an HDF5 file without the run's datasets (t, q, v, ...): not sff's results")
    except OSError as error:
        if "unable to lock file" in str(error) or "file locking" in str(error):
            raise RunDataError(f"{path}: open for writing by a plant that is still running (read it when the run has "
                               f"ended)") from None
        journal = path.with_name(path.name + ".journal")
        kept = (f"; its journal ({journal.name}) holds {journal.stat().st_size:,} bytes of the last block, which "
                f"cannot be appended to a damaged file" if journal.is_file() else "")
        cut = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", str(error))
        what = (f"truncated at byte {int(cut[1]):,} of {int(cut[2]):,}" if cut else
                f"{path.stat().st_size:,} bytes, damaged: {str(error).split(' (')[0]}")
        raise RunDataError(f"{path}: cannot be read as HDF5 ({what}){kept}") from None
    return path


def read_summary(run_dir: Path) -> dict:
    """run_dir/summary.json as a dict ({} when the run wrote none yet)."""
    path = Path(run_dir) / "summary.json"
    if not path.exists():
        return {}
    try:
        summary = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise RunDataError(f"{path}: not a run's summary ({type(error).__name__}: {str(error)[:80]})") from None
    if not isinstance(summary, dict):
        raise RunDataError(f"{path}: not a run's summary (a JSON {type(summary).__name__}, not an object)")
    return summary


def read_links(results) -> dict[tuple[int, int], dict]:
    """results.h5's table of links (``plant.links``; a path or an open h5py.File) split per link,
    in (from, to) order: {(from, to): {"from", "to", "duplicates_discarded", "out_of_order" (ints),
    and each series of plant.links.MESSAGE_SERIES and DELIVERY_SERIES as an array, in the order
    measured}} ({} for a run without links)."""
    import h5py

    from sff.plant.links import GROUP, INDEX, LINK_FIELDS, SERIES, split_by_link

    with contextlib.nullcontext(results) if isinstance(results, h5py.File) else h5py.File(results, "r") as f:
        if GROUP not in f:
            return {}
        g = f[GROUP]
        table = {name: g[name][:] for name in LINK_FIELDS}
        columns = {dim: {name: g[name][:] for name in series} for dim, series in SERIES.items()}
    rows = {dim: split_by_link(cols[INDEX[dim]]) for dim, cols in columns.items()}
    links = {}
    for k in sorted(range(len(table["from"])), key=lambda k: (table["from"][k], table["to"][k])):
        link = {name: int(table[name][k]) for name in LINK_FIELDS}
        for dim, cols in columns.items():
            mine = rows[dim](k)
            link.update({name: values[mine] for name, values in cols.items() if name != INDEX[dim]})
        links[(link["from"], link["to"])] = link
    return links


NO_LINKS = "none (no follower of this run has a neighbour, or it did not finish)"


def _link_pairs(run_dir: Path) -> tuple[Path, list[tuple[int, int]] | None]:
    """results.h5 and its links' (from, to) along /links/link (None: no /links)."""
    import h5py

    from sff.plant.links import GROUP

    path = results_file(run_dir)
    with h5py.File(path, "r") as f:
        if GROUP not in f:
            return path, None
        return path, list(zip(f[GROUP]["from"][:].tolist(), f[GROUP]["to"][:].tolist()))


def links_group(run_dir: Path) -> str:
    """The HDF5 group of results.h5's links, checked to be there."""
    from sff.plant.links import GROUP

    path, pairs = _link_pairs(run_dir)
    if pairs is None:
        raise RunDataError(f"{path}: no links recorded; links: {NO_LINKS}")
    return GROUP


def link_index(run_dir: Path, sender: int, receiver: int) -> int:
    """The index along results.h5's /links/link of the link sender -> receiver, checked to be there."""
    path, pairs = _link_pairs(run_dir)
    if (sender, receiver) not in (pairs or []):
        listed = sorted(pairs or [])
        have = ", ".join(f"{a}-{b}" for a, b in listed[:20]) + (f", ... ({len(listed)} links)" if len(listed) > 20 else "")
        raise RunDataError(f"{path}: no link {sender} -> {receiver} recorded; links: {have or NO_LINKS}")
    return pairs.index((sender, receiver))


# Not what tells runs apart: how they were run and recorded, and their length (the time axis shows it).
IGNORED_IN_LABEL = ("label", "processes.", "bus.", "plant.record_flush_steps", "plant.link_report_steps", "name",
                    "sim.duration_s", "faults")  # the faults are marked on the figures' time axes, and counted in the label
LABEL_KEYS_SHOWN = 4


def run_label(run_dir: Path) -> str | None:
    """How a run's figures name it: its scenario, its law and - for a shipped preset - the keys its
    resolved scenario sets otherwise than the preset does (``paper, nftsm-cnn, plant.forces.j2=true``),
    so that runs of one preset with different overrides can be told apart. Keys that do not change
    the physics (processes, bus, recording) are left out. None without a readable scenario.toml."""
    import tomllib

    from sff.scenarios.spec.loader import ScenarioError, dump_scenario, load_scenario, preset_names

    try:
        ran = tomllib.loads((Path(run_dir) / "scenario.toml").read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    if str(ran.get("label") or "").strip():  # the run's own label (sff run --label) says it all
        return str(ran["label"]).strip()
    name = str(ran.get("name", Path(run_dir).name))
    parts = [name, str(ran.get("controller", {}).get("law", "?"))]
    if name in preset_names():
        try:
            preset = tomllib.loads(dump_scenario(load_scenario(name)))
        except ScenarioError:
            preset = {}
        ours, theirs = _flat(ran), _flat(preset)
        ignored = IGNORED_IN_LABEL
        followers = len(ran.get("follower") or [])
        if followers != len(preset.get("follower") or []):  # another formation: its size says it, not 6,000 keys
            ignored += ("follower", "graph")
            parts.append(f"{followers} followers")
        changed = [f"{k}={_short(v)}" for k, v in ours.items() if theirs.get(k) != v and not k.startswith(ignored)]
        changed += [f"{k} unset" for k in theirs if k not in ours and not k.startswith(ignored)]
        if len(changed) > LABEL_KEYS_SHOWN:
            changed[LABEL_KEYS_SHOWN:] = [f"+{len(changed) - LABEL_KEYS_SHOWN} more"]
        parts += changed
    faults = len(ran.get("faults") or [])
    if faults:
        parts.append(f"{faults} scheduled fault{'s' if faults > 1 else ''}")
    return ", ".join(parts)


def _flat(data, prefix: str = "") -> dict:
    """A TOML table as dotted keys; an array of tables by its items' ids (``follower.2.mass_kg``) or indices."""
    flat = {}
    if isinstance(data, dict):
        for key, value in data.items():
            flat.update(_flat(value, f"{prefix}{key}."))
    elif isinstance(data, list) and data and all(isinstance(item, dict) for item in data):
        for n, item in enumerate(data):
            flat.update(_flat(item, f"{prefix}{item.get('id', n)}."))
    else:
        flat[prefix[:-1]] = data
    return flat


def _short(value) -> str:
    text = str(value).lower() if isinstance(value, bool) else f"{value:g}" if isinstance(value, float) else str(value)
    return text if len(text) <= 24 else text[:21] + "..."
