"""Developer tools: `python -m scripts.dev.NAME`."""
