"""Candidate sequences, dead reckoning and the collision check along each sequence."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from pneurob.agents.planner.grid import Grid
from pneurob.agents.planner.moves import MoveEvaluator, apply_move, candidate_sequences
from pneurob.blackboard.robot import RobotGeometry

GEO = RobotGeometry()


def test_sequences_cover_turn_then_step_and_never_undo_a_move():
    seqs = candidate_sequences(3, 11)
    assert ("left", "forward") in seqs and ("right", "backward") in seqs
    assert ("left",) * 11 + ("forward",) in seqs
    inverse = {("forward", "backward"), ("backward", "forward"), ("left", "right"),
               ("right", "left")}
    for s in seqs:
        assert not any(pair in inverse for pair in itertools.pairwise(s))
    assert len(seqs) == len(set(seqs))
    with pytest.raises(ValueError):
        candidate_sequences(0, 0)


def test_apply_move_uses_the_robot_geometry():
    x, y, th = apply_move((0.0, 0.0, math.pi / 2), "forward", GEO)
    assert (x, y) == pytest.approx((0.0, GEO.step_m), abs=1e-12)
    assert apply_move((0.0, 0.0, 0.0), "left", GEO)[2] == pytest.approx(GEO.turn_rad)
    assert apply_move((0.0, 0.0, 0.0), "backward", GEO)[0] == pytest.approx(-GEO.step_m)


def _evaluator(blocked: np.ndarray, value: np.ndarray) -> tuple[MoveEvaluator, Grid]:
    grid = Grid.allocate(*blocked.shape, 0.02)
    return MoveEvaluator(blocked, grid.to_cell, value, 0.02, GEO), grid


def test_a_step_through_a_wall_is_refused_and_a_way_round_is_chosen():
    n = 80
    blocked = np.zeros((n, n), bool)
    grid = Grid.allocate(n, n, 0.02)
    i0, j0 = grid.cell_of(0.0, 0.0)
    blocked[i0 - 3 : i0 + 4, j0 + 4] = True  # a short wall 8 cm ahead of the robot
    value = np.tile(np.linspace(0.0, 1.0, n), (n, 1))  # better to the +x side
    ev, _ = _evaluator(blocked, value)
    start = (0.0, 0.0, 0.0)
    assert ev.evaluate(start, ("forward",)) is None
    best, free = ev.best(start, candidate_sequences(3, 11))
    assert best is not None and free > 0
    assert best.sequence[0] in ("left", "right")
    assert best.end[0] > 0.15  # it does get ahead, around the wall
    # the path of the best sequence never touches the wall
    pose = start
    for move in best.sequence:
        nxt = apply_move(pose, move, GEO)
        assert ev.segment_free(pose, nxt, False)
        pose = nxt


def test_turn_only_sequences_are_not_candidates_and_leaving_an_obstacle_is_allowed():
    n = 80
    blocked = np.zeros((n, n), bool)
    grid = Grid.allocate(n, n, 0.02)
    i0, j0 = grid.cell_of(0.0, 0.0)
    blocked[i0 - 2 : i0 + 3, j0 - 2 : j0 + 3] = True  # the robot stands in a grown obstacle
    value = np.tile(np.linspace(0.0, 1.0, n), (n, 1))
    ev, _ = _evaluator(blocked, value)
    assert ev.evaluate((0.0, 0.0, 0.0), ("left", "left")) is None
    out = ev.evaluate((0.0, 0.0, 0.0), ("forward",))
    assert out is not None and out.score > value[i0, j0]
