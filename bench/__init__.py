"""Benchmarks: ``python -m bench.<name>``; each writes docs/<name>.md."""
