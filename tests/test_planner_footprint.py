"""The body's outline against the map, sonar evidence by range, and the search's view model."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.grid import Grid
from pneurob.agents.planner.moves import MoveEvaluator
from pneurob.agents.planner.planner import Planner
from pneurob.agents.planner.search import view_sector
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult

GEO = RobotGeometry()
RES = 0.02
NONE = AbstractReading(source="fusion", valid=False, status="lost")


def _evaluator(front: np.ndarray) -> tuple[MoveEvaluator, Grid]:
    grid = Grid.allocate(*front.shape, RES)
    ev = MoveEvaluator(np.zeros(front.shape, bool), grid.to_cell, np.zeros(front.shape), RES, GEO,
                       front=front, footprint_margin_m=0.02)
    return ev, grid


def _box(grid: Grid, front: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> None:
    i0, j0 = grid.cell_of(x0, y0)
    i1, j1 = grid.cell_of(x1, y1)
    front[i0:i1 + 1, j0:j1 + 1] = True


def test_a_turn_that_would_swing_a_front_corner_into_a_box_is_refused():
    """The reference point is 25 cm from the box (outside the 22.5 cm growth), but the
    front-right corner, 40 cm out, sweeps into it when the robot turns right."""
    front = np.zeros((100, 100), bool)
    ev, grid = _evaluator(front)
    _box(grid, front, 0.22, -0.5, 0.4, -0.25)  # ahead-right of the body's front corner
    pose = (0.0, 0.0, 0.0)
    assert ev.footprint_free(pose, "left")
    assert not ev.footprint_free(pose, "right")
    assert not ev.step_free(pose, "right")
    # with no map the same turn is free
    ev2, _ = _evaluator(np.zeros((100, 100), bool))
    assert ev2.step_free(pose, "right")


def test_a_step_past_a_pillar_beside_the_path_is_refused():
    front = np.zeros((100, 100), bool)
    ev, grid = _evaluator(front)
    _box(grid, front, 0.5, 0.16, 0.54, 0.2)  # 16 cm left of the axis: inside the 17 cm half width
    assert not ev.step_free((0.0, 0.0, 0.0), "forward")
    assert ev.step_free((0.0, -0.2, 0.0), "forward")  # 36 cm from the axis: clear


def test_a_body_standing_on_mapped_cells_may_move_out_but_not_deeper():
    """After three blind steps back the rear overlaps a box: forward is the way out."""
    front = np.zeros((100, 100), bool)
    ev, grid = _evaluator(front)
    _box(grid, front, -0.4, -0.3, -0.1, 0.3)  # the rear (15 cm behind) is inside it
    pose = (0.0, 0.0, 0.0)
    assert ev.footprint_free(pose, "forward")
    assert not ev.footprint_free(pose, "backward")


def _sonar(d: float, a: float = 0.0) -> FusionEstimate:
    obstacle = AbstractReading(source="fusion", valid=True, distance=d, sigma_distance=0.03,
                               angle=a, sigma_angle=0.05)
    return FusionEstimate(target=NONE, obstacle=obstacle,
                          weights={"obstacle_distance": {"sonar": 0.9}})


def test_far_sonar_echoes_are_not_stamped_near_ones_are():
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    p.on_estimate(_sonar(cfg.obstacle_stamp_range_m + 0.6))  # a doorway may read closed here
    assert not (p.grid.occupancy >= cfg.occupancy_threshold).any()
    p.on_estimate(_sonar(cfg.obstacle_stamp_range_m - 0.2))
    cell = p.grid.cell_of(cfg.obstacle_stamp_range_m - 0.2, 0.0)
    assert p.grid.occupancy[cell] >= cfg.occupancy_threshold


def test_the_sonar_beam_observes_free_space_up_to_its_echo():
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    p.on_estimate(_sonar(1.9))
    obs = p.search.observed
    assert obs[p.grid.cell_of(1.5, 0.0)]  # in the beam, short of the echo
    assert not obs[p.grid.cell_of(1.9, 0.0)]  # at the echo
    assert not obs[p.grid.cell_of(1.0, 1.0)]  # 45° off the beam


def test_the_search_counts_nothing_behind_an_unmapped_wall_as_seen():
    """Beyond the sure range a camera ray counts only through cells the sonar observed."""
    grid = Grid.allocate(300, 300, RES)
    no_obstacles = np.zeros(grid.shape, bool)
    observed = np.zeros(grid.shape, bool)
    half = math.radians(60.0)
    seen = view_sector(grid, no_obstacles, half, 3.0, observed=observed, sure_m=1.0)
    assert seen[grid.cell_of(0.8, 0.0)] and not seen[grid.cell_of(2.0, 0.0)]
    i, j = grid.cell_of(0.0, 0.0)
    observed[i - 3:i + 4, j:] = True  # the sonar looked straight ahead, all free
    seen = view_sector(grid, no_obstacles, half, 3.0, observed=observed, sure_m=1.0)
    assert seen[grid.cell_of(2.0, 0.0)] and not seen[grid.cell_of(1.5, 1.5)]


def test_no_blind_step_a_forward_step_only_into_space_the_sonar_saw_free():
    front = np.zeros((100, 100), bool)
    grid = Grid.allocate(100, 100, RES)
    observed = np.zeros(front.shape, bool)
    ev = MoveEvaluator(np.zeros(front.shape, bool), grid.to_cell, np.zeros(front.shape), RES, GEO,
                       front=front, observed=observed)
    pose = (0.0, 0.0, 0.0)
    assert not ev.step_free(pose, "forward") and ev.step_free(pose, "left")
    assert ev.evaluate(pose, ("forward",)) is None
    assert ev.evaluate(pose, ("left", "forward")) is not None  # looked at after the turn
    i, j = grid.cell_of(0.3, 0.0)
    observed[i - 8:i + 9, j:j + 20] = True  # the beam, 0.3 m .. 0.7 m ahead
    ev2 = MoveEvaluator(np.zeros(front.shape, bool), grid.to_cell, np.zeros(front.shape), RES, GEO,
                        front=front, observed=observed)
    assert ev2.step_free(pose, "forward")


def test_an_echo_frees_the_beam_up_to_it_but_not_at_the_blanking_edge():
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    p.on_estimate(_sonar(0.72))  # anything closer than 40 cm of the board reads about so far
    assert not p.search.observed.any()
    p.on_estimate(_sonar(1.2))
    obs = p.search.observed
    assert obs[p.grid.cell_of(0.5, 0.0)] and not obs[p.grid.cell_of(0.2, 0.0)]  # from the board on
    q = Planner(cfg)
    silent = FusionEstimate(target=NONE, obstacle=NONE, weights={"obstacle_distance": {"sonar": 0.0}})
    q.on_estimate(silent)  # no echo at all: a short stretch only
    assert q.search.observed[q.grid.cell_of(0.8, 0.0)]
    assert not q.search.observed[q.grid.cell_of(1.5, 0.0)]


def test_where_the_field_is_flat_the_search_heads_straight_for_its_frontier():
    p = Planner(PlannerConfig(rows=200, cols=200))
    p.on_estimate(_sonar(1.9))  # the beam ahead seen free
    aim = p.grid.cell_of(1.5, 0.0)
    cmd = p._toward_cell(p.grid.blocked(), aim)
    assert cmd is not None and cmd.move == "forward"
    behind = p.grid.cell_of(-1.5, 0.0)
    assert p._toward_cell(p.grid.blocked(), behind).move in ("left", "right")


def test_fusions_obstacle_memory_alone_is_not_stamped_again():
    """No fresh echo in the fused obstacle (only the prediction sensor): the map already
    holds it, and stamping the prediction's growing σ smeared it over a doorway."""
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    obstacle = AbstractReading(source="fusion", valid=True, distance=1.0, sigma_distance=0.1,
                               angle=0.0, sigma_angle=0.1)
    memory = FusionEstimate(target=NONE, obstacle=obstacle, weights={
        "obstacle_distance": {"sonar": 0.0, "predicted_obstacle": 0.4}})
    p.on_estimate(memory)
    assert not (p.grid.occupancy >= cfg.occupancy_threshold).any()
    p.on_estimate(_sonar(1.0))  # a fresh echo is
    assert p.grid.occupancy[p.grid.cell_of(1.0, 0.0)] >= cfg.occupancy_threshold


def test_a_blanking_edge_stamp_is_taken_back_once_the_robot_walked_away():
    """An echo at the blanking edge is stamped as a vague blob in front of the bumper; it
    stays while the robot stands there and is gone (nothing else lost) 0.5 m away."""
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    p.on_estimate(_sonar(1.2, a=math.radians(90.0)))  # a solid obstacle 1.2 m to the left
    solid = p.grid.cell_of(0.0, 1.2)
    p.on_estimate(_sonar(0.72))  # something within 40 cm of the board, ahead
    thr = cfg.occupancy_threshold
    near = p.grid.cell_of(0.57, 0.0)
    assert p.grid.occupancy[near] >= thr and p.grid.obstacle[near]
    assert p.grid.occupancy[solid] >= thr
    for seq in range(3):  # three steps back: 0.69 m from where it was measured
        p.on_motion_result(MoveResult(seq=seq, move="backward", outcome="completed"))
    assert p.grid.occupancy[near] < thr and not p.grid.obstacle[near]
    assert p.grid.occupancy[solid] >= thr


def test_an_echo_from_beyond_clears_a_stamp_in_the_beams_core_but_not_a_contact():
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    thr = cfg.occupancy_threshold
    p.on_estimate(_sonar(0.9))  # a jamb's echo placed into the doorway
    p.on_contact(MoveResult(seq=0, move="forward", outcome="reversed", bumper_events=1))
    stamp, contact = p.grid.cell_of(0.9, 0.0), p.grid.cell_of(0.42, 0.0)
    assert p.grid.occupancy[stamp] >= thr and p.grid.occupancy[contact] >= thr
    p.on_estimate(_sonar(1.25))  # later the beam sees through, to 1.25 m
    assert p.grid.occupancy[stamp] < thr and not p.grid.obstacle[stamp]
    assert p.grid.occupancy[contact] >= thr  # inside the blanking: the sonar says nothing there
    assert p.grid.occupancy[p.grid.cell_of(1.25, 0.0)] >= thr  # the new echo itself


def test_a_forward_step_after_turning_back_to_a_heading_measured_blind_is_refused():
    """Facing 16° left, "right, forward" heads back to a heading the sonar measured from
    here and did not see free: as blind as a first step there. Unchecked, that sequence
    won at 16°, "left, forward" won at 0°, and the robot turned back and forth for good."""
    front = np.zeros((100, 100), bool)
    grid = Grid.allocate(*front.shape, RES)
    observed = np.zeros(front.shape, bool)
    value = np.tile(np.arange(100, dtype=float), (100, 1))  # better toward +x
    pose = (0.0, 0.0, GEO.turn_rad)

    def evaluator(looked):
        return MoveEvaluator(np.zeros(front.shape, bool), grid.to_cell, value, RES, GEO,
                             front=front, observed=observed, looked=looked)

    assert evaluator(()).evaluate(pose, ("right", "forward")) is not None  # not looked at yet
    assert evaluator((0.0,)).evaluate(pose, ("right", "forward")) is None
    assert evaluator((0.0,)).evaluate(pose, ("left", "forward")) is not None  # 32°: not looked
    observed[...] = True  # seen free: the step is no blind one
    assert evaluator((0.0,)).evaluate(pose, ("right", "forward")) is not None


def test_the_planner_counts_a_new_sonar_series_as_a_look_until_it_steps():
    p = Planner(PlannerConfig(rows=100, cols=100))
    est = FusionEstimate(target=NONE, obstacle=NONE, sensed_at=5.0)
    p.on_estimate(est)
    p.on_estimate(est)  # the same series again: one look
    assert p._evaluator(p.grid.blocked(), p.grid.potential).looked == (0.0,)
    p.on_motion_result(MoveResult(seq=0, move="left", outcome="completed", source="planner"))
    p.on_estimate(msgspec.structs.replace(est, sensed_at=9.0))
    assert len(p._evaluator(p.grid.blocked(), p.grid.potential).looked) == 2
    p.on_motion_result(MoveResult(seq=1, move="forward", outcome="completed", source="planner"))
    assert p._evaluator(p.grid.blocked(), p.grid.potential).looked == ()


def test_to_the_sides_where_the_sonar_never_looked_nothing_past_the_bumper_counts_as_seen():
    """The sure range holds where the sonar looks (it would have mapped a wall ahead); 60°
    to the side nothing has looked, and a wall there hides the room behind it (5 m room 10:
    the room beyond the inner wall, 0.6 m to the side, was counted searched)."""
    grid = Grid.allocate(300, 300, RES)
    no_obstacles = np.zeros(grid.shape, bool)
    observed = np.zeros(grid.shape, bool)
    half = math.radians(124.0)
    side = (0.8 * math.cos(math.radians(60)), 0.8 * math.sin(math.radians(60)))
    seen = view_sector(grid, no_obstacles, half, 3.0, observed=observed, sure_m=1.0,
                       sure_half_angle=math.radians(15.0), side_sure_m=GEO.bumper_offset_m)
    assert seen[grid.cell_of(0.8, 0.0)] and not seen[grid.cell_of(*side)]
    assert seen[grid.cell_of(0.3 * math.cos(1.0), 0.3 * math.sin(1.0))]  # the body's own reach
    old = view_sector(grid, no_obstacles, half, 3.0, observed=observed, sure_m=1.0)
    assert old[grid.cell_of(*side)]


def test_a_contact_beside_a_mapped_post_is_stamped_there_not_across_the_bumper():
    """The bumper's left end met a door's jamb that the map holds 3 cm off: the contact is
    stamped at that end, the doorway beside it stays open (stamped across the 34 cm and
    grown, one contact closed a 0.8 m door for good); the step that hit stays blocked. A
    second contact there is stamped across the bumper."""
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    g, geo, thr = p.grid, RobotGeometry(), cfg.occupancy_threshold
    post = g.cell_of(0.45, 0.5 * geo.body_width_m + 0.03)  # beside the swept strip
    g.occupancy[post] = 255
    g.rebuild(p.growth_cells, thr)
    p.on_contact(MoveResult(seq=0, move="forward", outcome="reversed", bumper_events=1))
    d = geo.bumper_offset_m + cfg.contact_depth_m
    assert g.occupancy[g.cell_of(d, 0.13)] >= thr  # at the bumper's left end
    assert g.occupancy[g.cell_of(d, -0.13)] < thr  # its right end: nothing there
    assert g.occupancy[g.cell_of(d, 0.0)] < thr
    ev = p._evaluator(g.blocked(), g.potential)
    assert not ev.footprint_free(g.pose, "forward")  # the step that hit is blocked
    p.on_contact(MoveResult(seq=1, move="forward", outcome="reversed", bumper_events=1))
    assert g.occupancy[g.cell_of(d, -0.13)] >= thr  # again there: across the bumper


def test_a_contact_with_nothing_mapped_is_stamped_across_the_bumper():
    cfg = PlannerConfig(rows=200, cols=200)
    p = Planner(cfg)
    g, geo, thr = p.grid, RobotGeometry(), cfg.occupancy_threshold
    p.on_contact(MoveResult(seq=0, move="forward", outcome="reversed", bumper_events=1))
    d = geo.bumper_offset_m + cfg.contact_depth_m
    for side in (-0.13, 0.0, 0.13):
        assert g.occupancy[g.cell_of(d, side)] >= thr
