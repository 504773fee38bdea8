"""Metrics (SPEC 8), the evaluation, the benchmarks and the demo pictures."""
