"""Benchmarks that print figures; see ``__main__``."""
