"""sff.agents: see the sff package."""

if __name__ != "sff.agents":  # the repository's folder imported as a top-level package of its own
    raise ImportError(f"{__name__} is not sff's: its agents/ is sff.agents (import sff)")
