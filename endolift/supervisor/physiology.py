"""Simulated vital signs and the threshold monitor of the trigger supervisor.

`VitalSigns` produces heart rate, SpO2 and airway pressure at the control rate: a
baseline, slow AR(1) noise, and scripted abnormalities (a ramp to a value, a hold, a
recovery). `ThresholdMonitor` raises an alarm once a signal has been beyond its limit
for a debounce time, and says when all signals have been back inside their normal
bands (tighter than the alarm limits: hysteresis) long enough to count as normalized."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SIGNALS = ("heart_rate", "spo2", "airway_pressure")
UNITS = {"heart_rate": "bpm", "spo2": "%", "airway_pressure": "cmH2O"}


@dataclass(frozen=True)
class Abnormality:
    """One scripted excursion of one signal, in session seconds."""

    signal: str              # one of SIGNALS
    start_s: float
    value: float             # level reached (bpm, %, cmH2O)
    ramp_s: float = 0.5      # baseline -> value
    hold_s: float = 6.0
    recover_s: float = 2.0   # value -> baseline

    def __post_init__(self):
        if self.signal not in SIGNALS:
            raise ValueError(f"unknown vital sign {self.signal!r}; known: {', '.join(SIGNALS)}")
        if min(self.ramp_s, self.hold_s, self.recover_s) < 0:
            raise ValueError("abnormality ramp, hold and recovery times must be >= 0 s")

    def weight(self, t: float) -> float:
        """0 at baseline .. 1 at the abnormal value."""
        dt = t - self.start_s
        if dt < 0:
            return 0.0
        if dt < self.ramp_s:
            return dt / self.ramp_s
        dt -= self.ramp_s
        if dt < self.hold_s:
            return 1.0
        dt -= self.hold_s
        return max(0.0, 1.0 - dt / self.recover_s) if self.recover_s > 0 else 0.0


@dataclass(frozen=True)
class VitalsConfig:
    baseline: tuple[float, float, float] = (78.0, 98.0, 14.0)   # bpm, %, cmH2O
    noise_sd: tuple[float, float, float] = (1.5, 0.3, 0.6)      # stationary sd of the AR(1) noise
    noise_tau_s: float = 2.0                                      # its correlation time
    # alarm limits: (low, high); a signal outside them is abnormal
    alarm: tuple[tuple[float, float], ...] = ((45.0, 120.0), (90.0, 101.0), (-1.0, 30.0))
    # normal bands for resumption: inside all of them counts as normalized
    normal: tuple[tuple[float, float], ...] = ((50.0, 110.0), (94.0, 101.0), (-1.0, 25.0))
    debounce_s: float = 0.3          # beyond a limit this long -> alarm
    normalized_s: float = 2.0        # inside every normal band this long -> normalized


class VitalSigns:
    def __init__(self, cfg: VitalsConfig, abnormalities: tuple[Abnormality, ...] = (), seed: int = 0):
        self.cfg = cfg
        self.abnormalities = list(abnormalities)
        self.rng = np.random.default_rng(seed)
        self.noise = np.zeros(len(SIGNALS))
        self.last_t: float | None = None

    def inject(self, abnormality: Abnormality) -> None:
        self.abnormalities.append(abnormality)

    def sample(self, t: float) -> dict[str, float]:
        dt = 0.05 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        a = np.exp(-dt / self.cfg.noise_tau_s)
        sd = np.asarray(self.cfg.noise_sd)
        self.noise = a * self.noise + np.sqrt(1 - a * a) * sd * self.rng.standard_normal(len(SIGNALS))
        values = np.asarray(self.cfg.baseline, dtype=float) + self.noise
        for ab in self.abnormalities:
            k = SIGNALS.index(ab.signal)
            w = ab.weight(t)
            values[k] += w * (ab.value - self.cfg.baseline[k])
        return dict(zip(SIGNALS, (float(v) for v in values)))


@dataclass
class MonitorReading:
    alarm: bool                       # an alarm was raised at this sample (edge)
    abnormal: tuple[str, ...]         # signals beyond their alarm limits right now
    normalized: bool                  # inside every normal band for normalized_s


class ThresholdMonitor:
    def __init__(self, cfg: VitalsConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self._beyond_since: dict[str, float] = {}
        self._normal_since: float | None = None
        self.alarming = False

    def update(self, t: float, values: dict[str, float]) -> MonitorReading:
        abnormal = tuple(s for s, (lo, hi) in zip(SIGNALS, self.cfg.alarm) if not lo <= values[s] <= hi)
        for s in SIGNALS:
            if s in abnormal:
                self._beyond_since.setdefault(s, t)
            else:
                self._beyond_since.pop(s, None)
        debounced = any(t - t0 >= self.cfg.debounce_s - 1e-9 for t0 in self._beyond_since.values())
        alarm = debounced and not self.alarming
        if debounced:
            self.alarming = True
        inside = all(lo <= values[s] <= hi for s, (lo, hi) in zip(SIGNALS, self.cfg.normal))
        if inside:
            if self._normal_since is None:
                self._normal_since = t
        else:
            self._normal_since = None
        normalized = self._normal_since is not None and t - self._normal_since >= self.cfg.normalized_s - 1e-9
        if normalized:
            self.alarming = False        # a new excursion can raise a new alarm
        return MonitorReading(alarm, abnormal, normalized)
