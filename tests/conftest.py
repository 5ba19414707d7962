"""Test-session set-up shared by every test."""

import os

os.environ.setdefault("PYTHONUNBUFFERED", "1")


def pytest_sessionstart(session):
    """Compile the plant's numba kernels once, in this process, before any test starts processes
    that need them: the plants then load them from numba's on-disk cache instead of compiling
    several at once (which on a fresh clone takes longer than a test should wait)."""
    from plant.core import PlantCore
    from scenarios.loader import load_scenario

    for name in ("paper", "ring10"):
        PlantCore(load_scenario(name)).warm_up()
