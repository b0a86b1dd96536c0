"""Project keys in, Foxglove channels out: one translation for the live view, recordings,
conversion of old recordings and the snapshot picture.

The translator is plain state with no bus: ``feed(key, payload, log_time_ns)`` takes a
recorded or live payload and returns the viewer messages it gives rise to, and keeps what a
snapshot needs to draw (the newest frame, map, readings, the fused series, the trail).

Frames (ARCHITECTURE.md, "Frames"): ``odom`` is the planner's odometry frame (the robot
starts at its origin), ``robot`` the robot's reference point in it (dead reckoning of the
move results, corrected by the planner's own pose when a map arrives), ``camera`` the pan and
tilt head on the robot. The simulator's truth lives in ``world``: ``robot_truth`` is the true
pose there, and ``world → odom`` is the start pose, so odometry drift shows as the two robots
drifting apart.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import cv2
import msgspec
import numpy as np

from pneurob.agents.planner.moves import apply_move
from pneurob.blackboard.robot import RobotGeometry, completed_moves, wrap_angle
from pneurob.blackboard.schemas import (
    SCHEMAS,
    AbstractReading,
    CameraFrame,
    CameraState,
    EStop,
    FusionEstimate,
    MotionState,
    MoveResult,
    PlannerMap,
    PlannerState,
    SonarReading,
    Truth,
)
from pneurob.viz import messages as fx
from pneurob.viz.tables import (
    AgentRow,
    AgentTable,
    Behaviour,
    FusedSeries,
    ReadingRow,
    ReadingsTable,
    WeightRow,
)

VIZ_PREFIX = "/viz/"
VIZ_TOPICS: dict[str, str] = {
    "/viz/camera": "foxglove.CompressedImage",
    "/viz/map": "foxglove.Grid",
    "/viz/scene": "foxglove.SceneUpdate",
    "/viz/tf": "foxglove.FrameTransform",
    "/viz/readings": "pneurob.ReadingsTable",
    "/viz/fused": "pneurob.FusedSeries",
    "/viz/behaviour": "pneurob.Behaviour",
    "/viz/agents": "pneurob.AgentTable",
}
# The bus keys the translation reads: the live view subscribes to exactly these.
INPUT_KEYS: tuple[str, ...] = (
    "camera/frame", "camera/reading", "camera/state", "sonar/reading", "fusion/estimate",
    "planner/map", "planner/state", "motion/state", "motion/result", "sim/truth",
    "supervisor/estop",
)
SCENE_PERIOD_S = 1.0  # the whole scene again at most this often (late viewers catch up)
TRUTH_PERIOD_S = 0.1  # truth transform at most 10 Hz (the world publishes at 20 Hz)
HEAD_PERIOD_S = 0.2
TRAIL_MAX = 5000
OBSTACLE_CUBES_MAX = 4000
SERIES_MAX = 5000

ODOM, ROBOT, CAMERA, WORLD, ROBOT_TRUTH = "odom", "robot", "camera", "world", "robot_truth"
BALL_RADIUS_M = 0.12  # thesis ch. 1: a basketball painted red

_RED = fx.color(0.85, 0.1, 0.1)
_ORANGE = fx.color(1.0, 0.55, 0.0, 0.9)
_BLUE = fx.color(0.2, 0.45, 1.0, 0.9)
_GREY = fx.color(0.6, 0.6, 0.6, 0.5)
_WALL = fx.color(0.3, 0.3, 0.3, 0.9)
_CYAN = fx.color(0.0, 0.8, 0.9, 0.9)
_WHITE = fx.color(1.0, 1.0, 1.0, 1.0)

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


@dataclass(frozen=True)
class VizMessage:
    topic: str
    log_time_ns: int
    data: bytes


@dataclass
class ViewState:
    """Everything a snapshot draws: the newest of each input, the trail, the fused series."""

    frame: CameraFrame | None = None
    map: PlannerMap | None = None
    sonar: SonarReading | None = None
    camera: AbstractReading | None = None
    camera_state: CameraState | None = None
    estimate: FusionEstimate | None = None
    planner: PlannerState | None = None
    motion: MotionState | None = None
    truth: Truth | None = None
    estop: EStop | None = None
    agents: AgentTable | None = None
    pose: Pose2 = (0.0, 0.0, 0.0)
    trail: deque = field(default_factory=lambda: deque(maxlen=TRAIL_MAX))  # (x, y) in odom
    series: deque = field(default_factory=lambda: deque(maxlen=SERIES_MAX))  # (t, FusedSeries)
    target_odom: tuple[float, float] | None = None
    anchor: Pose2 | None = None  # world -> odom: the start pose in the simulated room
    last_time: float = 0.0
    first_time: float | None = None


class Translator:
    """Turns project payloads into viewer messages; ``state`` keeps the newest of each."""

    def __init__(self, geometry: RobotGeometry | None = None, scenario=None,
                 occupancy_threshold: int = 128) -> None:
        self.geometry = geometry or RobotGeometry()
        self.scenario = scenario
        self.threshold = occupancy_threshold
        self.state = ViewState()
        self.rejected = 0
        if scenario is not None:
            self.state.anchor = (scenario.start.x, scenario.start.y, scenario.start.theta)
        self._next_scene = 0.0
        self._next_truth = 0.0
        self._next_head = 0.0
        self._handlers = {
            "camera/frame": self._on_frame, "camera/reading": self._on_camera,
            "camera/state": self._on_camera_state, "sonar/reading": self._on_sonar,
            "fusion/estimate": self._on_estimate, "planner/map": self._on_map,
            "planner/state": self._on_planner, "motion/state": self._on_motion,
            "motion/result": self._on_result, "sim/truth": self._on_truth,
            "supervisor/estop": self._on_estop,
        }

    # --- entry points ----------------------------------------------------------------------

    def feed(self, key: str, payload: bytes, log_time_ns: int) -> list[VizMessage]:
        """The viewer messages one bus payload gives rise to (none for other keys or bad data)."""
        handler = self._handlers.get(key)
        if handler is None:
            return []
        try:
            message = msgspec.json.decode(payload, type=SCHEMAS[key])
        except (msgspec.ValidationError, msgspec.DecodeError, ValueError):
            self.rejected += 1
            return []
        now = log_time_ns / 1e9
        self.state.last_time = now
        if self.state.first_time is None:
            self.state.first_time = now
        out: list[tuple[str, dict | msgspec.Struct]] = list(handler(message, now))
        if now >= self._next_scene:
            self._next_scene = now + SCENE_PERIOD_S
            out += self._full_scene(now)
        return [VizMessage(topic, log_time_ns, msgspec.json.encode(body)) for topic, body in out]

    def feed_status(self, payload: bytes, log_time_ns: int) -> list[VizMessage]:
        """The supervisor's status (a query answer, not a bus message) as the agent table."""
        try:
            status = msgspec.json.decode(payload)
            rows = [AgentRow(agent=name, pid=a.get("pid"), state=str(a.get("state", "")),
                             restarts=int(a.get("restarts", 0)), health=str(a.get("health", "")),
                             last_error=str(a.get("last_error", "")))
                    for name, a in status["agents"].items()]
            table = AgentTable(stamp=log_time_ns / 1e9, supervisor=str(status.get("state", "")),
                               estop=bool(status.get("estop")),
                               estop_reason=str(status.get("estop_reason", "")), agents=rows)
        except (msgspec.DecodeError, KeyError, AttributeError, TypeError, ValueError):
            self.rejected += 1
            return []
        self.state.agents = table
        return [VizMessage("/viz/agents", log_time_ns, msgspec.json.encode(table))]

    # --- handlers ----------------------------------------------------------------------------

    def _on_frame(self, m: CameraFrame, now: float):
        self.state.frame = m
        yield "/viz/camera", fx.compressed_image(m.stamp or now, CAMERA, m.jpeg)

    def _on_camera(self, m: AbstractReading, now: float):
        self.state.camera = m
        yield "/viz/readings", self.readings(now)

    def _on_camera_state(self, m: CameraState, now: float):
        changed = self.state.camera_state is None or self.state.camera_state.state != m.state
        self.state.camera_state = m
        if now >= self._next_head:
            self._next_head = now + HEAD_PERIOD_S
            yield "/viz/tf", self._head_tf(now)
        if changed:
            yield "/viz/behaviour", self.behaviour(now)

    def _on_sonar(self, m: SonarReading, now: float):
        self.state.sonar = m
        yield "/viz/readings", self.readings(now)
        yield "/viz/scene", fx.scene_update([self._sonar_entity(now)])

    def _on_estimate(self, m: FusionEstimate, now: float):
        s = self.state
        s.estimate = m
        t, o = m.target, m.obstacle
        point = FusedSeries(stamp=m.stamp or now)
        if t.valid:
            point.target_distance, point.target_sigma_distance = t.distance, t.sigma_distance
            point.target_angle_deg = math.degrees(t.angle)
            point.target_sigma_angle_deg = math.degrees(t.sigma_angle)
            s.target_odom = compose(s.pose, (*polar(t.distance, t.angle), 0.0))[:2]
        if o.valid:
            point.obstacle_distance, point.obstacle_sigma_distance = o.distance, o.sigma_distance
            point.obstacle_angle_deg = math.degrees(o.angle)
            point.obstacle_sigma_angle_deg = math.degrees(o.sigma_angle)
        s.series.append((now, point))
        yield "/viz/fused", point
        yield "/viz/readings", self.readings(now)
        yield "/viz/behaviour", self.behaviour(now)
        yield "/viz/scene", fx.scene_update(self._belief_entities(now))

    def _on_map(self, m: PlannerMap, now: float):
        s = self.state
        s.map = m
        planner_pose = (m.robot_x, m.robot_y, m.robot_theta)
        if not s.trail:  # the first pose known: the trail starts here
            s.pose = planner_pose
            s.trail.append(planner_pose[:2])
        elif planner_pose != s.pose:  # the planner's dead reckoning is the authority
            self._move_to(planner_pose)
        yield "/viz/map", self.grid_message(m, now)
        yield "/viz/tf", self._robot_tf(now)

    def _on_planner(self, m: PlannerState, now: float):
        self.state.planner = m
        yield "/viz/behaviour", self.behaviour(now)

    def _on_motion(self, m: MotionState, now: float):
        previous = self.state.motion
        self.state.motion = m
        if previous is None or (previous.state, previous.move) != (m.state, m.move):
            yield "/viz/behaviour", self.behaviour(now)

    def _on_result(self, m: MoveResult, now: float):
        pose = self.state.pose
        for move in completed_moves(m, self.geometry.step_m):
            pose = apply_move(pose, move.move, self.geometry)
        if pose != self.state.pose:
            self._move_to(pose)
            yield "/viz/tf", self._robot_tf(now)
            yield "/viz/scene", fx.scene_update([self._trail_entity(now)])
            yield "/viz/behaviour", self.behaviour(now)

    def _on_truth(self, m: Truth, now: float):
        s = self.state
        first = s.truth is None
        s.truth = m
        if self.state.anchor is None:  # no scenario known: anchor odometry at the first truth
            self.state.anchor = compose((m.robot.x, m.robot.y, m.robot.theta), inverse(s.pose))
        if now >= self._next_truth:
            self._next_truth = now + TRUTH_PERIOD_S
            yield "/viz/tf", fx.frame_transform(m.stamp or now, WORLD, ROBOT_TRUTH, m.robot.x,
                                                m.robot.y, m.robot.theta)
        if first:
            yield "/viz/tf", self._anchor_tf(now)

    def _on_estop(self, m: EStop, now: float):
        changed = self.state.estop is None or self.state.estop.engaged != m.engaged
        self.state.estop = m
        if changed:
            yield "/viz/behaviour", self.behaviour(now)

    # --- derived messages ---------------------------------------------------------------------

    def _move_to(self, pose: Pose2) -> None:
        """A new pose; the trail starts at the first pose known (the start, for a view that
        ran from the start; a view joining later does not invent the path before it)."""
        trail = self.state.trail
        if not trail:
            trail.append(self.state.pose[:2])
        self.state.pose = pose
        if (pose[0], pose[1]) != trail[-1]:
            trail.append((pose[0], pose[1]))

    def readings(self, now: float) -> ReadingsTable:
        """The thesis's readings table: sensors and fused outputs, then the fuzzy weights."""
        s = self.state
        rows = [_row("sonar", s.sonar, now), _row("camera", s.camera, now)]
        weights: list[WeightRow] = []
        gate: dict[str, bool] = {}
        if s.estimate is not None:
            rows += [_row("fused target", s.estimate.target, now),
                     _row("fused obstacle", s.estimate.obstacle, now)]
            for quantity, per_source in s.estimate.weights.items():
                weights.append(WeightRow(
                    quantity=quantity, sonar=per_source.get("sonar", 0.0),
                    camera=per_source.get("camera", 0.0),
                    predicted_target=per_source.get("predicted_target", 0.0),
                    predicted_obstacle=per_source.get("predicted_obstacle", 0.0)))
            gate = dict(s.estimate.gate)
        return ReadingsTable(stamp=now, rows=rows, weights=weights, gate=gate)

    def behaviour(self, now: float) -> Behaviour:
        s = self.state
        x, y, th = s.pose
        return Behaviour(
            stamp=now, planner=s.planner.state if s.planner else "",
            behaviour=s.estimate.behaviour if s.estimate else (s.planner.behaviour if s.planner else ""),
            best_sequence=" ".join(s.planner.best_sequence) if s.planner else "",
            motion=s.motion.state if s.motion else "", move=(s.motion.move or "") if s.motion else "",
            camera=s.camera_state.state if s.camera_state else "",
            estop=bool(s.estop and s.estop.engaged), pose_x=x, pose_y=y,
            pose_theta_deg=math.degrees(th))

    def grid_message(self, m: PlannerMap, now: float) -> dict:
        rgba = map_colours(m)
        potential = np.frombuffer(m.potential, np.uint8).reshape(m.height, m.width)
        occupancy = np.frombuffer(m.occupancy, np.uint8).reshape(m.height, m.width)
        cells = np.dstack([rgba, potential, occupancy]).astype(np.uint8)
        fields = [("red", fx.UINT8), ("green", fx.UINT8), ("blue", fx.UINT8), ("alpha", fx.UINT8),
                  ("potential", fx.UINT8), ("occupancy", fx.UINT8)]
        return fx.grid(m.stamp or now, ODOM, (m.origin_x, m.origin_y), m.resolution, m.width,
                       fields, cells.tobytes())

    # --- transforms ---------------------------------------------------------------------------

    def _robot_tf(self, now: float) -> dict:
        x, y, th = self.state.pose
        return fx.frame_transform(now, ODOM, ROBOT, x, y, th)

    def _anchor_tf(self, now: float) -> dict:
        x, y, th = self.state.anchor or (0.0, 0.0, 0.0)
        return fx.frame_transform(now, WORLD, ODOM, x, y, th)

    def _head_tf(self, now: float) -> dict:
        cs = self.state.camera_state
        pan = (cs.pan or 0.0) if cs else 0.0
        tilt = (cs.tilt or 0.0) if cs else 0.0
        return fx.frame_transform(now, ROBOT, CAMERA, 0.0, 0.0, pan,
                                  z=self.geometry.camera_height_m, pitch=-tilt)

    # --- scene --------------------------------------------------------------------------------

    def _full_scene(self, now: float) -> list[tuple[str, dict]]:
        entities = [self._robot_entity(now, ROBOT, "robot", _BLUE), self._trail_entity(now),
                    self._sonar_entity(now), *self._belief_entities(now)]
        if self.state.map is not None:
            entities.append(self._obstacle_entity(now, self.state.map))
        if self.state.truth is not None:
            entities += [self._robot_entity(now, ROBOT_TRUTH, "robot_truth", _GREY),
                         self._truth_ball_entity(now, self.state.truth)]
            if self.scenario is not None:
                entities.append(self._room_entity(now))
        out: list[tuple[str, dict]] = [("/viz/scene", fx.scene_update(entities)),
                                       ("/viz/tf", self._robot_tf(now))]
        if self.state.anchor is not None:
            out.append(("/viz/tf", self._anchor_tf(now)))
        return out

    def _robot_entity(self, now: float, frame: str, entity_id: str, rgba: dict) -> dict:
        g = self.geometry
        length = g.body_front_m + g.body_rear_m
        centre = (g.body_front_m - g.body_rear_m) / 2.0
        return fx.entity(now, frame, entity_id,
                         cubes=[fx.cube(centre, 0.0, 0.1, 0.0, (length, g.body_width_m, 0.2), rgba)],
                         arrows=[fx.arrow(0.0, 0.0, 0.22, 0.0, 0.4, _WHITE)])

    def _trail_entity(self, now: float) -> dict:
        points = [(x, y, 0.01) for x, y in self.state.trail] or [(*self.state.pose[:2], 0.01)]
        if len(points) == 1:
            points.append(points[0])
        return fx.entity(now, ODOM, "trail", lines=[fx.line(points, _RED, 0.03)])

    def _sonar_entity(self, now: float) -> dict:
        r = self.state.sonar
        lines, cylinders = [], []
        if r is not None and r.valid:
            x, y = polar(r.distance, r.angle)  # type: ignore[arg-type]
            z = self.geometry.sonar_height_m
            lines = [fx.line([(self.geometry.sonar_offset_m, 0.0, z), (x, y, z)], _CYAN, 0.015)]
            cylinders = [fx.disc(x, y, z, max(r.sigma_distance or 0.0, 0.01), 0.01, _CYAN)]
        return fx.entity(now, ROBOT, "sonar", lines=lines, cylinders=cylinders)

    def _belief_entities(self, now: float) -> list[dict]:
        """The believed ball (newest valid fused target, kept when the camera loses it) and
        obstacle, each with a disc of radius σ_distance."""
        s = self.state
        ball: list[dict] = []
        ball_spread: list[dict] = []
        obstacle: list[dict] = []
        obstacle_spread: list[dict] = []
        if s.target_odom is not None:
            x, y = s.target_odom
            ball = [fx.sphere(x, y, BALL_RADIUS_M, 2 * BALL_RADIUS_M, _ORANGE)]
        if s.estimate is not None:
            t, o = s.estimate.target, s.estimate.obstacle
            if t.valid and s.target_odom is not None:
                ball_spread = [fx.disc(*s.target_odom, 0.005, t.sigma_distance, 0.01,
                                       fx.color(1.0, 0.55, 0.0, 0.3))]
            if o.valid:
                ox, oy, _ = compose(s.pose, (*polar(o.distance, o.angle), 0.0))
                obstacle = [fx.cube(ox, oy, 0.15, 0.0, (0.06, 0.06, 0.3), _CYAN)]
                obstacle_spread = [fx.disc(ox, oy, 0.005, o.sigma_distance, 0.01,
                                           fx.color(0.0, 0.8, 0.9, 0.25))]
        return [fx.entity(now, ODOM, "ball_belief", spheres=ball, cylinders=ball_spread),
                fx.entity(now, ODOM, "obstacle_belief", cubes=obstacle, cylinders=obstacle_spread)]

    def _obstacle_entity(self, now: float, m: PlannerMap) -> dict:
        """Believed obstacle cells (belief at or above the planner's threshold), one cube per
        run of neighbouring cells in a map row, so a wall is a few cubes, not hundreds."""
        occupancy = np.frombuffer(m.occupancy, np.uint8).reshape(m.height, m.width)
        res = m.resolution
        cubes: list[dict] = []
        for r, row in enumerate(occupancy >= self.threshold):
            padded = np.concatenate([[False], row, [False]])
            edges = np.flatnonzero(padded[1:] != padded[:-1])
            for start, stop in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
                cubes.append(fx.cube(m.origin_x + (start + stop) / 2 * res,
                                     m.origin_y + (r + 0.5) * res, 0.1, 0.0,
                                     ((stop - start) * res, res, 0.2), fx.color(0.15, 0.15, 0.15, 0.8)))
                if len(cubes) >= OBSTACLE_CUBES_MAX:
                    return fx.entity(now, ODOM, "obstacles", cubes=cubes)
        return fx.entity(now, ODOM, "obstacles", cubes=cubes)

    def _truth_ball_entity(self, now: float, m: Truth) -> dict:
        return fx.entity(now, WORLD, "ball_truth",
                         spheres=[fx.sphere(m.ball.x, m.ball.y, m.ball.radius, 2 * m.ball.radius, _RED)])

    def _room_entity(self, now: float) -> dict:
        lines = []
        for points, _height in self.scenario.solid_polygons():
            loop = [(x, y, 0.02) for x, y in points] + [(points[0][0], points[0][1], 0.02)]
            lines.append(fx.line(loop, _WALL, 0.03))
        cylinders = [fx.disc(c.x, c.y, c.height / 2, c.radius, c.height, _WALL)
                     for c in self.scenario.circles]
        return fx.entity(now, WORLD, "room", lines=lines, cylinders=cylinders)


def _row(sensor: str, r: AbstractReading | None, now: float) -> ReadingRow:
    if r is None:
        return ReadingRow(sensor=sensor, valid=False, status="none yet")
    row = ReadingRow(sensor=sensor, valid=r.valid, status=r.status,
                     age_s=round(max(0.0, now - r.stamp), 3) if r.stamp else None)
    if r.valid:
        row.distance_m, row.sigma_distance_m = r.distance, r.sigma_distance
        row.angle_deg = math.degrees(r.angle)  # type: ignore[arg-type]
        row.sigma_angle_deg = math.degrees(r.sigma_angle)  # type: ignore[arg-type]
    return row


def map_colours(m: PlannerMap) -> np.ndarray:
    """(H, W, 4) RGBA of a planner map: the log-scaled potential through viridis, stretched
    over the free cells as ``pneurob plan`` draws a field, blocked cells black."""
    potential = np.frombuffer(m.potential, np.uint8).reshape(m.height, m.width).astype(float)
    occupancy = np.frombuffer(m.occupancy, np.uint8).reshape(m.height, m.width)
    blocked = occupancy == 255
    free = potential[(~blocked) & (potential > 0)]
    lo = float(free.min()) if free.size else 0.0
    hi = float(free.max()) if free.size else 255.0
    norm = np.clip((potential - lo) / max(hi - lo, 1.0), 0.0, 1.0)
    bgr = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    rgba = np.dstack([bgr[..., ::-1], np.full(potential.shape, 255, np.uint8)])
    rgba[blocked] = (0, 0, 0, 255)
    return rgba
