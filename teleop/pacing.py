"""Holding the control rate on the wall clock."""

from __future__ import annotations

import time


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
