"""sff.bus: see the sff package."""

if __name__ != "sff.bus":  # the repository's folder imported as a top-level package of its own
    raise ImportError(f"{__name__} is not sff's: its bus/ is sff.bus (import sff)")
