"""sff: a distributed test bench for spacecraft formation flying.

    import sff
    run = sff.run("paper", {"sim.duration_s": 20})     # a plant and three follower processes over Zenoh
    run.dataset.q.sel(follower=2)                        # xarray, SI units
    sff.open_run("runs/paper-..."); sff.sweep("paper", {"controller.kappa1": [2, 10]})

The parts, each a package of its own: ``sff.bus`` (Zenoh sessions, the protocol table, messages,
network emulation), ``sff.plant`` (the dynamics and the lockstep clock), ``sff.agents`` (the
NFTSM-CNN law and the follower process), ``sff.scenarios`` (scenarios, the launcher, sweeps,
figures, the command line). The API is imported on first use, so that the processes, which import
this package for the command line, load nothing they do not need.
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent
if not (_HERE / "bus").is_dir() and (_HERE.parent / "bus" / "__init__.py").is_file():
    # A checkout: the parts are the repository's top-level folders (installed, they are inside sff/).
    __path__.append(str(_HERE.parent))  # noqa: F821 - a package's __path__

_API = ("Run", "RunDataError", "ScenarioError", "SffError", "open_run", "run", "sweep")


def __getattr__(name: str):
    if name in _API:
        from sff.scenarios import api

        return getattr(api, name)
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("sff")
        except PackageNotFoundError:  # a checkout that was never installed
            return "0+unknown"
    raise AttributeError(f"module 'sff' has no attribute {name!r}")


__all__ = [*_API, "__version__"]
