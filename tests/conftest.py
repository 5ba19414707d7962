"""Test-session set-up shared by every test."""

import os

os.environ.setdefault("PYTHONUNBUFFERED", "1")


def pytest_sessionstart(session):
    """Compile the numba kernels once, in this process, before any test starts processes that
    need them: the processes then load them from numba's on-disk cache instead of compiling
    four times at once (which on a fresh clone takes longer than a test should wait)."""
    from scenarios.loader import load_scenario
    from scenarios.model import build_controller, build_desired, build_dynamics
    from plant.stepper import PlantStepper

    for name in ("paper", "ring10"):
        scenario = load_scenario(name)
        for fid in scenario.follower_ids[:1]:
            build_controller(scenario, fid).warm_up()
        PlantStepper(build_dynamics(scenario), build_desired(scenario), 2.0, "per_axis").warm_up(len(scenario.follower))
