"""The pneumatic robot's mechanics, driven only by the four valve lines.

Valve meanings (the motion table in configuration follows them): V1 lifts the feet, V2
drives the slider one way (forward, or left when V4 is open), V3 the other way, V4 turns the
slider body instead of translating it. A drive moves the robot only while the feet are
lifted, at a rate that completes one 23 cm step or one 16° turn (thesis ch. 2) in the
drive phase's nominal time, and never beyond one stroke per lift: only complete sequences
make whole steps. The front bumper closes on contact and the body does not pass through
solids.

Slip (``SlipModel``): the thesis's slider "had the tendency to slip through after the actual
move" until the turning valves were stifled (ch. 2). When the feet come down the body still
moves at the speed the slider had at the end of its stroke and slides on until friction
stops it: a slip of v^2 / (2 mu g) along the move (for a turn, at the feet's radius),
growing with the square of the slider's speed and falling with the floor's friction,
plus a random part for the floor's irregularity. The valve speed (stifled = 1) and the
floor friction come from the scenario (``[slider]``, ``[floor]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pneurob.blackboard.robot import RobotGeometry, wrap_angle
from pneurob.sim.scenario import Scenario

G = 9.81


@dataclass(frozen=True)
class SlipModel:
    """What the slip after a stroke depends on: the floor and how fast the slider moved."""

    friction: float = 0.4  # sliding friction coefficient of the feet on the floor
    step_speed: float = 1.0  # slider speed relative to the stifled valves (thesis ch. 2)
    turn_speed: float = 1.0
    random_m: float = 0.004  # floor irregularity: sigma per full stroke, along and across
    random_rad: float = math.radians(0.3)
    feet_radius_m: float = 0.30  # where the feet meet the floor, from the turning axis
    momentum: bool = True  # False: only the random part (tests of the kinematics)

    def after(self, stroke: float, turn: bool, drive_time_s: float, geometry: RobotGeometry,
              rng: np.random.Generator) -> tuple[float, float, float]:
        """(along, across, dtheta) slip when the feet come down after ``stroke`` (signed)."""
        if stroke == 0:
            return 0.0, 0.0, 0.0
        sign = math.copysign(1.0, stroke) if self.momentum else 0.0
        frac = abs(stroke)
        if turn:
            omega = geometry.turn_rad / drive_time_s * self.turn_speed
            v = omega * self.feet_radius_m
            dth = sign * v * v / (2 * self.friction * G) / self.feet_radius_m
            dth += float(rng.normal(0.0, self.random_rad * frac))
            across = float(rng.normal(0.0, self.random_m * frac))
            return 0.0, across, dth
        v = geometry.step_m / drive_time_s * self.step_speed
        along = sign * v * v / (2 * self.friction * G) + float(rng.normal(0.0, self.random_m * frac))
        across = float(rng.normal(0.0, self.random_m * frac))
        return along, across, float(rng.normal(0.0, self.random_rad * frac))


def slip_model(world_config, scenario: Scenario) -> SlipModel:
    """The slip of a scenario's floor and slider with the world table's random part."""
    return SlipModel(friction=scenario.floor_friction, step_speed=scenario.slider_step_speed,
                     turn_speed=scenario.slider_turn_speed, random_m=world_config.slip_sigma_m,
                     random_rad=math.radians(world_config.slip_sigma_deg))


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
                 rng: np.random.Generator, slip: SlipModel | None = None) -> None:
        self.scenario = scenario
        self.geometry = geometry
        self.drive_time_s = drive_time_s
        self.rng = rng
        self.slip = slip or SlipModel()
        self.turning = False  # the stroke since the feet were lifted was a turn
        self.slips: list[tuple[float, float, float]] = []  # every slip applied (benchmarks)
        s = scenario.start
        self.state = BodyState(s.x, s.y, s.theta)
        self.contacts: list[str] = []  # what the body has pushed into so far, once per kind
        self.pushes = 0  # how many times a drive began pushing into a solid (a contact each)
        self._pushing = False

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

    def rear_points(self, x: float, y: float, theta: float) -> list[tuple[float, float]]:
        """Points along the body's rear edge (no bumper there: it senses nothing)."""
        g = self.geometry
        c, s = math.cos(theta), math.sin(theta)
        half = g.body_width_m / 2
        return [(x - c * g.body_rear_m - s * float(lat), y - s * g.body_rear_m + c * float(lat))
                for lat in np.linspace(-half, half, 5)]

    def rear_blocked(self, x: float, y: float, theta: float) -> bool:
        """The rear edge would be inside a solid (the ball counts too)."""
        return any(self._clearance(px, py)[0] <= 0.0 for px, py in self.rear_points(x, y, theta))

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
            self._slip(st.stroke)
            st.stroke = 0.0
        st.feet_up = v1
        direction = (1 if v2 else 0) - (1 if v3 else 0)
        pushing = False  # driving into a solid this step: the bumper is pressed against it
        if v1 and direction:
            self.turning = v4
            speed = self.slip.turn_speed if v4 else self.slip.step_speed
            rate = speed / self.drive_time_s  # strokes per nominal second
            target = max(-1.0, min(1.0, st.stroke + direction * rate * dt))
            delta = target - st.stroke
            if delta:
                hit, what = self.contact(*self._moved(delta, v4))
                moving_into = hit and (v4 or delta > 0)
                if moving_into:
                    # the body goes on until the bumper meets the solid, then stalls there
                    # pushing with the bumper closed (a whole blocked increment rejected
                    # left a coarse step short of the solid with the bumper open: a stall
                    # nothing on the robot could sense)
                    free = self._free_fraction(delta, v4)
                    st.x, st.y, nth = self._moved(free * delta, v4)
                    st.theta = wrap_angle(nth)
                    st.stroke += free * delta
                    pushing = True
                    if what not in self.contacts:
                        self.contacts.append(what)
                elif not v4 and delta < 0 and self.rear_blocked(*self._moved(delta, v4)) \
                        and not self.rear_blocked(st.x, st.y, st.theta):
                    # the rear meets a solid on a step back: the body stalls there, and
                    # nothing on the robot senses it (no rear bumper, ch. 2). (A turn's
                    # swing of the rear corners is not modelled: the front's is.)
                    free = self._free_fraction(delta, v4, rear=True)
                    st.x, st.y, nth = self._moved(free * delta, v4)
                    st.theta = wrap_angle(nth)
                    st.stroke += free * delta
                else:
                    st.x, st.y, nth = self._moved(delta, v4)
                    st.theta = wrap_angle(nth)
                    st.stroke = target
        touching, _ = self.contact(st.x, st.y, st.theta)
        if not touching:
            probe = self.geometry.step_m * 0.02
            touching, _ = self.contact(st.x + probe * math.cos(st.theta),
                                       st.y + probe * math.sin(st.theta), st.theta)
        st.bumper = touching or pushing
        if pushing and not self._pushing:
            self.pushes += 1
        self._pushing = pushing
        return st

    def _moved(self, delta: float, turn: bool) -> tuple[float, float, float]:
        """The pose after ``delta`` of a stroke (a turn when ``turn``), unwrapped."""
        st = self.state
        if turn:
            return st.x, st.y, st.theta + delta * self.geometry.turn_rad
        step = delta * self.geometry.step_m
        return st.x + step * math.cos(st.theta), st.y + step * math.sin(st.theta), st.theta

    def _free_fraction(self, delta: float, turn: bool, rear: bool = False) -> float:
        """The largest part of a blocked increment the body can make (bisection, ~0.1 %)."""
        lo, hi = 0.0, 1.0
        for _ in range(10):
            mid = (lo + hi) / 2
            pose = self._moved(mid * delta, turn)
            if self.rear_blocked(*pose) if rear else self.contact(*pose)[0]:
                hi = mid
            else:
                lo = mid
        return lo

    def _slip(self, stroke: float) -> None:
        if stroke == 0:
            return
        st = self.state
        along, across, dth = self.slip.after(stroke, self.turning, self.drive_time_s,
                                             self.geometry, self.rng)
        self.slips.append((along, across, dth))
        c, s = math.cos(st.theta), math.sin(st.theta)
        nx, ny = st.x + c * along - s * across, st.y + s * along + c * across
        if not self.contact(nx, ny, st.theta + dth)[0] and not (
                self.rear_blocked(nx, ny, st.theta + dth)
                and not self.rear_blocked(st.x, st.y, st.theta)):
            st.x, st.y, st.theta = nx, ny, wrap_angle(st.theta + dth)

