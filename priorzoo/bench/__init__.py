"""Benchmark harness: suites, the results store, executors."""
