"""beaconloc benchmarks: plain Python scripts, single core, each printing a ratio against a numpy baseline."""
