"""The 3D scene of the view: frames, their algebra, and the entities drawn in them.

Frames (ARCHITECTURE.md, "Frames"): ``odom`` is the planner's odometry frame (the robot
starts at its origin), ``robot`` the robot's reference point in it, ``camera`` the pan and
tilt head on the robot. The simulator's truth lives in ``world``: ``robot_truth`` is the true
pose there, and ``world -> odom`` is the start pose, so odometry drift shows as the two robots
drifting apart. Every function here is plain: state in, Foxglove JSON out.
"""

from __future__ import annotations

import math

import numpy as np

from pneurob.blackboard.robot import RobotGeometry, wrap_angle
from pneurob.blackboard.schemas import FusionEstimate, PlannerMap, SonarReading, Truth
from pneurob.viz import messages as fx

OBSTACLE_CUBES_MAX = 4000
ODOM, ROBOT, CAMERA, WORLD, ROBOT_TRUTH = "odom", "robot", "camera", "world", "robot_truth"
BALL_RADIUS_M = 0.12  # thesis ch. 1: a basketball painted red

RED = fx.color(0.85, 0.1, 0.1)
ORANGE = fx.color(1.0, 0.55, 0.0, 0.9)
BLUE = fx.color(0.2, 0.45, 1.0, 0.9)
GREY = fx.color(0.6, 0.6, 0.6, 0.5)
WALL = fx.color(0.3, 0.3, 0.3, 0.9)
CYAN = fx.color(0.0, 0.8, 0.9, 0.9)
WHITE = fx.color(1.0, 1.0, 1.0, 1.0)

Pose2 = tuple[float, float, float]


def compose(a: Pose2, b: Pose2) -> Pose2:
    """Pose b (given in frame a) expressed in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])


def inverse(a: Pose2) -> Pose2:
    c, s = math.cos(a[2]), math.sin(a[2])
    return -c * a[0] - s * a[1], s * a[0] - c * a[1], wrap_angle(-a[2])


def polar(distance: float, angle: float) -> tuple[float, float]:
    """A reading (distance, angle positive to the left) as a point in the robot frame."""
    return distance * math.cos(angle), distance * math.sin(angle)



def robot_entity(now: float, geometry: RobotGeometry, frame: str, entity_id: str, rgba: dict) -> dict:
    """The robot's body (a box from its rear to its front) and its heading."""
    g = geometry
    length = g.body_front_m + g.body_rear_m
    centre = (g.body_front_m - g.body_rear_m) / 2.0
    return fx.entity(now, frame, entity_id,
                     cubes=[fx.cube(centre, 0.0, 0.1, 0.0, (length, g.body_width_m, 0.2), rgba)],
                     arrows=[fx.arrow(0.0, 0.0, 0.22, 0.0, 0.4, WHITE)])

def trail_entity(now: float, trail, pose: Pose2) -> dict:
    points = [(x, y, 0.01) for x, y in trail] or [(*pose[:2], 0.01)]
    if len(points) == 1:
        points.append(points[0])
    return fx.entity(now, ODOM, "trail", lines=[fx.line(points, RED, 0.03)])

def sonar_entity(now: float, r: SonarReading | None, geometry: RobotGeometry) -> dict:
    """The newest sonar reading as a ray from the sensor board, with a disc of radius σ."""
    lines, cylinders = [], []
    if r is not None and r.valid:
        x, y = polar(r.distance, r.angle)  # type: ignore[arg-type]
        z = geometry.sonar_height_m
        lines = [fx.line([(geometry.sonar_offset_m, 0.0, z), (x, y, z)], CYAN, 0.015)]
        cylinders = [fx.disc(x, y, z, max(r.sigma_distance or 0.0, 0.01), 0.01, CYAN)]
    return fx.entity(now, ROBOT, "sonar", lines=lines, cylinders=cylinders)

def belief_entities(now: float, target_odom: tuple[float, float] | None,
                    estimate: FusionEstimate | None, pose: Pose2) -> list[dict]:
    """The believed ball (newest valid fused target, kept when the camera loses it) and
    obstacle, each with a disc of radius σ_distance."""
    ball: list[dict] = []
    ball_spread: list[dict] = []
    obstacle: list[dict] = []
    obstacle_spread: list[dict] = []
    if target_odom is not None:
        x, y = target_odom
        ball = [fx.sphere(x, y, BALL_RADIUS_M, 2 * BALL_RADIUS_M, ORANGE)]
    if estimate is not None:
        t, o = estimate.target, estimate.obstacle
        if t.valid and target_odom is not None:
            ball_spread = [fx.disc(*target_odom, 0.005, t.sigma_distance, 0.01,
                                   fx.color(1.0, 0.55, 0.0, 0.3))]
        if o.valid:
            ox, oy, _ = compose(pose, (*polar(o.distance, o.angle), 0.0))
            obstacle = [fx.cube(ox, oy, 0.15, 0.0, (0.06, 0.06, 0.3), CYAN)]
            obstacle_spread = [fx.disc(ox, oy, 0.005, o.sigma_distance, 0.01,
                                       fx.color(0.0, 0.8, 0.9, 0.25))]
    return [fx.entity(now, ODOM, "ball_belief", spheres=ball, cylinders=ball_spread),
            fx.entity(now, ODOM, "obstacle_belief", cubes=obstacle, cylinders=obstacle_spread)]

def obstacle_entity(now: float, m: PlannerMap, threshold: int) -> dict:
    """Believed obstacle cells (belief at or above the planner's threshold), one cube per
    run of neighbouring cells in a map row, so a wall is a few cubes, not hundreds."""
    occupancy = np.frombuffer(m.occupancy, np.uint8).reshape(m.height, m.width)
    res = m.resolution
    cubes: list[dict] = []
    for r, row in enumerate(occupancy >= threshold):
        padded = np.concatenate([[False], row, [False]])
        edges = np.flatnonzero(padded[1:] != padded[:-1])
        for start, stop in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
            cubes.append(fx.cube(m.origin_x + (start + stop) / 2 * res,
                                 m.origin_y + (r + 0.5) * res, 0.1, 0.0,
                                 ((stop - start) * res, res, 0.2), fx.color(0.15, 0.15, 0.15, 0.8)))
            if len(cubes) >= OBSTACLE_CUBES_MAX:
                return fx.entity(now, ODOM, "obstacles", cubes=cubes)
    return fx.entity(now, ODOM, "obstacles", cubes=cubes)

def truth_ball_entity(now: float, m: Truth) -> dict:
    return fx.entity(now, WORLD, "ball_truth",
                     spheres=[fx.sphere(m.ball.x, m.ball.y, m.ball.radius, 2 * m.ball.radius, RED)])

def room_entity(now: float, scenario) -> dict:
    """The simulated room's solids (walls and polygons as outlines, circles as cylinders)."""
    lines = []
    for points, _height in scenario.solid_polygons():
        loop = [(x, y, 0.02) for x, y in points] + [(points[0][0], points[0][1], 0.02)]
        lines.append(fx.line(loop, WALL, 0.03))
    cylinders = [fx.disc(c.x, c.y, c.height / 2, c.radius, c.height, WALL)
                 for c in scenario.circles]
    return fx.entity(now, WORLD, "room", lines=lines, cylinders=cylinders)
