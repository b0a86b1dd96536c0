"""Constant-velocity Kalman filter on the target's bearing and elevation (thesis ch. 4).

It runs in robot-frame angles, not pixels: the head's own motion is removed before the
measurement enters, so a pan does not look like target motion. A known robot turn shifts the
bearing directly (``shift``), the thesis's "mathematical sensor" idea applied to the camera.
"""

from __future__ import annotations

import math

import numpy as np

from pneurob.blackboard.robot import wrap_angle


class AxisKalman:
    """One axis: state [angle, rate]."""

    def __init__(self, q: float, r: float) -> None:
        self.q, self.r = q, r  # white-acceleration spectral density, measurement σ (rad)
        self.x = np.zeros(2)
        self.P = np.diag([1.0, 1.0])
        self.initialised = False

    def reset(self) -> None:
        self.initialised = False
        self.x[:] = 0
        self.P = np.diag([1.0, 1.0])

    def predict(self, dt: float, shift: float = 0.0) -> None:
        if not self.initialised:
            return
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        self.x = F @ self.x
        self.x[0] += shift
        self.P = F @ self.P @ F.T + Q

    def update(self, z: float, circular: bool = False) -> None:
        if not self.initialised:
            self.x[:] = (z, 0.0)
            self.P = np.diag([self.r ** 2, 0.5 ** 2])
            self.initialised = True
            return
        y = z - self.x[0]
        if circular:
            y = wrap_angle(y)
        S = self.P[0, 0] + self.r ** 2
        K = self.P[:, 0] / S
        self.x = self.x + K * y
        self.P = self.P - np.outer(K, self.P[0, :])
        if circular:
            self.x[0] = wrap_angle(self.x[0])

    @property
    def angle(self) -> float:
        return float(self.x[0])

    @property
    def rate(self) -> float:
        return float(self.x[1])

    @property
    def sigma(self) -> float:
        return math.sqrt(max(self.P[0, 0], 0.0))


class BearingKalman:
    """Bearing (circular) and elevation, each a constant-velocity axis."""

    def __init__(self, q_rad_s2: float, r_rad: float) -> None:
        self.az = AxisKalman(q_rad_s2 ** 2, r_rad)
        self.el = AxisKalman(q_rad_s2 ** 2, r_rad)

    @property
    def initialised(self) -> bool:
        return self.az.initialised

    def reset(self) -> None:
        self.az.reset()
        self.el.reset()

    def predict(self, dt: float, robot_turn: float = 0.0) -> None:
        self.az.predict(dt, -robot_turn)  # the robot turns left: the target moves right
        self.el.predict(dt)
        if self.az.initialised:
            self.az.x[0] = wrap_angle(self.az.x[0])

    def update(self, az: float, el: float) -> None:
        self.az.update(az, circular=True)
        self.el.update(el)
