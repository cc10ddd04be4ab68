"""Progress lines on stderr (rays/s, ETA), only for people: off when quiet or not a terminal.

AOBAKE_PROGRESS=1 forces them on (CI logs), AOBAKE_PROGRESS=0 off.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager


class Progress:
    """Thread-safe progress reporter for long stages."""

    def __init__(self, enabled: bool | None = None, stream=None):
        self.stream = stream or sys.stderr
        forced = os.environ.get("AOBAKE_PROGRESS")
        if enabled is None and forced in ("0", "1"):
            enabled = forced == "1"
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._lock = threading.Lock()
        self._last = 0.0

    def note(self, message: str) -> None:
        if self.enabled:
            print(f"aobake: {message}", file=self.stream, flush=True)

    def start(self, label: str, total: int, unit: str = "rays") -> None:
        self.label, self.total, self.unit = label, max(1, total), unit
        self.done = 0
        self.t0 = time.perf_counter()

    def advance(self, n: int) -> None:
        with self._lock:
            self.done += n
            now = time.perf_counter()
            if not self.enabled or (now - self._last < 0.25 and self.done < self.total):
                return
            self._last = now
            elapsed = max(now - self.t0, 1e-9)
            rate = self.done / elapsed
            eta = (self.total - self.done) / rate if rate > 0 else 0.0
            shown, prefix = (rate / 1e6, "M") if rate >= 1e5 else ((rate / 1e3, "k") if rate >= 100 else (rate, ""))
            self.stream.write(f"\r{self.label}: {100 * self.done / self.total:5.1f}%  "
                              f"{shown:6.2f} {prefix}{self.unit}/s  ETA {eta:5.1f} s ")
            self.stream.flush()

    def finish(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


NULL_PROGRESS = Progress(enabled=False)  # the default of every function that reports progress


class Stopwatch:
    """Stage timings: `with watch("unwrap"): ...` adds the stage's wall seconds to watch.seconds."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t0
