"""Candidate move sequences and their collision check (thesis ch. 3 and ch. 6).

The robot only steps 23 cm forward or back or turns 16° on the spot (thesis ch. 2). The
planner scores short sequences of these moves by the potential where they end and executes
only the first move of the best one (thesis ch. 3), then re-plans with the new readings.

Obstacles in the grid are already grown by the robot's radius plus the security distance, so
the robot is a point there (thesis appendix D, grid navigation): a step is free when the
reference point's straight path crosses no blocked cell, a turn on the spot when the point's
cell is free.

The bumper sits 36 cm ahead of the reference point (ch. 2), further than the 22.5 cm growth,
so a forward step is also checked as a footprint: the bumper's sweep must cross no mapped
(ungrown) obstacle cell, and the bumper's width must stay clear of the ball by its radius
plus a margin. This is what stops a run at the ball without touching it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from pneurob.blackboard.robot import RobotGeometry, wrap_angle
from pneurob.blackboard.schemas import INVERSE, MOVES, STEPS, TURNS

Pose = tuple[float, float, float]


def candidate_sequences(depth: int, max_turns: int) -> list[tuple[str, ...]]:
    """Every sequence up to ``depth`` moves without a move undone by the next one, plus
    "k turns then one step" for k up to ``max_turns`` in both directions."""
    if depth < 1:
        raise ValueError(f"sequence depth must be >= 1, got {depth}")
    seqs: list[tuple[str, ...]] = []
    for n in range(1, depth + 1):
        for seq in itertools.product(MOVES, repeat=n):
            if any(INVERSE[a] == b for a, b in itertools.pairwise(seq)):
                continue
            seqs.append(seq)
    for k in range(1, max_turns + 1):
        for turn in TURNS:
            for step in STEPS:
                seqs.append((turn,) * k + (step,))
    return list(dict.fromkeys(seqs))


def apply_move(pose: Pose, move: str, geometry: RobotGeometry) -> Pose:
    """Dead reckoning of one complete move (RobotGeometry.move_delta is robot-frame)."""
    fwd, left, dth = geometry.move_delta(move)
    x, y, th = pose
    x += fwd * math.cos(th) - left * math.sin(th)
    y += fwd * math.sin(th) + left * math.cos(th)
    th = wrap_angle(th + dth)
    return x, y, th


@dataclass(frozen=True)
class Scored:
    sequence: tuple[str, ...]
    score: float
    end: Pose


class MoveEvaluator:
    """Scores sequences on one map: ``blocked`` (H, W) bool, ``value(i, j)`` higher = better."""

    def __init__(
        self,
        blocked: np.ndarray,
        to_cell: Callable[[float, float], tuple[float, float]],
        value: np.ndarray,
        resolution: float,
        geometry: RobotGeometry,
        *,
        front: np.ndarray | None = None,
        ball: tuple[float, float, float] | None = None,
    ) -> None:
        """``front``: ungrown obstacle cells the bumper must not sweep through; ``ball``:
        (x, y, clearance) the bumper must keep away from (odometry frame, metres)."""
        self.blocked = blocked
        self.to_cell = to_cell
        self.value = value
        self.res = resolution
        self.geometry = geometry
        self.front = front
        self.ball = ball

    def cell(self, x: float, y: float) -> tuple[int, int] | None:
        r, c = self.to_cell(x, y)
        H, W = self.blocked.shape
        if not (math.isfinite(r) and math.isfinite(c)):
            return None
        i, j = int(math.floor(r)), int(math.floor(c))
        return (i, j) if 0 <= i < H and 0 <= j < W else None

    def point_free(self, x: float, y: float) -> bool:
        cell = self.cell(x, y)
        return cell is not None and not self.blocked[cell]

    def segment_free(self, a: Pose, b: Pose, start_blocked: bool) -> bool:
        """The straight path a→b crosses no blocked cell. Starting inside a grown obstacle,
        the blocked cells before the first free one are allowed (the way out)."""
        n = max(2, int(math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / (0.5 * self.res))) + 1)
        leaving = start_blocked
        for k in range(n):
            t = k / (n - 1)
            cell = self.cell(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
            if cell is None:
                return False
            if self.blocked[cell]:
                if not leaving:
                    return False
            else:
                leaving = False
        return not leaving

    def bumper_free(self, a: Pose, b: Pose) -> bool:
        """The bumper's sweep of the forward step a→b misses the ball and, along the
        robot's axis, every mapped obstacle cell."""
        g = self.geometry
        off = g.bumper_offset_m
        ca, sa = math.cos(a[2]), math.sin(a[2])
        p0 = (a[0] + off * ca, a[1] + off * sa)
        p1 = (b[0] + off * ca, b[1] + off * sa)
        if self.ball is not None:
            bx, by, clearance = self.ball
            half = 0.5 * g.body_width_m
            # distance from the ball centre to the swept rectangle (step length x body width)
            along = (bx - p0[0]) * ca + (by - p0[1]) * sa
            side = -(bx - p0[0]) * sa + (by - p0[1]) * ca
            length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
            da = max(0.0, -along, along - length)
            ds = max(0.0, abs(side) - half)
            if math.hypot(da, ds) < clearance:
                return False
        if self.front is not None:
            n = max(2, int(math.ceil(math.hypot(p1[0] - p0[0], p1[1] - p0[1]) / (0.5 * self.res))) + 1)
            for k in range(n):
                t = k / (n - 1)
                cell = self.cell(p0[0] + t * (p1[0] - p0[0]), p0[1] + t * (p1[1] - p0[1]))
                if cell is not None and self.front[cell]:
                    return False
        return True

    def step_free(self, pose: Pose, move: str) -> bool:
        """One move from ``pose`` is collision-free (the straight-ahead shortcut's check)."""
        nxt = apply_move(pose, move, self.geometry)
        if move not in ("forward", "backward"):
            return True  # a turn on the spot (thesis ch. 2): the footprint stays put
        start_blocked = not self.point_free(pose[0], pose[1])
        if not self.segment_free(pose, nxt, start_blocked):
            return False
        return move != "forward" or self.bumper_free(pose, nxt)

    def score(self, pose: Pose) -> float:
        cell = self.cell(pose[0], pose[1])
        return -math.inf if cell is None else float(self.value[cell])

    def evaluate(self, start: Pose, sequence: Iterable[str]) -> Scored | None:
        """The sequence's end pose and score, or None when a step collides."""
        pose = start
        start_blocked = not self.point_free(start[0], start[1])
        moved = False
        seq = tuple(sequence)
        for move in seq:
            nxt = apply_move(pose, move, self.geometry)
            if move in STEPS:
                if not self.segment_free(pose, nxt, start_blocked and not moved):
                    return None
                if move == "forward" and not self.bumper_free(pose, nxt):
                    return None
                moved = True
            pose = nxt
        if not moved:
            return None
        return Scored(seq, self.score(pose), pose)

    def best(self, start: Pose, sequences: Iterable[tuple[str, ...]]) -> tuple[Scored | None, int]:
        """The best-scoring collision-free sequence (ties: the shorter) and how many were free."""
        best: Scored | None = None
        free = 0
        for seq in sequences:
            s = self.evaluate(start, seq)
            if s is None:
                continue
            free += 1
            if best is None or s.score > best.score or (
                s.score == best.score and len(s.sequence) < len(best.sequence)
            ):
                best = s
        return best, free
