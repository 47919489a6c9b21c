"""Benchmarks: single-core timings with a numpy baseline measured in the same run (python -m bench.<name>)."""
