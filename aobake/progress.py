"""Progress of long stages on stderr (rate, elapsed, ETA), only for people: off when quiet or not
a terminal.

On a terminal the bars are drawn by rich (imported only then): one line per stage, and an
overall line over a batch's assets or a bake's keyframes with its own ETA. AOBAKE_PROGRESS=1
forces progress on where stderr is not a terminal (CI logs): plain lines, one when a stage
starts, one every LOG_INTERVAL seconds and one when it ends. AOBAKE_PROGRESS=0 turns it off.

The API is the same in every mode: `start(label, total, unit)`, `advance(n)` (thread-safe),
`finish()`, or `with progress.stage(label, total, unit):`; a total of None is a stage whose
length is unknown (elapsed time only); `overall(label, total, unit)` ... `overall_advance()`,
`overall_finish()` frame several stages.
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

LOG_INTERVAL = 5.0  # seconds between the plain lines of a forced progress log


def si_rate(rate: float, unit: str) -> str:
    """'8.12 Mrays/s', '412 lights/s': a rate with an SI prefix."""
    for factor, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if rate >= factor:
            return f"{rate / factor:.2f} {prefix}{unit}/s"
    return f"{rate:.3g} {unit}/s"


def clock(seconds: float | None) -> str:
    """'1:05', '0:07', '2:03:10' (h:mm:ss from an hour), '?' when unknown."""
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """Thread-safe progress reporter for long stages (see the module docstring)."""

    def __init__(self, enabled: bool | None = None, stream=None):
        self.stream = stream or sys.stderr
        forced = os.environ.get("AOBAKE_PROGRESS")
        if enabled is None and forced in ("0", "1"):
            enabled = forced == "1"
        is_tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = is_tty if enabled is None else enabled
        self.mode = "off" if not self.enabled else ("rich" if is_tty else "plain")
        self._lock = threading.Lock()
        self.label, self.unit, self.done = "", "", 0
        self._total: int | None = 1
        self.t0 = self._logged = time.perf_counter()
        self._bar: Any = None  # rich.progress.Progress while anything is shown
        self._task: Any = None
        self._outer: list | None = None  # [label, total, unit, done, t0] of the overall line
        self._outer_task: Any = None

    # --- stages -------------------------------------------------------------------------------

    def note(self, message: str) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.console.print(f"aobake: {message}", highlight=False, markup=False)
        else:
            print(f"aobake: {message}", file=self.stream, flush=True)

    def start(self, label: str, total: int | None, unit: str = "rays") -> None:
        """Begin a stage of `total` units (None: unknown length)."""
        with self._lock:
            self.label, self.unit, self.done = label, unit, 0
            self._total = None if total is None else max(1, int(total))
            self.t0 = self._logged = time.perf_counter()
        if self.mode == "rich":
            bar = self._rich()
            self._task = bar.add_task(label, total=self._total, unit=unit)
        elif self.mode == "plain":
            size = f"{self._total:,} {unit}" if self._total is not None else "length unknown"
            self._line(f"{label}: started ({size})")

    @property
    def total(self) -> int | None:
        return self._total

    @total.setter
    def total(self, value: int | None) -> None:  # adaptive rounds grow the total as they go
        with self._lock:
            self._total = value
        if self._task is not None and self._bar is not None:
            self._bar.update(self._task, total=value)

    def advance(self, n: int) -> None:
        with self._lock:
            self.done += n
            now = time.perf_counter()
            log_now = self.mode == "plain" and now - self._logged >= LOG_INTERVAL
            if log_now:
                self._logged = now
        if self._task is not None and self._bar is not None:
            self._bar.advance(self._task, n)
        elif log_now:
            self._line(self._summary(now))

    def finish(self, completed: bool = True) -> None:
        """End the current stage; `completed` False (it was cut short: an error, Ctrl-C,
        SIGTERM) ends it without its final 'done' line, which would read as success."""
        now = time.perf_counter()
        if self._task is not None and self._bar is not None:
            if self._outer is not None:  # inside an overall line: only the current stage is shown
                self._bar.remove_task(self._task)
            else:
                if completed and self._total is None:  # a stage of unknown length: no rate to show
                    self._bar.update(self._task, total=1, completed=1, unit="")
                elif completed:  # a stage cut short keeps its bar where it stopped
                    self._bar.update(self._task, completed=self._total)
                self._bar.stop_task(self._task)
            self._task = None
            if self._outer is None:
                self._stop()
        elif self.mode == "plain" and completed:
            self._line(self._summary(now, final=True))

    @contextmanager
    def stage(self, label: str, total: int | None = None, unit: str = "steps") -> Iterator[Progress]:
        self.start(label, total, unit)
        try:
            yield self
        except BaseException:
            self.finish(completed=False)
            raise
        self.finish()

    # --- the overall line over several stages (batch assets, keyframes) -----------------------

    def overall(self, label: str, total: int, unit: str) -> None:
        self._outer = [label, max(1, int(total)), unit, 0, time.perf_counter()]
        if self.mode == "rich":
            self._outer_task = self._rich().add_task(label, total=self._outer[1], unit=unit)
        elif self.mode == "plain":
            self._line(f"{label}: {total} {unit}")

    def overall_advance(self, n: int = 1) -> None:
        if self._outer is None:
            return
        self._outer[3] += n
        if self._outer_task is not None and self._bar is not None:
            self._bar.advance(self._outer_task, n)
        elif self.mode == "plain":
            label, total, unit, done, t0 = self._outer
            elapsed = time.perf_counter() - t0
            eta = elapsed / done * (total - done) if done else None
            self._line(f"{label}: {done} of {total} {unit}, {clock(elapsed)} elapsed, ETA {clock(eta)}")

    def overall_finish(self) -> None:
        if self._outer is None:
            return
        if self._outer_task is not None and self._bar is not None:
            self._bar.update(self._outer_task, completed=self._outer[1])
            self._bar.stop_task(self._outer_task)
        self._outer = self._outer_task = None
        self._stop()

    # --- output --------------------------------------------------------------------------------

    def _summary(self, now: float, final: bool = False) -> str:
        elapsed = max(now - self.t0, 1e-9)
        rate = self.done / elapsed
        if final and self._total is None:
            return f"{self.label}: done in {elapsed:.1f} s"
        if final:
            return f"{self.label}: done, {self.done:,} {self.unit} in {elapsed:.1f} s ({si_rate(rate, self.unit)})"
        if self._total is None:
            return f"{self.label}: {clock(elapsed)} elapsed"
        eta = (self._total - self.done) / rate if rate > 0 else None
        return (f"{self.label}: {100 * self.done / self._total:5.1f}%  {si_rate(rate, self.unit)}  "
                f"ETA {clock(eta)}")

    def _line(self, text: str) -> None:
        print(f"aobake: {text}", file=self.stream, flush=True)

    def _rich(self):
        if self._bar is None:
            from rich.console import Console
            from rich.progress import BarColumn, TaskProgressColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as Bars

            self._bar = Bars(TextColumn("{task.description:<10}"), BarColumn(bar_width=28), TaskProgressColumn(),
                             _rate_column(), TimeElapsedColumn(), TextColumn("ETA"), _eta_column(),
                             console=Console(file=self.stream, stderr=self.stream is sys.stderr),
                             refresh_per_second=8, speed_estimate_period=10.0)
            self._bar.start()
            atexit.register(self._stop)  # Ctrl-C or an error: give the terminal its cursor back
        return self._bar

    def _stop(self) -> None:
        bar, self._bar, self._task, self._outer_task = self._bar, None, None, None
        if bar is not None:
            bar.stop()
            atexit.unregister(self._stop)


def _rate_column():
    from rich.progress import ProgressColumn
    from rich.text import Text

    class RateColumn(ProgressColumn):
        """'8.12 Mrays/s' from rich's windowed speed estimate (the stage average once done)."""

        def render(self, task):
            if not task.fields.get("unit"):
                return Text("")
            speed = task.finished_speed or task.speed
            if speed is None and task.finished and task.elapsed:
                speed = task.completed / task.elapsed
            shown = "" if speed is None else si_rate(speed, task.fields.get("unit", ""))
            return Text(shown, style="progress.data.speed")

    return RateColumn()


def _eta_column():
    from rich.progress import ProgressColumn
    from rich.text import Text

    class EtaColumn(ProgressColumn):
        """Time left at the current rate; '?' for stages of unknown length."""

        max_refresh = 0.5

        def render(self, task):
            if task.finished:
                return Text("0:00", style="progress.remaining")
            return Text(clock(task.time_remaining), style="progress.remaining")

    return EtaColumn()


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
