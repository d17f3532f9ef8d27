"""Benchmarks behind `cellctl bench`: they print figures, never a verdict."""
