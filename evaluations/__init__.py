"""Shipped evaluations: Monte-Carlo studies against ground truth (python -m evaluations.<name>)."""
