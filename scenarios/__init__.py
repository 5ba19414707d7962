"""Everything around the three roles (bus/, plant/, agents/): what a run is, how it is run, what it
left - and sff's command line (``sff.scenarios.cli``) and Python API (``sff.scenarios.api``, which
``import sff`` gives):

    spec/     the scenario: schema, loader, formations, the paper's checks, presets, sweep definitions
    launch/   a run's processes (launcher), sweeps, the in-process reference
    report/   figures; reading a (possibly damaged) run directory
    ops/      certificates and configs for a deployment; watching a live run
    bench/    benchmarks: speed, trust under stress, memory over a long run

    import sff
    run = sff.run("paper", overrides={"sim.duration_s": 20}); run.dataset; run.summary
    sff.open_run("runs/..."); sff.sweep("paper", {"controller.kappa1": [2, 10]})

The API is imported on first use, so that the processes (which import this package for the
command line) load nothing they do not need.
"""

if __name__ != "sff.scenarios":  # the repository's folder imported as a top-level package of its own
    raise ImportError(f"{__name__} is not sff's: its scenarios/ is sff.scenarios (import sff)")


_API = ("Run", "RunDataError", "ScenarioError", "SffError", "open_run", "run", "sweep")


def __getattr__(name: str):
    if name in _API:
        from sff.scenarios import api

        return getattr(api, name)
    raise AttributeError(f"module 'sff.scenarios' has no attribute {name!r}")


__all__ = list(_API)
