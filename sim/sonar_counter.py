"""The DAQ counter that timed INIT -> ECHO in the thesis (ch. 4 "Realisation", Fig. 29).

The PCI-6025E's general purpose counter counts its 20 MHz time base. It could not count
from one channel's rising edge to another's, so the thesis's software armed the counter
and then raised INIT by a separate digital write: the counter also counted the time that
write took, a small over-estimate that "could not explain the observed error" (Fig. 29)
on its own. The latency here is our estimate for a digital write on the thesis's 266 MHz
PC; the real backend (``agents/sonar/daq.py``) uses DAQmx's two-edge separation instead.
"""

from __future__ import annotations

import math

import numpy as np


class ThesisCounter:
    """Counter reading of an INIT -> ECHO interval: arming latency, then whole ticks."""

    def __init__(self, timebase_hz: float = 20e6, arm_latency_s: float = 2.0e-5,
                 arm_jitter_s: float = 5e-6) -> None:
        self.timebase_hz = timebase_hz
        self.arm_latency_s = arm_latency_s
        self.arm_jitter_s = arm_jitter_s

    def read(self, interval_s: float, rng: np.random.Generator) -> float:
        latency = max(0.0, rng.normal(self.arm_latency_s, self.arm_jitter_s))
        return math.floor((interval_s + latency) * self.timebase_hz) / self.timebase_hz
