"""Benchmarks: each prints a table and writes JSON with --json; run as ``python -m benchmarks.<name>``."""
