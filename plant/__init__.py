"""The plant: the spacecraft's dynamics, integrated in lockstep with the agents, and the record.

Its numeric kernels are compiled by numba and cached on disk beside their sources. numba checks
only the cached function's own file, not the files of the functions it calls, so a kernel of
``plant.stepper`` would keep running an older ``plant.inertial`` after an update that changed
only the latter. The modules with compiled kernels therefore call ``check_numba_cache`` on import:
it compares a digest of all the plant's sources with the one the cache was built from, and drops
the cache when they differ. (Not here: an agent imports ``plant.desired`` and nothing compiled.)
"""

from __future__ import annotations

from pathlib import Path

NUMERIC_SOURCES_STAMP = "numba-sources.sha256"


def drop_stale_numba_cache(package_dir: Path) -> bool:
    """Remove the numba cache of ``package_dir`` if its sources changed since it was built; returns
    whether it did. (A read-only install keeps no cache there: nothing to do.)"""
    import hashlib

    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(package_dir.glob("*.py")))).hexdigest()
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


if __name__ != "sff.plant":  # the repository's folder imported as a top-level package of its own
    raise ImportError(f"{__name__} is not sff's: its plant/ is sff.plant (import sff)")
