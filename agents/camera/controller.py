"""PI pan/tilt regulator with the Kalman target rate fed forward (thesis ch. 4 "Camera control").

The thesis used an adaptive PI regulator built on a Kalman filter; here the adaptation is the
feed-forward of the filtered target rate, so a steadily turning robot is followed without a
standing error and the integral only mops up the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class PIAxis:
    kp: float
    ki: float
    max_rate: float  # rad/s
    deadband: float  # rad
    feedforward: float = 1.0
    integral: float = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, error: float, target_rate: float, dt: float) -> float:
        """Rate command (rad/s) for an angular error (target − head)."""
        if abs(error) < self.deadband and abs(target_rate) < self.deadband:
            self.integral *= 0.5
            return 0.0
        self.integral += error * dt
        limit = self.max_rate / max(self.ki, 1e-9)
        self.integral = max(-limit, min(limit, self.integral))  # anti-windup
        rate = self.feedforward * target_rate + self.kp * error + self.ki * self.integral
        if not math.isfinite(rate):
            return 0.0
        return max(-self.max_rate, min(self.max_rate, rate))
