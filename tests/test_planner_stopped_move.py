"""A move motion stopped is not issued again from the pose it left the robot at.

5 m room 15 of seed 7 (docs/scenarios.md, autonomy-7): a step back aborted by a bumper
still pressed left the pose as it was, the same field chose the same step back, and it was
issued 100 times in a row, to the end of the run.
"""

from __future__ import annotations

import math

import msgspec

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.planner import Planner
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult

# the field's choice alone (no forward preference, no sight line): the target straight
# behind makes the step back the best move
CFG = PlannerConfig(rows=150, cols=150, prefer_forward=False, sight_line=False)
NONE = AbstractReading(source="fusion", valid=False, status="lost")


def seen_behind(d: float) -> FusionEstimate:
    target = AbstractReading(source="fusion", valid=True, distance=d, sigma_distance=0.05,
                             angle=math.pi, sigma_angle=0.05)
    return FusionEstimate(target=target, obstacle=NONE,
                          weights={"target_angle": {"camera": 0.8, "sonar": 0.0}})


def test_a_step_back_aborted_in_place_is_not_issued_again_from_that_pose():
    p = Planner(CFG)
    p.on_estimate(seen_behind(1.5))
    cmd, _ = p.plan(now=0.0)
    assert cmd is not None and cmd.move == "backward"
    pose = p.grid.pose
    p.on_motion_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="aborted",
                                  bumper_events=2, source="planner"))
    assert p.grid.pose == pose  # nothing was dead-reckoned: the robot stands where it stood
    p.on_estimate(seen_behind(1.5))
    again, st = p.plan(now=1.0)
    assert again is not None and again.move != "backward", st


def test_once_the_robot_has_moved_the_stopped_move_may_be_chosen_again():
    p = Planner(CFG)
    p.on_estimate(seen_behind(1.5))
    cmd, _ = p.plan(now=0.0)
    p.on_motion_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="aborted",
                                  bumper_events=2, source="planner"))
    every = p.sequences
    assert all(q[0] != "backward" for q in p._untried(every))
    other, _ = p.plan(now=1.0)
    p.on_motion_result(MoveResult(seq=other.seq, move=other.move, outcome="completed",
                                  source="planner"))
    assert p._untried(every) == every  # a new pose: everything may be tried again


def test_a_completed_move_leaves_every_move_open():
    p = Planner(msgspec.structs.replace(CFG))
    p.on_estimate(seen_behind(1.5))
    cmd, _ = p.plan(now=0.0)
    p.on_motion_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed",
                                  source="planner"))
    assert p._untried(p.sequences) == p.sequences
