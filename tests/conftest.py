"""Test-session set-up shared by every test."""

import os

os.environ.setdefault("PYTHONUNBUFFERED", "1")


def pytest_sessionstart(session):
    """Compile the plant's numba kernels once, in this process, before any test starts processes
    that need them: the plants then load them from numba's on-disk cache instead of compiling
    several at once (which on a fresh clone takes longer than a test should wait)."""
    from sff.plant.core import PlantCore
    from sff.scenarios.spec.loader import load_scenario
    from sff.scenarios.spec.model import plant_settings

    for name in ("paper", "ring10"):
        PlantCore(plant_settings(load_scenario(name))).warm_up()


SLOW_TIERS = {"integration", "faults", "multihost"}  # tests that start OS processes over real Zenoh sessions
SLOW_MODULES = {"test_figures.py", "test_sweep_figures.py"}  # simulates and renders PNGs (a few seconds each)


def pytest_collection_modifyitems(config, items):
    """The tiers: everything outside tests/unit, and the figure tests, is ``slow`` (``pytest -m
    "not slow"`` is the sub-minute tier for development); tests/multihost also ``netns``."""
    import pytest

    for item in items:
        parts = set(item.path.parts)
        if parts & SLOW_TIERS or item.path.name in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
        if "multihost" in parts:
            item.add_marker(pytest.mark.netns)
