"""Scenarios, the launcher and the command line - and sff's Python API (``scenarios.api``):

    import scenarios as sff
    run = sff.run("paper", ["sim.duration_s=20"]); run.dataset; run.summary
    sff.open_run("runs/..."); sff.sweep("paper", {"controller.kappa1": [2, 10]})

The API is imported on first use, so that the processes (which import this package for the
command line) load nothing they do not need.
"""

_API = ("Run", "RunDataError", "ScenarioError", "SffError", "open_run", "run", "sweep")


def __getattr__(name: str):
    if name in _API:
        from scenarios import api

        return getattr(api, name)
    raise AttributeError(f"module 'scenarios' has no attribute {name!r}")


__all__ = list(_API)
