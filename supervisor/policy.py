"""Restart decisions in the manner of OTP supervisors.

Restart types: ``permanent`` children are always restarted, ``transient`` ones only after
an abnormal exit (non-zero code or a signal), ``temporary`` ones never. Restart intensity:
more than ``intensity`` restarts within ``period`` seconds means the fault is not
transient; the supervisor then stops everything and escalates (OTP's MaxR/MaxT).
"""

from __future__ import annotations

from collections import deque


def should_restart(restart: str, exit_code: int | None) -> bool:
    if restart == "permanent":
        return True
    if restart == "transient":
        return exit_code != 0
    return False


class RestartIntensity:
    """Sliding window of restart times across all children, as in OTP."""

    def __init__(self, intensity: int, period: float) -> None:
        self.intensity = intensity
        self.period = period
        self.times: deque[float] = deque()

    def record(self, now: float) -> bool:
        """Record a restart; True if the intensity is now exceeded."""
        self.times.append(now)
        while self.times and now - self.times[0] > self.period:
            self.times.popleft()
        return len(self.times) > self.intensity


def backoff(base: float, maximum: float, recent_restarts: int) -> float:
    """Short exponential backoff: base, 2·base, 4·base ... capped."""
    return min(maximum, base * (2 ** max(0, recent_restarts - 1)))
