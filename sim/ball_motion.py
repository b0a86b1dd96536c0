"""Balls that move during a run (the thesis's continuous operation, ch. 8).

The thesis's continuous mode keeps the camera tracking after the target is reached and walks
again when somebody moves the ball. A scenario says when and where with an optional array of
tables, ``[[ball_moves]]``, each one relocation of the ball:

```toml
[[ball_moves]]
when_robot_within_m = 0.9   # trigger: the robot's reference point this close to the ball
x = 1.2                     # where the ball is put (m)
y = 3.8
```

or ``at_s = 60.0`` (robot seconds since the start) instead of the distance trigger. The moves
happen in order, each armed once the previous one happened. Files without the key are
unchanged; ``load_room`` reads both kinds (``sim.scenario.load_scenario`` reads the static
part only, the key is not part of its format yet: docs/scenarios.md).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .scenario import Ball, Scenario, ScenarioError, parse_scenario

KEY = "ball_moves"


@dataclass(frozen=True)
class BallMove:
    x: float
    y: float
    at_s: float | None = None
    when_robot_within_m: float | None = None

    def due(self, robot_time_s: float, robot_xy: tuple[float, float], ball: Ball) -> bool:
        if self.at_s is not None and robot_time_s >= self.at_s:
            return True
        if self.when_robot_within_m is not None:
            return math.dist(robot_xy, (ball.x, ball.y)) <= self.when_robot_within_m
        return False


def parse_ball_moves(items: object, where: str = KEY) -> list[BallMove]:
    if not isinstance(items, list):
        raise ScenarioError(f"{where}: expected an array of tables [[{KEY}]]")
    moves = []
    for i, item in enumerate(items):
        at = f"{where}[{i}]"
        if not isinstance(item, dict):
            raise ScenarioError(f"{at}: expected a table")
        unknown = set(item) - {"x", "y", "at_s", "when_robot_within_m"}
        if unknown:
            raise ScenarioError(f"{at}: unknown key {sorted(unknown)[0]!r}")
        vals = {}
        for key in ("x", "y", "at_s", "when_robot_within_m"):
            v = item.get(key)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ScenarioError(f"{at}.{key}: expected a finite number, got {v!r}")
            vals[key] = float(v)
        if "x" not in vals or "y" not in vals:
            raise ScenarioError(f"{at}: needs x and y")
        if ("at_s" in vals) == ("when_robot_within_m" in vals):
            raise ScenarioError(f"{at}: give exactly one trigger, at_s or when_robot_within_m")
        if vals.get("when_robot_within_m", 1.0) <= 0 or vals.get("at_s", 0.0) < 0:
            raise ScenarioError(f"{at}: trigger must be positive")
        moves.append(BallMove(**vals))
    return moves


def check_ball_moves(scenario: Scenario, moves: list[BallMove]) -> None:
    """Every new position lies in the room, outside every solid."""
    for i, m in enumerate(moves):
        if not (0 < m.x < scenario.width and 0 < m.y < scenario.height):
            raise ScenarioError(f"{KEY}[{i}]: ({m.x}, {m.y}) is outside the room")
        if scenario.clearance(m.x, m.y) < scenario.ball.radius:
            raise ScenarioError(f"{KEY}[{i}]: ({m.x}, {m.y}) is inside an obstacle")


def parse_room(data: dict, name: str = "scenario") -> tuple[Scenario, list[BallMove]]:
    """A scenario table with the optional ``[[ball_moves]]``."""
    data = dict(data)
    moves = parse_ball_moves(data.pop(KEY)) if KEY in data else []
    scenario = parse_scenario(data, name)
    check_ball_moves(scenario, moves)
    return scenario, moves


def load_room(path: str | Path) -> tuple[Scenario, list[BallMove]]:
    """A scenario file (by path) with its ball moves, if any."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario {p}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    return parse_room(data, p.stem)
