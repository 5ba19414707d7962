"""Reading what a run left: its figures, and a run directory that may be damaged."""
