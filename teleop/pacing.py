"""Holding the control rate on the wall clock, and batch work that yields to it."""

from __future__ import annotations

import os
import time

import numpy as np

from teleop.errors import SessionError


class RateKeeper:
    """`wait()` once per control step sleeps until the step's slot. A late step stays
    late (its recorded wall time says so): the schedule restarts from now, with no
    catching up by running steps back to back."""

    def __init__(self, hz: float):
        self.period = 1.0 / hz
        self.next_t = time.perf_counter()

    def wait(self) -> None:
        self.next_t += self.period
        delay = self.next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        else:
            self.next_t = time.perf_counter()


class RateMeter:
    """The achieved loop rate, smoothed: `tick()` once per step returns it in Hz (0.0
    until two steps were seen)."""

    def __init__(self, smoothing: float = 0.9):
        self.smoothing = smoothing
        self.hz = 0.0
        self._last: float | None = None

    def tick(self) -> float:
        now = time.perf_counter()
        if self._last is not None and now > self._last:
            inst = 1.0 / (now - self._last)
            self.hz = inst if self.hz == 0.0 else self.smoothing * self.hz + (1 - self.smoothing) * inst
        self._last = now
        return self.hz


def step_rate(wall_times) -> dict:
    """A loop's achieved rate from its steps' wall times (s): the median and the 5th
    percentile (the slow tail a mean hides), in Hz."""
    dt = np.diff(np.asarray(wall_times, dtype=np.float64))
    dt = dt[dt > 0]
    if not dt.size:
        return {"step_hz_median": None, "step_hz_p5": None}
    return {"step_hz_median": float(1.0 / np.median(dt)), "step_hz_p5": float(1.0 / np.percentile(dt, 95))}


# nice increment of batch work (`record`, `eval closed-loop`): on two cores, a recording at
# the same priority takes the CPU a teleop window or the hand-off demo needs for 20 Hz
BATCH_NICE = 10


def lower_priority(increment: int) -> None:
    """Run this process, and the processes it starts (they inherit it), `increment` nice
    levels lower. Alone it runs as fast; beside a real-time loop it gives way."""
    if increment < 0:
        raise SessionError(f"--nice must be 0 or more (a higher priority needs privileges), got {increment}")
    if increment and hasattr(os, "nice"):
        os.nice(increment)


def default_workers() -> int:
    """A batch job's worker processes by default: one per core, at most two."""
    return max(1, min(2, os.cpu_count() or 1))
