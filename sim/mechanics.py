"""The pneumatic robot's mechanics, driven only by the four valve lines.

Valve meanings (the motion table in configuration follows them): V1 lifts the feet, V2
drives the slider one way (forward, or left when V4 is open), V3 the other way, V4 turns the
slider body instead of translating it. A drive moves the robot only while the feet are
lifted, at a rate that completes one 23 cm step or one 16° turn (thesis ch. 2) in the
drive phase's nominal time, and never beyond one stroke per lift: only complete sequences
make whole steps. Lowering the feet after a stroke adds dead-reckoning slip (about 2 cm σ,
thesis ch. 4 "Mathematical sensors"). The front bumper closes on contact and the body does
not pass through solids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pneurob.blackboard.robot import RobotGeometry, wrap_angle
from pneurob.sim.scenario import Scenario


@dataclass
class BodyState:
    x: float
    y: float
    theta: float
    stroke: float = 0.0  # signed fraction of a full stroke since the feet were lifted
    feet_up: bool = False
    bumper: bool = False


class Mechanics:
    def __init__(self, scenario: Scenario, geometry: RobotGeometry, drive_time_s: float,
                 rng: np.random.Generator, slip_sigma_m: float, slip_sigma_rad: float) -> None:
        self.scenario = scenario
        self.geometry = geometry
        self.rate = 1.0 / drive_time_s  # strokes per nominal second
        self.rng = rng
        self.slip_sigma_m = slip_sigma_m
        self.slip_sigma_rad = slip_sigma_rad
        s = scenario.start
        self.state = BodyState(s.x, s.y, s.theta)
        self.contacts: list[str] = []

    # --- geometry ------------------------------------------------------------------------

    def bumper_points(self, x: float, y: float, theta: float) -> list[tuple[float, float]]:
        """Points along the front bumper and the front corners of the body."""
        g = self.geometry
        c, s = math.cos(theta), math.sin(theta)
        half = g.body_width_m / 2
        points = []
        for lateral in np.linspace(-half, half, 7):
            fx, fy = g.bumper_offset_m, float(lateral)
            points.append((x + c * fx - s * fy, y + s * fx + c * fy))
        return points

    def _clearance(self, px: float, py: float) -> tuple[float, str]:
        wall = self.scenario.clearance(px, py)
        b = self.scenario.ball
        ball = math.hypot(px - b.x, py - b.y) - b.radius
        return (ball, "ball") if ball < wall else (wall, "obstacle")

    def contact(self, x: float, y: float, theta: float) -> tuple[bool, str]:
        best, what = math.inf, ""
        for px, py in self.bumper_points(x, y, theta):
            d, kind = self._clearance(px, py)
            if d < best:
                best, what = d, kind
        return best <= 0.0, what

    # --- stepping ------------------------------------------------------------------------

    def step(self, valves: tuple[bool, bool, bool, bool], dt: float) -> BodyState:
        """Advance by ``dt`` nominal seconds with the given valve lines."""
        v1, v2, v3, v4 = valves
        st = self.state
        if st.feet_up and not v1:
            self._slip(abs(st.stroke))
            st.stroke = 0.0
        st.feet_up = v1
        direction = (1 if v2 else 0) - (1 if v3 else 0)
        if v1 and direction:
            target = max(-1.0, min(1.0, st.stroke + direction * self.rate * dt))
            delta = target - st.stroke
            if delta:
                if v4:
                    nx, ny, nth = st.x, st.y, st.theta + delta * self.geometry.turn_rad
                else:
                    step = delta * self.geometry.step_m
                    nx = st.x + step * math.cos(st.theta)
                    ny = st.y + step * math.sin(st.theta)
                    nth = st.theta
                hit, what = self.contact(nx, ny, nth)
                moving_into = hit and (v4 or delta > 0)
                if moving_into:
                    st.bumper = True
                    if what not in self.contacts:
                        self.contacts.append(what)
                else:
                    st.x, st.y, st.theta = nx, ny, wrap_angle(nth)
                    st.stroke = target
        touching, _ = self.contact(st.x, st.y, st.theta)
        if not touching:
            probe = self.geometry.step_m * 0.02
            touching, _ = self.contact(st.x + probe * math.cos(st.theta),
                                       st.y + probe * math.sin(st.theta), st.theta)
        st.bumper = touching
        return st

    def _slip(self, stroke: float) -> None:
        if stroke <= 0:
            return
        st = self.state
        along, across = (float(v) for v in self.rng.normal(0.0, self.slip_sigma_m * stroke, 2))
        dth = float(self.rng.normal(0.0, self.slip_sigma_rad * stroke))
        c, s = math.cos(st.theta), math.sin(st.theta)
        nx, ny = st.x + c * along - s * across, st.y + s * along + c * across
        if not self.contact(nx, ny, st.theta + dth)[0]:
            st.x, st.y, st.theta = nx, ny, wrap_angle(st.theta + dth)

