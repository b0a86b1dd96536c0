"""Candidate move sequences and their collision check (thesis ch. 3 and ch. 6).

The robot only steps 23 cm forward or back or turns 16° on the spot (thesis ch. 2). The
planner scores short sequences of these moves by the potential where they end and executes
only the first move of the best one (thesis ch. 3), then re-plans with the new readings.

Obstacles in the grid are already grown by the robot's radius plus the security distance, so
the robot is a point there (thesis appendix D, grid navigation): a step is free when the
reference point's straight path crosses no blocked cell, a turn on the spot when the point's
cell is free.

The body is no disc, though: the bumper sits 36 cm ahead of the reference point and its
corners 40 cm away (ch. 2), further than the 22.5 cm growth, so a turn on the spot next to a
box swings a corner into it, and a step past a pillar scrapes it. Every move is therefore
also checked as a footprint: the body's outline (``body_front_m`` ahead, ``body_rear_m``
behind, ``body_width_m`` wide, plus ``footprint_margin_m``) at poses along the move must
touch no mapped (ungrown) obstacle cell, and for a forward step the bumper's width must stay
clear of the ball by its radius plus a margin (what stops a run at the ball without touching
it). Cells the outline already touches where the move starts are allowed (the way out).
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


FOOTPRINT_SUBSTEPS = 4  # poses checked along a move: 4° of a turn, 5.75 cm of a step


def body_outline(geometry: RobotGeometry, margin_m: float, resolution: float) -> np.ndarray:
    """Points (robot frame, x ahead, y left) on the outline of the body grown by
    ``margin_m``, about half a cell apart, plus the centre line (so a thin obstacle the
    outline steps over between two sub-poses is still caught)."""
    front = geometry.body_front_m + margin_m
    rear = -(geometry.body_rear_m + margin_m)
    half = 0.5 * geometry.body_width_m + margin_m
    d = 0.5 * resolution
    xs = np.linspace(rear, front, max(2, int(math.ceil((front - rear) / d)) + 1))
    ys = np.linspace(-half, half, max(2, int(math.ceil(2 * half / d)) + 1))
    pts = [np.stack([xs, np.full_like(xs, -half)], 1), np.stack([xs, np.full_like(xs, half)], 1),
           np.stack([np.full_like(ys, rear), ys], 1), np.stack([np.full_like(ys, front), ys], 1),
           np.stack([xs, np.zeros_like(xs)], 1)]
    return np.concatenate(pts)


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
        footprint_margin_m: float = 0.0,
        observed: np.ndarray | None = None,
        outline: bool = True,
        looked: Iterable[float] = (),
        failed: Iterable[str] = (),
    ) -> None:
        """``front``: ungrown obstacle cells the body's outline must not sweep through;
        ``ball``: (x, y, clearance) the bumper must keep away from (odometry frame, metres);
        ``observed``: cells the sonar saw free; a first forward step must sweep only those;
        ``looked``: headings the sonar has already measured from where the robot stands: a
        first forward step after turns to one of them must sweep only observed cells too;
        ``failed``: moves that met something from the pose being evaluated: no sequence
        starts with one."""
        self.blocked = blocked
        self.to_cell = to_cell
        self.value = value
        self.res = resolution
        self.geometry = geometry
        self.front = front
        self.ball = ball
        self.check_outline = outline  # False: a point robot in the grown map (bumper line only)
        self.outline = body_outline(geometry, footprint_margin_m, resolution)
        m = footprint_margin_m + resolution  # the outline's cells reach up to a cell beyond it
        self.body_box = (-(geometry.body_rear_m + m), geometry.body_front_m + m,
                         0.5 * geometry.body_width_m + m)
        self.observed = observed
        self.looked = tuple(looked)
        self.failed = frozenset(failed)
        self._seen: dict[tuple, bool] = {}
        self._move_ok: dict[tuple, bool] = {}  # (pose, move) -> footprint free (sequences share prefixes)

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

    def _outline_cells(self, poses: np.ndarray) -> np.ndarray:
        """Flat cell indices of the body outline at each pose (N, 3); -1 off the map."""
        H, W = self.front.shape  # type: ignore[union-attr]
        lx, ly = self.outline[:, 0], self.outline[:, 1]
        c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        px = poses[:, 0:1] + c * lx - s * ly
        py = poses[:, 1:2] + s * lx + c * ly
        r0, c0 = self.to_cell(0.0, 0.0)
        rr = np.floor(r0 + py / self.res).astype(np.int64)
        cc = np.floor(c0 + px / self.res).astype(np.int64)
        inside = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        return np.where(inside, rr * W + cc, -1)

    def footprint_free(self, pose: Pose, move: str) -> bool:
        """The body's outline, at poses along ``move`` from ``pose``, touches no mapped
        obstacle cell it did not already touch at ``pose``."""
        if self.front is None or not self.check_outline:
            return True
        key = (round(pose[0], 4), round(pose[1], 4), round(pose[2], 4), move)
        ok = self._move_ok.get(key)
        if ok is not None:
            return ok
        fwd, left, dth = self.geometry.move_delta(move)
        k = np.linspace(0.0, 1.0, FOOTPRINT_SUBSTEPS + 1)
        x, y, th = pose
        a = th + k * dth
        poses = np.stack([x + k * fwd * math.cos(th) - k * left * math.sin(th),
                          y + k * fwd * math.sin(th) + k * left * math.cos(th), a], axis=1)
        cells = self._outline_cells(poses)
        flat = self.front.ravel()  # type: ignore[union-attr]
        hit = np.where(cells >= 0, flat[np.maximum(cells, 0)], False)  # off the map: unknown
        later = cells[1:][hit[1:]]
        if len(later) == 0:
            ok = True
        elif not hit[0].any():
            ok = False
        else:
            # the body started on mapped cells (a contact stamp, a step back into a box):
            # cells it covered at the start may be crossed on the way out, no others
            W = self.front.shape[1]  # type: ignore[union-attr]
            r0, c0 = self.to_cell(0.0, 0.0)
            px = (later % W + 0.5 - c0) * self.res - x
            py = (later // W + 0.5 - r0) * self.res - y
            along = px * math.cos(th) + py * math.sin(th)
            side = -px * math.sin(th) + py * math.cos(th)
            lo, hi, half = self.body_box
            ok = bool(((along >= lo) & (along <= hi) & (np.abs(side) <= half)).all())
        self._move_ok[key] = ok
        return ok

    def backward_seen(self, pose: Pose) -> bool:
        """The strip a step back from ``pose`` sweeps with the rear was seen free by the
        sonar (the robot walked forward through it, or looked at it)."""
        return self.forward_seen(pose, back=True)

    def forward_seen(self, pose: Pose, back: bool = False) -> bool:
        """The strip a forward step from ``pose`` sweeps with the bumper (its middle third
        across, where the pair's beam reaches) was seen free by the sonar (``back``: the
        strip behind the rear a step back sweeps)."""
        if self.observed is None:
            return True
        key = (round(pose[0], 4), round(pose[1], 4), round(pose[2], 4), back)
        ok = self._seen.get(key)
        if ok is not None:
            return ok
        g = self.geometry
        d = 0.5 * self.res
        along = np.arange(g.bumper_offset_m, g.bumper_offset_m + g.step_m + 1e-9, d)
        if back:
            along = -np.arange(g.body_rear_m, g.body_rear_m + g.step_m + 1e-9, d)
        side = np.array([-g.body_width_m / 6.0, 0.0, g.body_width_m / 6.0])
        ax, sy = np.meshgrid(along, side)
        pts = np.stack([ax.ravel(), sy.ravel()], 1)
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        px = x + c * pts[:, 0] - s * pts[:, 1]
        py = y + s * pts[:, 0] + c * pts[:, 1]
        r0, c0 = self.to_cell(0.0, 0.0)
        H, W = self.observed.shape
        rr = np.floor(r0 + py / self.res).astype(np.int64)
        cc = np.floor(c0 + px / self.res).astype(np.int64)
        inside = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        # beyond the map nothing is known either way (as for the outline): the border ring
        # keeps the reference point in
        ok = bool(self.observed[rr[inside], cc[inside]].all())
        self._seen[key] = ok
        return ok

    def step_free(self, pose: Pose, move: str) -> bool:
        """One move from ``pose`` is collision-free (the straight-ahead shortcut's check)."""
        nxt = apply_move(pose, move, self.geometry)
        if move in self.failed:
            return False
        if move == "forward" and not self.forward_seen(pose):
            return False
        if not self.footprint_free(pose, move):
            return False
        if move not in ("forward", "backward"):
            return True  # a turn on the spot (thesis ch. 2): the reference point stays put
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
        if seq and seq[0] in self.failed:
            return None  # it met something from here just now (Planner._failed_moves)
        if seq and seq[0] == "forward" and not self.forward_seen(start):
            return None  # a blind first step; later ones are looked at before they are taken
        for move in seq:
            nxt = apply_move(pose, move, self.geometry)
            if not self.footprint_free(pose, move):
                return None
            if move == "forward" and not moved and pose is not start and self._looked_at(pose[2]) \
                    and not self.forward_seen(pose):
                # turned to a heading the sonar measured from here and did not see free: as
                # blind as a first step. Without this, "left, forward" won at one heading and
                # "right, forward" at the other, and the robot turned back and forth for good
                # (narrow-door, 5 m rooms)
                return None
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

    def _looked_at(self, heading: float) -> bool:
        tol = 0.25 * self.geometry.turn_rad
        return any(abs(wrap_angle(heading - h)) <= tol for h in self.looked)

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
