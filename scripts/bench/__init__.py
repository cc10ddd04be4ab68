"""Benchmarks: `python -m scripts.bench.NAME [--smoke]`; shared set-up in _bench."""
