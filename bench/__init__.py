"""Benchmarks: plain scripts, single core, each printing a ratio against a plain-numpy baseline."""
