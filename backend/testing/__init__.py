"""Fault injectors and harnesses shared by the tests and the benchmarks (not used by the server)."""
