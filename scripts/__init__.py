"""aobake's scripts: bench/ (benchmarks), dev/ (developer tools), tools/ (user tools).

Run from the repository root as modules: `.venv/bin/python -m scripts.bench.NAME`.
"""
