"""Benchmarks: one script per hot path; each prints a table and appends it to docs/benchmarks.md."""
