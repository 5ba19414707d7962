"""The plant: the spacecraft's dynamics, integrated in lockstep with the agents, and the record.

Its numeric kernels are compiled by numba and cached on disk beside their sources. numba checks
only the cached function's own file, not the files of the functions it calls, so a kernel of
``plant.stepper`` would keep running an older ``plant.inertial`` after an update that changed
only the latter. The modules with compiled kernels therefore call ``check_numba_cache`` on import:
it compares a digest of all the plant's sources with the one the cache was built from, and drops
the cache when they differ. (Not here: an agent imports ``plant.desired`` and nothing compiled.)
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

NUMERIC_SOURCES_STAMP = "numba-sources.sha256"


def sources_digest(package_dir: Path) -> str:
    """The digest of a package's sources that its numba cache was built from."""
    import hashlib

    return hashlib.sha256(b"".join(p.read_bytes() for p in sorted(package_dir.glob("*.py")))).hexdigest()


def drop_stale_numba_cache(package_dir: Path) -> bool:
    """Remove the numba cache of ``package_dir`` if its sources changed since it was built; returns
    whether it did. (A read-only install keeps no cache there: nothing to do.)"""
    digest = sources_digest(package_dir)
    cache = package_dir / "__pycache__"
    stamp = cache / NUMERIC_SOURCES_STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        for path in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            path.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        return False
    return True


_checked = False


def check_numba_cache() -> None:
    """Once per process, before the first compiled kernel loads: drop a cache built from other sources."""
    global _checked
    if not _checked:
        _checked = True
        drop_stale_numba_cache(Path(__file__).parent)


def numeric_core_is_cached(inertial: bool = False) -> bool:
    """Whether numba's cache holds the compiled step (relative or inertial), read from the files
    numba keeps beside ``plant/stepper.py`` without importing numba (a second of ``sff run``'s
    start-up, before the plant can start): the index of the step, newer than its source, and built
    from the current sources (``check_numba_cache`` would drop it otherwise). Where numba keeps its
    cache elsewhere (NUMBA_CACHE_DIR, a read-only install) numba itself is asked."""
    package_dir = Path(__file__).parent
    cache = package_dir / "__pycache__"
    if os.environ.get("NUMBA_CACHE_DIR") or not os.access(cache if cache.is_dir() else package_dir, os.W_OK):
        from sff.plant.stepper import numeric_core_is_cached as ask_numba

        return ask_numba(inertial)
    kernel = "_inertial_plant_step" if inertial else "_plant_step"
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    try:
        source_mtime = (package_dir / "stepper.py").stat().st_mtime
        fresh = any(index.stat().st_mtime >= source_mtime for index in cache.glob(f"stepper.{kernel}-*.{tag}*.nbi"))
        return fresh and (cache / NUMERIC_SOURCES_STAMP).read_text() == sources_digest(package_dir)
    except OSError:
        return False


if __name__ != "sff.plant":  # the repository's folder imported as a top-level package of its own
    raise ImportError(f"{__name__} is not sff's: its plant/ is sff.plant (import sff)")
