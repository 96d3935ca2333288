"""A progress line on stderr, updated between chunks of steps (never inside the step loop)."""
from __future__ import annotations

import sys
import time

MIN_SIMULATED = 1.0  # s: shorter runs show no progress
MIN_INTERVAL = 0.25  # s of wall time between redraws


class Progress:
    """`enabled`: True forces it on, False off, None = on when stderr is a TTY and the run is
    longer than MIN_SIMULATED seconds of simulated time."""

    def __init__(self, name, n_steps, h, enabled=None, stream=None):
        self.stream = stream or sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", lambda: False)
            enabled = bool(isatty()) and n_steps * h > MIN_SIMULATED
        self.enabled = enabled
        self.name, self.n, self.h = name, n_steps, h
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.shown = False

    def update(self, k):
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < MIN_INTERVAL and k < self.n:
            return
        self.last = now
        wall = now - self.t0
        frac = k / self.n if self.n else 1.0
        width = 24
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        rt = (k * self.h / wall) if wall > 0 else 0.0
        self.stream.write(f"\r[cosim] {self.name} [{bar}] {100 * frac:5.1f}%  "
                          f"{k * self.h:.2f}/{self.n * self.h:.2f} s  {rt:.1f}x real time")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
