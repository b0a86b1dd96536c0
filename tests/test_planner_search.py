"""The planner's behaviours without the bus: search, target memory, contacts, the footprint."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.moves import MoveEvaluator
from pneurob.agents.planner.planner import Planner
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult

CFG = PlannerConfig(rows=150, cols=150, search_head_scan_s=4.0, search_turn_moves=3,
                    search_scan_every_moves=2, search_max_moves=12, target_memory_moves=3)
NONE = AbstractReading(source="fusion", valid=False, status="lost")


def reading(d: float, a: float) -> AbstractReading:
    return AbstractReading(source="fusion", valid=True, distance=d, sigma_distance=0.05, angle=a,
                           sigma_angle=0.05)


def seen(d: float, a: float) -> FusionEstimate:
    return FusionEstimate(target=reading(d, a), obstacle=NONE,
                          weights={"target_angle": {"camera": 0.8, "sonar": 0.0}})


def predicted(d: float, a: float) -> FusionEstimate:
    return FusionEstimate(target=reading(d, a), obstacle=NONE,
                          weights={"target_angle": {"camera": 0.0, "predicted_target": 0.6}})


def nothing() -> FusionEstimate:
    return FusionEstimate(target=NONE, obstacle=NONE)


def done(p: Planner, cmd, outcome: str = "completed", **kw) -> None:
    p.on_motion_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome=outcome, **kw))


def test_search_scans_with_the_head_then_turns_the_body_then_explores():
    p = Planner(CFG)
    p.on_estimate(nothing())
    cmd, st = p.plan(now=0.0)
    assert cmd is None and st.state == "searching" and "head scan" in st.detail
    cmd, st = p.plan(now=3.9)
    assert cmd is None and "head scan" in st.detail  # the head has not finished its scan
    turns = []
    now = 4.0
    for _ in range(CFG.search_turn_moves):
        cmd, st = p.plan(now=now)
        assert cmd is not None and st.state == "searching" and "body turn" in st.detail
        turns.append(cmd.move)
        done(p, cmd)
        now += 1.0
    assert turns == ["left"] * CFG.search_turn_moves
    cmd, st = p.plan(now=now)
    assert cmd is None and "head scan" in st.detail  # a scan facing the other way
    cmd, st = p.plan(now=now + CFG.search_head_scan_s)
    assert st.state == "searching" and "frontier" in st.detail and cmd is not None
    assert p.search.searched.any()
    # the searched cells are what a head scan sees: around the robot, not far beyond 2 m
    g = p.grid
    far = g.cell_of(-1.46, -1.46)  # 2.06 m away, beyond the 2 m view range
    assert not p.search.searched[far]


def test_search_ends_in_not_found_when_the_budget_is_spent():
    p = Planner(CFG)
    p.on_estimate(nothing())
    now = 0.0
    states = []
    for _ in range(200):
        cmd, st = p.plan(now=now)
        states.append(st.state)
        if st.state == "not_found":
            break
        if cmd is not None:
            done(p, cmd)
        now += 2.0
    assert states[-1] == "not_found" and "target not found" in st.detail
    assert p.search.moves <= CFG.search_max_moves


def test_a_sighting_ends_the_search_and_the_planner_walks_to_the_target():
    p = Planner(CFG)
    p.on_estimate(nothing())
    p.plan(now=0.0)
    p.on_estimate(seen(2.0, 0.3))
    cmd, st = p.plan(now=1.0)
    assert st.state == "planning" and cmd is not None
    assert p.search.phase == "idle"


def test_target_memory_keeps_the_target_then_forgets_it_after_a_long_absence():
    p = Planner(CFG)
    p.on_estimate(seen(2.0, 0.0))
    target = (p.grid.get("target_x"), p.grid.get("target_y"))
    cmd, _ = p.plan(now=0.0)
    for k in range(CFG.target_memory_moves):
        done(p, cmd)
        p.on_estimate(nothing())  # out of view: no sensor, fusion's prediction expired
        cmd, st = p.plan(now=float(k))
        assert st.state == "planning" and cmd is not None, st
        assert f"out of view for {k + 1} moves" in st.detail
        assert (p.grid.get("target_x"), p.grid.get("target_y")) == target
    done(p, cmd)
    assert p.grid.get("target_valid") == 0.0  # forgotten: searching again
    p.on_estimate(predicted(1.0, 0.0))  # a stale prediction does not bring it back
    assert p.plan(now=50.0)[1].state == "searching"


def test_a_prediction_moves_the_remembered_target_but_does_not_count_as_seen():
    p = Planner(CFG)
    p.on_estimate(seen(2.0, 0.0))
    cmd, _ = p.plan(now=0.0)
    done(p, cmd)
    p.on_estimate(predicted(1.9, 0.05))
    assert p.unseen_moves == 1
    p.on_estimate(seen(1.8, 0.0))
    assert p.unseen_moves == 0


def test_a_bumper_contact_is_stamped_in_front_and_blocks_that_step():
    p = Planner(CFG)
    # camera and sonar on the target: the beam was free up to it (no blind step)
    p.on_estimate(msgspec.structs.replace(seen(2.5, 0.0), weights={
        "target_angle": {"camera": 0.8, "sonar": 0.0}, "target_distance": {"sonar": 0.5}}))
    cmd, _ = p.plan(now=0.0)
    assert cmd.move == "forward"
    pose = p.grid.pose
    # a real collision: the move reversed, three steps back (thesis ch. 3)
    done(p, cmd, outcome="reversed", bumper_events=1, dx=-3 * 0.23)
    assert p.contacts == 1
    g, geo = p.grid, RobotGeometry()
    ahead = g.cell_of(pose[0] + geo.bumper_offset_m + CFG.contact_depth_m, pose[1])
    assert g.occupancy[ahead] >= CFG.occupancy_threshold
    assert p.grid.pose[0] < pose[0] - 0.6  # the recovery steps were dead-reckoned after it
    ev = p._evaluator(g.blocked(), g.potential)
    assert not ev.step_free(pose, "forward")  # the step that hit is blocked from now on


def test_a_recovered_move_stamps_nothing():
    p = Planner(CFG)
    p.on_estimate(seen(2.5, 0.0))
    cmd, _ = p.plan(now=0.0)
    done(p, cmd, outcome="recovered", bumper_events=1)
    assert p.contacts == 0 and not p.grid.obstacle.any()


def test_the_run_stops_short_of_the_ball_without_touching_it():
    p = Planner(CFG)
    p.on_estimate(seen(0.74, 0.0))  # beyond goal_reached_m, but one step would touch it
    cmd, st = p.plan(now=0.0)
    assert cmd is None and st.state == "reached" and "bumper" in st.detail
    geo = RobotGeometry()
    ev = MoveEvaluator(np.zeros((150, 150), bool), p.grid.to_cell, p.grid.potential,
                       p.grid.resolution, geo, ball=(0.74, 0.0, 0.16))
    assert not ev.bumper_free((0.0, 0.0, 0.0), (0.23, 0.0, 0.0))
    # beside the robot's width the ball does not block the step
    ev.ball = (0.74, 0.6, 0.16)
    assert ev.bumper_free((0.0, 0.0, 0.0), (0.23, 0.0, 0.0))


def test_straight_ahead_never_drives_the_bumper_into_a_mapped_low_box():
    """A box 0.45 m ahead: the grown map lets the reference point step, the bumper would hit."""
    p = Planner(CFG)
    g = p.grid
    i0, j0 = g.cell_of(0.45, -0.1)
    i1, j1 = g.cell_of(0.55, 0.1)
    g.occupancy[i0:i1 + 1, j0:j1 + 1] = 255
    g.rebuild(p.growth_cells, CFG.occupancy_threshold)
    est = msgspec.structs.replace(seen(2.5, 0.0), behaviour="straight_ahead")
    p.on_estimate(est)
    cmd, st = p.plan(now=0.0)
    assert st.state != "straight_ahead"
    assert cmd is None or cmd.move != "forward"


def test_steps_back_are_taken_only_when_nothing_forward_improves():
    p = Planner(CFG)
    p.on_estimate(seen(1.5, math.pi))  # the target straight behind
    cmd, st = p.plan(now=0.0)
    assert cmd is not None and cmd.move in ("left", "right"), st
    # the field's choice among sequences (the sight line would only turn toward it)
    p2 = Planner(msgspec.structs.replace(CFG, prefer_forward=False, sight_line=False))
    p2.on_estimate(seen(1.5, math.pi))
    assert p2.plan(now=0.0)[0].move == "backward"


def test_what_was_searched_outlives_a_recentring_of_the_map():
    """A 5 m map in a 10 m room re-centres: the cells that leave the window stay searched
    in the search's memory and are searched again when the window comes back."""
    p = Planner(CFG)
    g = p.grid
    cell = g.cell_of(-1.01, 0.0)
    p.search.searched[cell] = True
    p.search.observed[cell] = True
    g.pose = (1.2, 0.0, 0.0)  # near the right edge: the map moves right, the cell leaves
    assert p.recentre_if_needed()
    assert g.cell_of(-1.01, 0.0) is None
    g.pose = (-1.8, 0.0, 0.0)  # back to the left edge: the window returns over it
    assert p.recentre_if_needed()
    back = g.cell_of(-1.01, 0.0)
    assert back is not None and p.search.searched[back] and p.search.observed[back]
    assert p.search.searched.sum() == 1


def test_with_the_map_searched_the_unsearched_space_beyond_its_edge_is_the_frontier():
    """Nothing unsearched inside the map: the cells along its edge lead beyond it (the map
    re-centres on the way) instead of ending the search in not_found."""
    p = Planner(CFG)
    g = p.grid
    p.search.searched[...] = True
    frontier = p.search.frontier(g, g.blocked())
    assert frontier is not None
    rows, cols = np.nonzero(frontier)
    H, W = g.shape
    assert set(rows) | set(cols) and all(r in (1, H - 2) or c in (1, W - 2)
                                         for r, c in zip(rows, cols, strict=True))
    # and once what lies beyond is searched too, nothing is left
    p.search._searched[...] = True
    assert p.search.frontier(g, g.blocked()) is None


def _doorway_and_sliver() -> tuple[Planner, np.ndarray]:
    """A 3 m map: the robot at the centre facing +x; a wall 0.8 m ahead with a 0.7 m
    doorway straight ahead and the unsearched half of the room beyond it; on the robot's
    side everything searched but a 0.3 m pocket ahead-left, nearer than the doorway."""
    p = Planner(msgspec.structs.replace(CFG, search_turn_moves=0))
    g = p.grid
    H, W = g.shape
    wall_j = g.cell_of(0.8, 0.0)[1]
    door = [g.cell_of(0.0, y)[0] for y in (-0.35, 0.35)]
    with p.guard():
        g.occupancy[:, wall_j:wall_j + 5] = 255
        g.occupancy[door[0]:door[1], wall_j:wall_j + 5] = 0
        g.rebuild(p.growth_cells, p.config.occupancy_threshold)
    p.search.searched[:, :wall_j] = True
    i0, j0 = g.cell_of(0.3, 0.15)
    i1, j1 = g.cell_of(0.6, 0.45)
    p.search.searched[i0:i1, j0:j1] = False  # the pocket: bigger than the ball's disc
    return p, np.zeros((H, W), bool)


def test_the_search_takes_the_doorway_to_the_unsearched_half_not_the_nearer_sliver():
    """Information gain: the frontier that opens the most unsearched area for its walk
    wins; nearest-first went to the pocket (and on to the next, the room's other half
    waiting behind the doorway: 5 m rooms, narrow-door)."""
    p, _ = _doorway_and_sliver()
    g = p.grid
    goal = p.search.frontier(g, g.blocked())
    assert goal is not None
    rows, cols = np.nonzero(goal)
    xs = g.origin[0] + (cols + 0.5) * g.resolution
    ys = g.origin[1] + (rows + 0.5) * g.resolution
    assert xs.min() > 0.7 and np.abs(ys).max() < 0.6, (xs.min(), ys.min(), ys.max())
    # with no weight on the gain the choice is nearest-first again: the pocket
    p.search.config = msgspec.structs.replace(p.search.config, search_gain_moves_per_m2=0.0)
    p.search.aim = None
    goal = p.search.frontier(g, g.blocked())
    xs = g.origin[0] + (np.nonzero(goal)[1] + 0.5) * g.resolution
    assert xs.max() < 0.7


def test_the_goal_is_the_chosen_part_of_a_frontier_ring():
    """All around the searched disc is one frontier cluster: the goal is the part near the
    chosen cell, not the whole ring (whose nearest cell the field would pull to)."""
    p = Planner(CFG)
    g = p.grid
    ii, jj = np.indices(g.shape)
    ci, cj = g.cell_of(0.0, 0.0)
    p.search.searched[...] = (ii - ci) ** 2 + (jj - cj) ** 2 <= 30 ** 2
    ring = p.search.frontier(g, g.blocked())
    assert ring is not None
    rows, cols = np.nonzero(ring)
    spread = math.hypot(np.ptp(rows), np.ptp(cols)) * g.resolution
    assert spread <= 2 * p.config.search_goal_radius_m + 0.05


def test_a_forgotten_target_beyond_the_map_leaves_no_clamped_goal_to_the_search():
    """The search's frontier is on the map: a clamp left from the forgotten target made
    _descend read a frontier goal as "the map-edge point toward the target" (5 m room 4)."""
    p = Planner(CFG)
    p.on_estimate(seen(6.0, 0.0))  # beyond the 3 m map: the goal is clamped to its edge
    cmd, _ = p.plan(now=0.0)
    assert p.goal_clamped and cmd is not None
    for _ in range(CFG.target_memory_moves + 1):
        done(p, cmd)
        p.on_estimate(nothing())
        cmd, st = p.plan(now=1.0)
        if cmd is None:
            break
    assert p.grid.get("target_valid") == 0.0
    assert not p.goal_clamped and not p.target_out_of_map


def test_after_a_head_scan_the_frontier_headed_for_is_kept_unless_another_is_clearly_worth_more():
    """Two frontiers of about the same worth either side of the robot: re-ranked after
    every scan, the choice swung between them and the moves went into turning on the spot."""
    p = Planner(CFG)
    g = p.grid
    ii, jj = np.indices(g.shape)
    ci, cj = g.cell_of(0.0, 0.0)
    p.search.searched[...] = True
    for x in (-0.9, 0.9):  # two equal unsearched rooms, 0.9 m left and right
        i, j = g.cell_of(x, 0.0)
        p.search.searched[(np.abs(ii - i) <= 15) & (np.abs(jj - j) <= 15)] = False
    first = p.search.frontier(g, g.blocked())
    side = np.sign(np.nonzero(first)[1].mean() - cj)
    g.pose = (-0.2 * side, 0.0, math.pi / 2)  # a step toward the other one, facing neither
    p.search.rechoose = True  # as after a head scan
    again = p.search.frontier(g, g.blocked())
    assert np.sign(np.nonzero(again)[1].mean() - cj) == side  # kept: two moves are no reason
    p.search.config = msgspec.structs.replace(p.search.config, search_keep_aim_moves=0.0)
    p.search.rechoose = True
    swung = p.search.frontier(g, g.blocked())
    assert np.sign(np.nonzero(swung)[1].mean() - cj) == -side  # without: it swings


def test_a_target_beyond_the_map_edge_moves_the_map_toward_it_not_the_goal_to_the_edge():
    """narrow-door: the ball 3.4 m ahead on a map reaching 2.5 m; the clamped goal, the
    stretch of edge toward it, lay behind the central block's wall. The window moves toward
    the target as far as the robot stays out of the re-centring margin."""
    p = Planner(PlannerConfig())  # the shipped 5 m map, 1 m re-centring margin
    p.on_estimate(seen(3.4, 0.1))
    assert p.target_out_of_map
    cmd, st = p.plan(now=0.0)
    g = p.grid
    assert not p.target_out_of_map and not p.goal_clamped
    assert g.cell_of(g.get("target_x"), g.get("target_y")) is not None
    assert g.inside_margin(0.0, 0.0, p.recentre_cells + 1)  # no re-centring back
    assert cmd is not None and "clamped" not in st.detail


def test_a_search_after_a_lost_target_makes_no_second_body_turn():
    """The body turn brings the half behind the pan range into view once; a search after a
    forgotten target starts on a map searched around already (11 moves saved each time)."""
    p = Planner(CFG)
    p.on_estimate(nothing())
    now = 0.0
    moves = []
    for _ in range(40):
        cmd, st = p.plan(now=now)
        if cmd is not None:
            moves.append(st.detail)
            done(p, cmd)
        now += 2.0
        if len(moves) > CFG.search_turn_moves:
            break
    assert sum("body turn" in d for d in moves) == CFG.search_turn_moves
    p.on_estimate(seen(1.0, 0.5))  # a sighting ends the search ...
    p.plan(now=now)
    p._forget_target()  # ... and the target is lost again
    p.on_estimate(nothing())
    details = []
    for _ in range(20):
        now += 2.0
        cmd, st = p.plan(now=now)
        details.append(st.detail)
        if cmd is not None:
            break
    assert cmd is not None and "body turn" not in st.detail and "frontier" in st.detail
