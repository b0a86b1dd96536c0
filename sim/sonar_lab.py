"""A sonar test bench room built in code: the ball on the thesis's measurement points.

A long empty hall, the robot near one end facing down it; the far wall at ``backdrop_m``
is the laboratory background that late echoes come from (Fig. 30). The
ball is placed by the distance of its foremost point from the sensor-pair midpoint and
the angle from the robot axis (thesis ch. 4 "Experimental results").
"""

from __future__ import annotations

import math

from pneurob.blackboard.robot import RobotGeometry

from .scenario import Ball, Scenario, StartPose

ROBOT_POSE = (1.0, 4.0, 0.0)


def lab_scenario(
    distance_m: float = 3.0,
    angle_rad: float = 0.0,
    backdrop_m: float | None = 6.5,
    temperature_k: float = 293.0,
    geometry: RobotGeometry | None = None,
    ball_radius: float = 0.12,
) -> Scenario:
    """The hall with the ball's foremost point ``distance_m`` from the sensor-pair midpoint."""
    geometry = geometry or RobotGeometry()
    x, y, th = ROBOT_POSE
    mx = x + geometry.sonar_offset_m * math.cos(th)
    my = y + geometry.sonar_offset_m * math.sin(th)
    r = distance_m + ball_radius
    # the hall's far wall is the backdrop; without one the hall is so long that its far
    # wall is below the threshold (no phantom second-time-around echoes either)
    length = mx + backdrop_m + 0.05 if backdrop_m is not None else 30.0
    return Scenario(
        name="sonar-lab",
        width=length,
        height=8.0,
        start=StartPose(x, y, th),
        ball=Ball(mx + r * math.cos(th + angle_rad), my + r * math.sin(th + angle_rad),
                  ball_radius),
        temperature_k=temperature_k,
        description="sonar bench hall (built in code)",
    )
