"""A target in view with the straight line to it free in the map is walked to along that line.

The harmonic field treats space the sonar has not mapped as free. With a doorway's two jambs
mapped and its wall not (the pair's beam looks through the door, so the wall beside it is
never in the beam), the field led round a jamb along the unmapped wall instead of through the
door (doorway-turn, live runs; docs/autonomy.md "Sight line").
"""

from __future__ import annotations

import math

import msgspec
import pytest

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.planner import Planner
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult

CFG = PlannerConfig(rows=200, cols=200)  # 4 m x 4 m
DOOR_X, DOOR_HALF = 1.2, 0.4  # a wall across x = 1.2 m with a 0.8 m doorway (doorway-turn's)
NONE = AbstractReading(source="fusion", valid=False, status="no_echo")


def jambs(planner: Planner) -> None:
    """Only the doorway's two posts are mapped (6 cm squares), the wall is not."""
    g = planner.grid
    for jy in (DOOR_HALF, -DOOR_HALF):
        i0, j0 = g.cell_of(DOOR_X - 0.03, jy - 0.03)
        i1, j1 = g.cell_of(DOOR_X + 0.03, jy + 0.03)
        g.occupancy[i0 : i1 + 1, j0 : j1 + 1] = 255
    g.rebuild(planner.growth_cells, planner.config.occupancy_threshold)


def sees(pose, tx: float, ty: float) -> bool:
    """The camera sees the ball only through the doorway (the real wall hides it)."""
    x, y, _ = pose
    if (x - DOOR_X) * (tx - DOOR_X) >= 0:
        return True  # both on one side of the wall
    yd = y + (ty - y) * (DOOR_X - x) / (tx - x)
    return abs(yd) < DOOR_HALF


def view(planner: Planner, tx: float, ty: float) -> FusionEstimate:
    x, y, th = planner.grid.pose
    if not sees(planner.grid.pose, tx, ty):
        return FusionEstimate(target=NONE, obstacle=NONE)
    a = math.atan2(ty - y, tx - x) - th
    target = AbstractReading(source="fusion", valid=True, distance=math.hypot(tx - x, ty - y),
                             sigma_distance=0.05, angle=math.atan2(math.sin(a), math.cos(a)),
                             sigma_angle=0.05)
    return FusionEstimate(target=target, obstacle=NONE)


def walk(cfg: PlannerConfig, start, target, moves: int = 30):
    """Plan and complete moves; the poses at which the reference point crossed the wall's
    line, and the final state."""
    p = Planner(cfg)
    p.grid.pose = start
    jambs(p)
    crossings, state = [], ""
    for _ in range(moves):
        p.on_estimate(view(p, *target))
        cmd, st = p.plan(now=0.0)
        state = st.state
        if cmd is None:
            break
        before = p.grid.pose
        p.on_move_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed"))
        after = p.grid.pose
        if (before[0] - DOOR_X) * (after[0] - DOOR_X) < 0:
            crossings.append(after)
    return crossings, state


@pytest.mark.parametrize("start, target", [
    ((0.0, 0.0, 0.0), (2.6, 0.0)),  # straight through the door
    ((0.0, 0.25, -0.3), (2.6, -0.2)),  # in view through the door at an angle
])
def test_a_target_seen_through_a_doorway_is_reached_through_the_door(start, target):
    crossings, state = walk(CFG, start, target)
    assert state == "reached"
    assert len(crossings) == 1
    # the body (34 cm wide) passed between the posts, not round one along the unmapped wall
    assert abs(crossings[0][1]) < DOOR_HALF - 0.17


def test_without_the_sight_line_the_field_leads_round_a_jamb():
    """The failure the sight line fixes, kept visible: the field alone goes round a post."""
    crossings, _ = walk(msgspec.structs.replace(CFG, sight_line=False), (0.0, 0.0, 0.0), (2.6, 0.0))
    assert not crossings or abs(crossings[0][1]) >= DOOR_HALF


def test_a_blocked_line_leaves_the_choice_to_the_field():
    """A grown obstacle on the line (here a post in the middle of the door): no sight-line
    move; the planner's detail says nothing of a clear line."""
    p = Planner(CFG)
    jambs(p)
    g = p.grid
    i0, j0 = g.cell_of(DOOR_X - 0.03, -0.03)
    i1, j1 = g.cell_of(DOOR_X + 0.03, 0.03)
    g.occupancy[i0 : i1 + 1, j0 : j1 + 1] = 255
    g.rebuild(p.growth_cells, p.config.occupancy_threshold)
    p.on_estimate(view(p, 2.6, 0.0))
    _, st = p.plan(now=0.0)
    assert "line to the target clear" not in st.detail


def test_the_sight_line_never_undoes_the_last_move():
    """The field turned away from the line (the step along it was not free there): the
    sight line does not turn straight back (a dozen moves of left, right, left, ... in a
    live doorway-turn run); the field decides that move."""
    p = Planner(CFG)
    p.on_estimate(view(p, 1.0, -0.4))  # in view 22° to the right: turn right
    cmd, st = p.plan(now=0.0)
    assert cmd is not None and cmd.move == "right" and "line to the target clear" in st.detail
    p.on_move_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed"))
    p.on_estimate(view(p, 1.0, 0.6))  # now 47° to the left: the line would turn back left
    cmd, st = p.plan(now=1.0)
    assert "line to the target clear" not in st.detail, st


def test_a_restarted_planner_takes_no_sight_line_on_the_remembered_target():
    """A restarted planner takes the target from the map, without its unseen moves: until a
    sensor sees it again the field decides (the target may be behind a wall by now)."""
    first = Planner(CFG)
    first.on_estimate(view(first, 2.0, 0.3))
    assert "line to the target clear" in first.plan(now=0.0)[1].detail
    again = Planner(CFG, grid=first.grid)  # same map (the shared-memory segment)
    again.on_estimate(FusionEstimate(target=NONE, obstacle=NONE))
    _, st = again.plan(now=1.0)
    assert st.state == "planning" and "line to the target clear" not in st.detail
    again.on_estimate(view(again, 2.0, 0.3))
    assert "line to the target clear" in again.plan(now=2.0)[1].detail


def test_only_lines_inside_the_fan_the_target_was_seen_along_count():
    """The grown map is clear along a line through the unmapped wall beside the door too
    (5 m room 1 of seed 7: the sight line led along the wall there). The camera looked
    along the lines from where the robot stood; a pose off that fan gets no sight line."""
    p = Planner(CFG)
    p.on_estimate(view(p, 2.6, 0.0))
    assert p._witnessed(0.23, 0.02, 2.6, 0.0)  # a step on, along the line
    assert p._witnessed(0.0, 0.1, 2.6, 0.0)  # within the slack at the pose
    assert not p._witnessed(0.0, 0.6, 2.6, 0.0)  # beside the door: the line crosses the wall
    p.grid.pose = (0.0, 0.3, 0.0)
    p.on_estimate(view(p, 2.6, 0.0))
    assert p._witnessed(0.0, 0.2, 2.6, 0.0)  # between two lines seen along
    assert not p._witnessed(0.0, 0.6, 2.6, 0.0)
    p.grid.pose = (0.0, 0.0, 0.0)
    p.on_estimate(view(p, 2.6, 0.7))  # the ball was moved (continuous mode): a new fan
    assert p._witnesses == [(0.0, 0.0)]
