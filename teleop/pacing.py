"""Holding the control rate on the wall clock."""

from __future__ import annotations

import time

import numpy as np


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


class StepRates:
    """`tick()` once per step; `summary()` is `step_rate` of those ticks."""

    def __init__(self):
        self._times: list[float] = []

    def tick(self) -> None:
        self._times.append(time.perf_counter())

    def summary(self) -> dict:
        return step_rate(self._times)
