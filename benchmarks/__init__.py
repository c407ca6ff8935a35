"""Benchmarks that print tables: `trajlib bench [NAME ...]` or `python -m benchmarks`."""
