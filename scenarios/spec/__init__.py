"""What a run is: the scenario schema, the loader (presets, --set, [formation]), formation
generation, the start-up checks of the paper's conditions, the views the roles are built from, and
the shipped presets and sweep definitions."""
