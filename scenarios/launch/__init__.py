"""Running a scenario: the launcher (the plant and agent processes of one run, its faults, its
run directory), sweeps of many runs, and the in-process reference every run must equal."""
