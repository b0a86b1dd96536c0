"""The simulated room: walls, obstacles, the red ball, and the robot's start pose.

Scenarios are TOML files (``sim/scenarios/*.toml``). The geometry is 2-D in metres with
heights kept for the sensors (a sonar beam passes over an obstacle lower than the sensors,
the camera sees it). Everything is reduced to line segments and circles so that the
sonar model, the renderer and the collision check share one description of the world.

Keys (all optional but ``[robot]`` and ``[ball]``): ``name``, ``description``, ``light``
(0..1.5), ``temperature_k``; ``[room]`` width/height; ``[robot]`` x, y, theta_deg (start
pose); ``[ball]`` x, y, radius; ``[[walls]]`` x0, y0, x1, y1, thickness, height;
``[[polygons]]`` points, height; ``[[circles]]`` x, y, radius, height.

Moving the ball (optional, for the continuous mode, thesis ch. 8): ``[[ball_moves]]``, in
order, each ``x``, ``y`` (where the ball is put) and when: ``at_s`` (robot seconds after the
world started) and/or ``within_m`` (the robot's reference point came this close to the
ball), then ``delay_s`` more robot seconds (default 0). A move needs ``at_s`` or
``within_m``. The world process moves the ball; the simulated sensors follow it.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np


class ScenarioError(ValueError):
    """A scenario file that cannot describe a room; the message names the problem."""


@dataclass(frozen=True)
class Wall:
    x0: float
    y0: float
    x1: float
    y1: float
    thickness: float = 0.10
    height: float = 1.0

    def polygon(self) -> list[tuple[float, float]]:
        """The wall as a rectangle around its centre line."""
        dx, dy = self.x1 - self.x0, self.y1 - self.y0
        length = math.hypot(dx, dy)
        nx, ny = -dy / length * self.thickness / 2, dx / length * self.thickness / 2
        return [
            (self.x0 + nx, self.y0 + ny),
            (self.x1 + nx, self.y1 + ny),
            (self.x1 - nx, self.y1 - ny),
            (self.x0 - nx, self.y0 - ny),
        ]


@dataclass(frozen=True)
class PolygonObstacle:
    points: tuple[tuple[float, float], ...]
    height: float = 0.5


@dataclass(frozen=True)
class CircleObstacle:
    x: float
    y: float
    radius: float
    height: float = 0.5


@dataclass(frozen=True)
class Ball:
    """The target: a basketball painted red (thesis ch. 1), radius about 0.12 m."""

    x: float
    y: float
    radius: float = 0.12


@dataclass(frozen=True)
class BallMove:
    """The ball is put at (x, y) once its condition holds (see the module docstring)."""

    x: float
    y: float
    at_s: float | None = None
    within_m: float | None = None
    delay_s: float = 0.0


@dataclass(frozen=True)
class StartPose:
    x: float
    y: float
    theta: float  # radians, counter-clockwise from +x


@dataclass
class Scenario:
    name: str
    width: float
    height: float
    start: StartPose
    ball: Ball
    walls: list[Wall] = field(default_factory=list)
    polygons: list[PolygonObstacle] = field(default_factory=list)
    circles: list[CircleObstacle] = field(default_factory=list)
    light: float = 1.0  # 0 = dark, 1 = good laboratory light
    temperature_k: float = 293.0
    # [floor] / [slider] (optional): what the robot's slip depends on (sim/mechanics.py)
    floor_friction: float = 0.4  # sliding friction of the feet on this floor
    slider_step_speed: float = 1.0  # slider speed relative to the thesis's stifled valves (ch. 2)
    slider_turn_speed: float = 1.0
    description: str = ""
    ball_moves: list[BallMove] = field(default_factory=list)

    def solid_polygons(self) -> list[tuple[list[tuple[float, float]], float]]:
        """Every polygonal solid (room border walls, inner walls, obstacles) with its height."""
        t = 0.10
        w, h = self.width, self.height
        border = [
            Wall(-t / 2, 0, w + t / 2, 0, t, 1.0),
            Wall(w, -t / 2, w, h + t / 2, t, 1.0),
            Wall(w + t / 2, h, -t / 2, h, t, 1.0),
            Wall(0, h + t / 2, 0, -t / 2, t, 1.0),
        ]
        solids = [(wall.polygon(), wall.height) for wall in border + self.walls]
        solids += [(list(p.points), p.height) for p in self.polygons]
        return solids

    def segments(self, min_height: float = 0.0) -> np.ndarray:
        """All solid edges taller than ``min_height`` as an (N, 5) array x0, y0, x1, y1, height."""
        rows = []
        for points, height in self.solid_polygons():
            if height < min_height:
                continue
            for i, (x0, y0) in enumerate(points):
                x1, y1 = points[(i + 1) % len(points)]
                rows.append((x0, y0, x1, y1, height))
        return np.asarray(rows, dtype=float).reshape(-1, 5)

    def circle_array(self, min_height: float = 0.0) -> np.ndarray:
        """Circular obstacles as an (N, 4) array x, y, radius, height."""
        rows = [(c.x, c.y, c.radius, c.height) for c in self.circles if c.height >= min_height]
        return np.asarray(rows, dtype=float).reshape(-1, 4)

    def clearance(self, x: float, y: float) -> float:
        """Distance from a point to the nearest solid (negative inside one); ball excluded."""
        best = math.inf
        for points, _ in self.solid_polygons():
            d = _polygon_distance(points, x, y)
            best = min(best, d)
        for c in self.circles:
            best = min(best, math.hypot(x - c.x, y - c.y) - c.radius)
        return best


def _segment_distance(x0: float, y0: float, x1: float, y1: float, px: float, py: float) -> float:
    dx, dy = x1 - x0, y1 - y0
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((px - x0) * dx + (py - y0) * dy) / length2))
    return math.hypot(px - (x0 + t * dx), py - (y0 + t * dy))


def point_in_polygon(points: list[tuple[float, float]], x: float, y: float) -> bool:
    """Even-odd rule point-in-polygon test."""
    inside = False
    n = len(points)
    for i in range(n):
        x0, y0 = points[i]
        x1, y1 = points[(i + 1) % n]
        if (y0 > y) != (y1 > y) and x < (x1 - x0) * (y - y0) / (y1 - y0) + x0:
            inside = not inside
    return inside


def _polygon_distance(points: list[tuple[float, float]], x: float, y: float) -> float:
    d = min(
        _segment_distance(*points[i], *points[(i + 1) % len(points)], x, y)
        for i in range(len(points))
    )
    return -d if point_in_polygon(points, x, y) else d


def raycast(
    segments: np.ndarray, circles: np.ndarray, ox: float, oy: float, angle: float
) -> tuple[float, float]:
    """Distance along a ray to the first solid and the incidence angle there (radians, 0 = normal).

    Returns ``(inf, nan)`` when the ray hits nothing.
    """
    dx, dy = math.cos(angle), math.sin(angle)
    best, incidence = math.inf, math.nan
    if len(segments):
        x0, y0, x1, y1 = segments[:, 0], segments[:, 1], segments[:, 2], segments[:, 3]
        ex, ey = x1 - x0, y1 - y0
        denom = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x0 - ox) * ey - (y0 - oy) * ex) / denom
            u = ((x0 - ox) * dy - (y0 - oy) * dx) / denom
        ok = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
        if ok.any():
            idx = np.where(ok)[0][np.argmin(t[ok])]
            best = float(t[idx])
            length = math.hypot(ex[idx], ey[idx])
            cos_inc = abs(dx * ey[idx] - dy * ex[idx]) / length
            incidence = math.acos(min(1.0, cos_inc))
    for cx, cy, r, _ in circles:
        fx, fy = ox - cx, oy - cy
        b = fx * dx + fy * dy
        c = fx * fx + fy * fy - r * r
        disc = b * b - c
        if disc < 0:
            continue
        t = -b - math.sqrt(disc)
        if 1e-9 < t < best:
            best = t
            hx, hy = ox + t * dx - cx, oy + t * dy - cy
            cos_inc = abs(hx * dx + hy * dy) / r
            incidence = math.acos(min(1.0, cos_inc))
    return best, incidence


# --- loading ---------------------------------------------------------------------------------


def _number(table: dict, key: str, where: str, default: float | None = None) -> float:
    if key not in table:
        if default is None:
            raise ScenarioError(f"{where}: missing number {key!r}")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{where}.{key}: expected a finite number, got {value!r}")
    return float(value)


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise ScenarioError(f"{where}: unknown key {sorted(unknown)[0]!r}")


def parse_scenario(data: dict, name: str = "scenario") -> Scenario:
    """Build and validate a Scenario from a parsed TOML table."""
    _check_keys(
        data,
        {"name", "description", "room", "robot", "ball", "walls", "polygons", "circles",
         "light", "temperature_k", "floor", "slider", "ball_moves"},
        name,
    )
    room = data.get("room", {})
    _check_keys(room, {"width", "height"}, "room")
    robot = data.get("robot")
    ball = data.get("ball")
    if not isinstance(robot, dict):
        raise ScenarioError(f"{name}: missing [robot] table with the start pose")
    if not isinstance(ball, dict):
        raise ScenarioError(f"{name}: missing [ball] table")
    _check_keys(robot, {"x", "y", "theta_deg"}, "robot")
    floor, slider = data.get("floor", {}), data.get("slider", {})
    if not isinstance(floor, dict) or not isinstance(slider, dict):
        raise ScenarioError(f"{name}: [floor] and [slider] must be tables")
    _check_keys(floor, {"friction"}, "floor")
    _check_keys(slider, {"step_speed", "turn_speed"}, "slider")
    _check_keys(ball, {"x", "y", "radius"}, "ball")
    scenario = Scenario(
        name=str(data.get("name", name)),
        description=str(data.get("description", "")),
        width=_number(room, "width", "room"),
        height=_number(room, "height", "room"),
        start=StartPose(
            _number(robot, "x", "robot"),
            _number(robot, "y", "robot"),
            math.radians(_number(robot, "theta_deg", "robot", 0.0)),
        ),
        ball=Ball(_number(ball, "x", "ball"), _number(ball, "y", "ball"),
                  _number(ball, "radius", "ball", 0.12)),
        light=_number(data, "light", name, 1.0),
        temperature_k=_number(data, "temperature_k", name, 293.0),
        floor_friction=_number(floor, "friction", "floor", 0.4),
        slider_step_speed=_number(slider, "step_speed", "slider", 1.0),
        slider_turn_speed=_number(slider, "turn_speed", "slider", 1.0),
    )
    for i, wall in enumerate(data.get("walls", [])):
        where = f"walls[{i}]"
        _check_keys(wall, {"x0", "y0", "x1", "y1", "thickness", "height"}, where)
        w = Wall(*(_number(wall, k, where) for k in ("x0", "y0", "x1", "y1")),
                 thickness=_number(wall, "thickness", where, 0.10),
                 height=_number(wall, "height", where, 1.0))
        if math.hypot(w.x1 - w.x0, w.y1 - w.y0) == 0:
            raise ScenarioError(f"{where}: wall has zero length")
        scenario.walls.append(w)
    for i, poly in enumerate(data.get("polygons", [])):
        where = f"polygons[{i}]"
        _check_keys(poly, {"points", "height"}, where)
        points = poly.get("points", [])
        if len(points) < 3 or any(len(p) != 2 for p in points):
            raise ScenarioError(f"{where}.points: need at least 3 [x, y] pairs")
        pts = tuple((float(p[0]), float(p[1])) for p in points)
        scenario.polygons.append(PolygonObstacle(pts, _number(poly, "height", where, 0.5)))
    for i, circ in enumerate(data.get("circles", [])):
        where = f"circles[{i}]"
        _check_keys(circ, {"x", "y", "radius", "height"}, where)
        radius = _number(circ, "radius", where)
        if radius <= 0:
            raise ScenarioError(f"{where}.radius: must be > 0")
        scenario.circles.append(CircleObstacle(_number(circ, "x", where), _number(circ, "y", where),
                                               radius, _number(circ, "height", where, 0.5)))
    moves = data.get("ball_moves", [])
    if not isinstance(moves, list):
        raise ScenarioError(f"{name}: ball_moves must be an array of tables ([[ball_moves]])")
    for i, move in enumerate(moves):
        where = f"ball_moves[{i}]"
        if not isinstance(move, dict):
            raise ScenarioError(f"{where}: expected a table")
        _check_keys(move, {"x", "y", "at_s", "within_m", "delay_s"}, where)
        at = _number(move, "at_s", where) if "at_s" in move else None
        within = _number(move, "within_m", where) if "within_m" in move else None
        if at is None and within is None:
            raise ScenarioError(f"{where}: needs at_s or within_m (when the ball is moved)")
        delay = _number(move, "delay_s", where, 0.0)
        if (at is not None and at < 0) or (within is not None and within <= 0) or delay < 0:
            raise ScenarioError(f"{where}: at_s and delay_s must be >= 0, within_m > 0")
        scenario.ball_moves.append(BallMove(_number(move, "x", where), _number(move, "y", where),
                                            at, within, delay))
    _validate(scenario)
    return scenario


class BallScript:
    """Plays a scenario's ball moves against the robot's true pose and the robot time.

    ``step`` returns the move that takes effect now (the world then puts the ball there),
    or None; ``done`` counts the moves made, so a restarted world continues the script.
    """

    def __init__(self, moves: list[BallMove], done: int = 0) -> None:
        self.moves = moves
        self.done = done
        self.armed_at: float | None = None

    def step(self, t: float, robot: tuple[float, float], ball: Ball) -> BallMove | None:
        if self.done >= len(self.moves):
            return None
        move = self.moves[self.done]
        if self.armed_at is None:
            due = move.at_s is None or t >= move.at_s
            near = move.within_m is None or math.hypot(robot[0] - ball.x,
                                                       robot[1] - ball.y) <= move.within_m
            if due and near:
                self.armed_at = t
        if self.armed_at is not None and t >= self.armed_at + move.delay_s:
            self.done += 1
            self.armed_at = None
            return move
        return None


def _validate(s: Scenario) -> None:
    if s.width <= 0 or s.height <= 0:
        raise ScenarioError("room: width and height must be > 0")
    if not (0 < s.start.x < s.width and 0 < s.start.y < s.height):
        raise ScenarioError(f"robot: start ({s.start.x}, {s.start.y}) is outside the room")
    if s.clearance(s.start.x, s.start.y) < ROBOT_CLEARANCE_M:
        raise ScenarioError(
            f"robot: start ({s.start.x}, {s.start.y}) is inside or touching an obstacle"
        )
    if s.clearance(s.ball.x, s.ball.y) < s.ball.radius:
        raise ScenarioError(f"ball: ({s.ball.x}, {s.ball.y}) is inside an obstacle")
    for i, m in enumerate(s.ball_moves):
        if not (0 < m.x < s.width and 0 < m.y < s.height) or s.clearance(m.x, m.y) < s.ball.radius:
            raise ScenarioError(f"ball_moves[{i}]: ({m.x}, {m.y}) is outside the room or inside "
                                "an obstacle")
    if not 0.05 <= s.floor_friction <= 2.0:
        raise ScenarioError(f"floor.friction: expected 0.05..2, got {s.floor_friction}")
    for key, value in (("step_speed", s.slider_step_speed), ("turn_speed", s.slider_turn_speed)):
        if not 0.1 <= value <= 10.0:
            raise ScenarioError(f"slider.{key}: expected 0.1..10, got {value}")
    if not 0.0 <= s.light <= 1.5:
        raise ScenarioError(f"light: expected 0..1.5, got {s.light}")


# The robot's reference point (camera socle base) is 0.30 m behind the front feet
# (thesis ch. 6, "Grid parameters"): keep at least that much room around the start.
ROBOT_CLEARANCE_M = 0.30


def scenario_names() -> list[str]:
    folder = resources.files("pneurob.sim") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``thesis-room``) or any TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        candidate = resources.files("pneurob.sim") / "scenarios" / f"{name_or_path}.toml"
        if not candidate.is_file():
            raise ScenarioError(
                f"unknown scenario {str(name_or_path)!r}; shipped: {', '.join(scenario_names())}"
            )
        text = candidate.read_text()
    else:
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"cannot read scenario {path}: {exc.strerror}") from None
        except UnicodeDecodeError as exc:  # found by tests/test_fuzz.py: TOML is UTF-8
            raise ScenarioError(f"{path}: not UTF-8 text (byte {exc.start}), so not TOML") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{name_or_path}: not valid TOML: {exc}") from None
    return parse_scenario(data, path.stem)
