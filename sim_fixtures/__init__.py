"""Fixtures for tests and benchmarks: real maps with provenance, synthetic maps and their generator."""
