"""The Planner: estimates in, moves and clear states out; restart from an existing grid."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.grid import STATE_LEN, Grid, GridError
from pneurob.agents.planner.planner import Planner, PlannerInputError, growth_m
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult, PlannerMap

CFG = PlannerConfig(rows=150, cols=150)  # 3 m x 3 m keeps the tests fast


def reading(d: float, a: float, sd: float = 0.05, sa: float = 0.05) -> AbstractReading:
    return AbstractReading(source="fusion", valid=True, distance=d, sigma_distance=sd, angle=a,
                           sigma_angle=sa)


NONE = AbstractReading(source="fusion", valid=False, status="no_echo")


def estimate(target=None, obstacle=None, behaviour="plan") -> FusionEstimate:
    return FusionEstimate(target=target or NONE, obstacle=obstacle or NONE, behaviour=behaviour)


def target_estimate(planner: Planner, tx: float, ty: float, **kw) -> FusionEstimate:
    x, y, th = planner.grid.pose
    a = math.atan2(ty - y, tx - x) - th
    return estimate(reading(math.hypot(tx - x, ty - y), math.atan2(math.sin(a), math.cos(a))),
                    **kw)


def done(planner: Planner, cmd) -> None:
    planner.on_move_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed"))


def block(planner: Planner, x0: float, y0: float, x1: float, y1: float) -> None:
    """Put a known obstacle (belief 255) into the map, in metres, and regrow the mask."""
    g = planner.grid
    i0, j0 = g.cell_of(x0, y0)
    i1, j1 = g.cell_of(x1, y1)
    g.occupancy[i0 : i1 + 1, j0 : j1 + 1] = 255
    g.rebuild(planner.growth_cells, planner.config.occupancy_threshold)


def test_growth_is_half_of_diameter_plus_security():
    assert growth_m(PlannerConfig(), RobotGeometry()) == pytest.approx(0.225)
    assert growth_m(PlannerConfig(growth_m=0.1), RobotGeometry()) == 0.1


def test_no_target_then_planning_then_reached():
    p = Planner(CFG)
    assert p.plan(now=0.0)[1].state == "searching"  # no target: the search begins
    assert Planner(msgspec.structs.replace(CFG, search_enabled=False)).plan()[1].state == "no_target"
    p.on_estimate(estimate(reading(1.2, 0.0)))
    cmd, st = p.plan()
    assert st.state == "planning" and cmd is not None and cmd.move == "forward"
    assert "line to the target clear" in st.detail  # in view, nothing mapped: the sight line
    p = Planner(msgspec.structs.replace(CFG, sight_line=False))  # the field's own answer
    p.on_estimate(estimate(reading(1.2, 0.0)))
    cmd, st = p.plan()
    assert st.state == "planning" and cmd is not None and cmd.move == "forward"
    assert st.iterations > 0 and st.solve_ms > 0 and st.best_sequence[0] == "forward"
    p2 = Planner(CFG)
    p2.on_estimate(estimate(reading(0.3, 0.2)))
    cmd, st = p2.plan()
    assert cmd is None and st.state == "reached"


def test_walks_round_an_obstacle_to_the_target_without_collision():
    p = Planner(CFG)
    block(p, 0.35, -0.3, 0.45, 0.3)  # a 60 cm wall between robot and target
    p.on_estimate(target_estimate(p, 1.1, 0.0))
    blocked = p.grid.blocked()
    at_start = Grid.allocate(*p.grid.shape, p.grid.resolution, p.grid.origin)  # frame only
    for _ in range(60):
        p.on_estimate(target_estimate(p, 1.1, 0.0))
        cmd, st = p.plan()
        if cmd is None:
            break
        done(p, cmd)
        assert not blocked[at_start.cell_of(*p.grid.pose[:2])]  # the map may re-centre
    assert st.state == "reached", st


def test_obstacle_estimate_is_stamped_as_a_grown_gaussian():
    p = Planner(CFG)
    # 1.0 m: beyond the sonar's blanking edge (sonar_near_m), within obstacle_stamp_range_m
    p.on_estimate(estimate(reading(2.0, 0.0), obstacle=reading(1.0, 0.0, 0.04, 0.04)))
    g = p.grid
    i, j = g.cell_of(1.0, 0.0)
    assert g.occupancy[i, j] == 255 and g.obstacle[i, j]
    # grown by 22.5 cm, not much more
    assert g.obstacle[g.cell_of(1.0 - 0.04 - 0.2, 0.0)]
    assert not g.obstacle[g.cell_of(1.0 - 0.04 - 0.3, 0.0)]
    # the tail of the Gaussian stays below the obstacle threshold
    ti, tj = g.cell_of(1.0 + 0.12, 0.0)
    assert 0 < g.occupancy[ti, tj] < CFG.occupancy_threshold
    # an obstacle right at the target is the ball itself, not stamped
    q = Planner(CFG)
    q.on_estimate(estimate(reading(1.0, 0.0), obstacle=reading(1.05, 0.0)))
    assert q.grid.occupancy.max() == 0
    # too vague to stamp
    q.on_estimate(estimate(reading(1.0, 0.0), obstacle=reading(0.6, 0.0, 0.04, 1.0)))
    assert q.grid.occupancy.max() == 0


def test_target_moves_with_its_estimate():
    p = Planner(CFG)
    p.on_estimate(estimate(reading(1.0, 0.0)))
    first = np.argwhere(p.grid.goal).mean(axis=0)
    p.on_estimate(estimate(reading(1.0, math.pi / 2)))
    second = np.argwhere(p.grid.goal).mean(axis=0)
    i, j = p.grid.cell_of(0.0, 1.0)
    assert np.hypot(*(second - (i, j))) < 2 and np.hypot(*(second - first)) > 40


def test_straight_ahead_steps_without_iterating_only_when_clear():
    p = Planner(CFG)
    p.on_estimate(estimate(reading(1.2, 0.0), behaviour="straight_ahead"))
    cmd, st = p.plan()
    assert cmd.move == "forward" and st.state == "straight_ahead" and st.iterations == 0
    q = Planner(CFG)
    block(q, 0.1, -0.05, 0.15, 0.05)
    q.on_estimate(estimate(reading(1.2, 0.0), behaviour="straight_ahead"))
    cmd, st = q.plan()
    assert st.state != "straight_ahead" and st.iterations > 0


def test_unreachable_when_target_inside_an_obstacle():
    p = Planner(CFG)
    block(p, 0.9, -0.1, 1.1, 0.1)
    p.on_estimate(estimate(reading(1.0, 0.0)))
    cmd, st = p.plan()
    assert cmd is None and st.state == "unreachable" and "inside" in st.detail


def test_unreachable_when_target_enclosed():
    p = Planner(CFG.__class__(rows=150, cols=150, growth_m=0.02))
    block(p, 0.7, -0.4, 0.72, 0.4)
    block(p, 1.3, -0.4, 1.32, 0.4)
    block(p, 0.7, -0.42, 1.32, -0.4)
    block(p, 0.7, 0.4, 1.32, 0.42)
    p.on_estimate(estimate(reading(1.0, 0.0)))
    cmd, st = p.plan()
    assert cmd is None and st.state == "unreachable" and "enclosed" in st.detail


def test_boxed_in_when_no_step_is_free():
    p = Planner(CFG.__class__(rows=150, cols=150, growth_m=0.0))
    g = p.grid
    i, j = g.cell_of(0.0, 0.0)
    yy, xx = np.mgrid[: g.shape[0], : g.shape[1]]
    g.occupancy[(yy - i) ** 2 + (xx - j) ** 2 > 8**2] = 255  # a 16 cm pocket ...
    g.occupancy[i, j : j + 30] = 0  # ... with a 2 cm slot out to the target's room
    g.occupancy[:, j + 30 :] = 0
    g.occupancy[0, :] = 255
    g.rebuild(p.growth_cells, 128)
    # no heading 10° + k·16° (k = -11..11), forward or backward, is within 6° of the slot
    g.pose = (0.01, 0.01, math.radians(10.0))
    p.on_estimate(target_estimate(p, 1.0, 0.0))
    assert g.blocked()[i, j + 20] == 0  # the slot is open: the target is reachable
    cmd, st = p.plan()
    assert cmd is None and st.state == "boxed_in"


def test_flat_field_is_reported_not_followed():
    cfg = PlannerConfig(rows=150, cols=150, mode="thesis", thesis_first_iterations=2)
    p = Planner(cfg)
    p.on_estimate(estimate(reading(1.3, 0.0)))
    cmd, st = p.plan()
    assert cmd is None and st.state == "flat"


def test_thesis_mode_plans_when_iterated_enough():
    cfg = PlannerConfig(rows=100, cols=100, mode="thesis", thesis_first_iterations=1500)
    p = Planner(cfg)
    p.on_estimate(estimate(reading(0.9, 0.0)))
    cmd, st = p.plan()
    assert st.state == "planning" and cmd.move == "forward"


def test_trail_repels_and_is_kept():
    p = Planner(CFG)
    p.on_estimate(estimate(reading(1.5, 0.0)))  # three steps and still short of the ball
    for _ in range(3):
        cmd, _ = p.plan()
        done(p, cmd)
    assert p.grid.visits.sum() == 3
    assert p.grid.potential[p.grid.cell_of(0.0, 0.0)] == 0.0  # the start is repulsive now


def _buffers(rows=150, cols=150):
    return (np.zeros((rows, cols)), np.zeros((rows, cols), np.uint8),
            np.zeros((rows, cols), np.uint8), np.zeros(STATE_LEN))


def test_restart_continues_from_an_existing_grid():
    bufs = _buffers()
    res, origin = 0.02, (-1.5, -1.5)
    a = Planner(CFG, grid=Grid.from_buffers(*bufs, res, origin))
    a.on_estimate(estimate(reading(1.2, 0.3), obstacle=reading(0.5, -0.3)))
    cold = None
    for _ in range(3):
        cmd, st = a.plan()
        cold = cold or st
        done(a, cmd)
    pose, goal, obstacle = a.grid.pose, a.grid.goal.copy(), a.grid.obstacle.copy()
    last_seq = cmd.seq
    del a  # the planner "crashes"; the buffers survive
    b = Planner(CFG, grid=Grid.from_buffers(*bufs, res, origin))
    assert b.grid.pose == pose
    assert np.array_equal(b.grid.goal, goal) and np.array_equal(b.grid.obstacle, obstacle)
    b.on_move_result(MoveResult(seq=last_seq, move="forward", outcome="completed"))  # replay
    assert b.grid.pose == pose
    cmd, st = b.plan()
    assert st.state == "planning" and cmd.seq == last_seq + 1
    assert st.iterations < cold.iterations  # warm start from the stored field


def test_a_restart_with_a_move_in_flight_does_not_issue_that_seq_again():
    """Found by the fault campaign (run021): the planner issued move 5, was replaced before
    its result came, and the new planner issued another move 5, which motion walked too
    while dead reckoning counted one."""
    bufs = _buffers()
    res, origin = 0.02, (-1.5, -1.5)
    a = Planner(CFG, grid=Grid.from_buffers(*bufs, res, origin))
    a.on_estimate(estimate(reading(1.2, 0.3)))
    cmd, _ = a.plan()
    done(a, cmd)
    in_flight, _ = a.plan()  # issued; the planner dies before motion reports it
    pose = a.grid.pose
    del a
    b = Planner(CFG, grid=Grid.from_buffers(*bufs, res, origin))
    assert b.grid.get("issued_planner_seq") == in_flight.seq + 1
    assert b.grid.get("next_planner_seq") == in_flight.seq  # issued, not applied
    b.on_move_result(MoveResult(seq=in_flight.seq, move=in_flight.move, outcome="completed"))
    assert b.grid.pose != pose  # the late result is dead-reckoned, once
    moved = b.grid.pose
    b.on_move_result(MoveResult(seq=in_flight.seq, move=in_flight.move, outcome="completed"))
    assert b.grid.pose == moved
    b.on_estimate(estimate(reading(1.0, 0.3)))
    cmd, _ = b.plan()
    assert cmd.seq == in_flight.seq + 1


def test_a_reversed_result_sent_again_after_a_restart_is_not_stepped_back_twice():
    """Found by the fault campaign (run030 of the last long run): motion sent its recent
    results again to a replaced planner; a reversed move's three steps back carry seq -1,
    so the new planner walked two of them again (0.48 m off)."""
    bufs = _buffers()
    res, origin = 0.02, (-1.5, -1.5)
    a = Planner(CFG, grid=Grid.from_buffers(*bufs, res, origin))
    a.on_estimate(estimate(reading(1.2, 0.3)))
    cmd, _ = a.plan()
    reversed_ = MoveResult(seq=cmd.seq, move=cmd.move, outcome="reversed", dx=-0.69,
                           bumper_events=1, recovery="3 steps back")
    a.on_motion_result(reversed_)
    pose = a.grid.pose
    del a
    b = Planner(CFG, grid=Grid.from_buffers(*bufs, res, origin))
    assert b.grid.pose == pose
    b.on_motion_result(reversed_)  # the re-send
    assert b.grid.pose == pose


def test_a_restarted_planner_agent_waits_for_the_move_it_had_in_flight() -> None:
    from types import SimpleNamespace

    from pneurob.agents.planner.process import PlannerAgent

    bufs = _buffers()
    grid = Grid.from_buffers(*bufs, 0.02, (-1.5, -1.5))
    grid.put("next_planner_seq", 5.0)
    grid.put("issued_planner_seq", 6.0)  # move 5 issued, its result never applied
    warnings = []
    rt = SimpleNamespace(config=SimpleNamespace(robot=RobotGeometry()),
                         log=SimpleNamespace(warning=lambda *a, **k: warnings.append((a, k))),
                         clock=SimpleNamespace(now=lambda: 100.0, stamp=lambda: 100.0, time_scale=1.0,
                                               seconds=lambda s, minimum=0.0: max(s, minimum)))
    agent = PlannerAgent(rt, Planner(CFG, grid=grid))
    assert agent.outstanding == 5 and agent.outstanding_since == 100.0
    assert warnings and warnings[0][1]["seq"] == 5
    fresh = PlannerAgent(rt, Planner(CFG, grid=Grid.from_buffers(*_buffers(), 0.02, (-1.5, -1.5))))
    assert fresh.outstanding is None


def test_bad_estimates_are_refused_without_changing_the_map():
    p = Planner(CFG)
    p.on_estimate(estimate(reading(1.2, 0.0)))
    before = (p.grid.state.copy(), p.grid.occupancy.copy())
    for field, value in (("distance", math.nan), ("angle", math.inf),
                         ("sigma_distance", 0.0), ("sigma_angle", -0.1)):
        bad = estimate(reading(1.0, 0.1), obstacle=reading(0.5, 0.0))
        setattr(bad.obstacle if field != "angle" else bad.target, field, value)
        with pytest.raises(PlannerInputError):
            p.on_estimate(bad)
    assert np.array_equal(p.grid.state, before[0])
    assert np.array_equal(p.grid.occupancy, before[1])
    with pytest.raises(PlannerInputError, match="unknown move"):
        p.on_move_result(MoveResult(seq=1, move="jump", outcome="completed"))
    with pytest.raises(PlannerInputError):
        p.set_target_xy(math.nan, 0.0)


def test_target_outside_the_map():
    p = Planner(CFG)
    p.on_estimate(estimate(reading(4.0, 0.0)))  # the map ends 1.5 m ahead
    cmd, st = p.plan()
    assert st.state == "planning" and "clamped" in st.detail and cmd.move == "forward"
    q = Planner(PlannerConfig(rows=150, cols=150, clamp_target_to_map=False))
    q.on_estimate(estimate(reading(4.0, 0.0)))
    cmd, st = q.plan()
    assert cmd is None and st.state == "unreachable" and "outside" in st.detail


def test_corrupt_buffers_are_refused():
    pot, occ, vis, state = _buffers()
    state[0] = math.nan
    with pytest.raises(GridError, match="non-finite"):
        Grid.from_buffers(pot, occ, vis, state, 0.02, (0.0, 0.0))
    with pytest.raises(GridError, match="float64"):
        Grid.from_buffers(pot.astype(np.float32), occ, vis, np.zeros(STATE_LEN), 0.02, (0, 0))
    with pytest.raises(GridError, match="occupancy"):
        Grid.from_buffers(pot, occ[:10], vis, np.zeros(STATE_LEN), 0.02, (0, 0))
    with pytest.raises(GridError, match="state"):
        Grid.from_buffers(pot, occ, vis, np.zeros(3), 0.02, (0, 0))
    with pytest.raises(GridError, match="resolution"):
        Grid.from_buffers(pot, occ, vis, np.zeros(STATE_LEN), -1.0, (0, 0))


def test_snapshot_is_a_downsampled_uint8_map():
    p = Planner(PlannerConfig())
    p.on_estimate(estimate(reading(1.2, 0.0), obstacle=reading(0.6, 0.3)))
    p.plan()
    m = p.snapshot_map(max_side=125)
    assert isinstance(m, PlannerMap) and (m.width, m.height) == (125, 125)
    assert len(m.potential) == len(m.occupancy) == 125 * 125
    assert m.resolution == pytest.approx(0.04)
    occ = np.frombuffer(m.occupancy, np.uint8)
    assert occ.max() == 255


def test_every_write_to_the_buffers_is_inside_the_write_guard():
    """Between two guarded windows the buffers must not change (a seqlock reader relies on
    it), and the counter is even whenever no write is in progress."""
    bufs = _buffers()
    seq = [0]
    outside_writes = []
    last_exit: list[np.ndarray] = []

    class Seqlock:
        def __enter__(self):
            if last_exit and not all(np.array_equal(a, b) for a, b in zip(last_exit, bufs,
                                                                           strict=True)):
                outside_writes.append(seq[0])
            seq[0] += 1

        def __exit__(self, *exc):
            seq[0] += 1
            last_exit[:] = [b.copy() for b in bufs]

    p = Planner(CFG, grid=Grid.from_buffers(*bufs, 0.02, (-1.5, -1.5)), write_guard=Seqlock)
    for _ in range(3):
        p.on_estimate(target_estimate(p, 1.2, 0.3, obstacle=reading(0.6, -0.2)))
        cmd, _ = p.plan()
        p.snapshot_map()
        done(p, cmd)
    Seqlock().__enter__()  # final check of the last interval
    assert outside_writes == []
    assert seq[0] % 2 == 1 and seq[0] >= 3 * 4 * 2  # target, obstacle, solve, result


def _thesis_room_planner(growth):
    from pneurob.agents.planner.maps import rasterise_scenario
    from pneurob.sim.scenario import load_scenario

    scn = load_scenario("thesis-room")
    blocked = rasterise_scenario(scn, 0.02)
    grid = Grid.allocate(*blocked.shape, 0.02, (0.0, 0.0))
    grid.occupancy[blocked] = 255
    grid.pose = (scn.start.x, scn.start.y, scn.start.theta)
    # the grid is the whole room here (room frame): no re-centring
    return Planner(PlannerConfig(growth_m=growth, recentre_margin_m=0.0), grid=grid), scn


@pytest.mark.parametrize("growth, expected", [(0.15, "reached"), (-1.0, "reached")])
def test_thesis_room_run_with_fused_target(growth, expected):
    """The thesis room's 50 cm door, approached head-on from the start pose, is passable both
    with 15 cm growth and with the thesis's 22.5 cm (a 5 cm channel on the move lattice)."""
    p, scn = _thesis_room_planner(growth)
    blocked = p.grid.blocked()
    st = None
    for _ in range(40):
        p.on_estimate(target_estimate(p, scn.ball.x, scn.ball.y))
        cmd, st = p.plan()
        if cmd is None:
            break
        done(p, cmd)
        assert not blocked[p.grid.cell_of(*p.grid.pose[:2])]
    assert st.state == expected, st
    if expected == "boxed_in":
        assert 2.2 < p.grid.pose[0] < 2.7  # at the doorway


def test_obstacle_decay_forgets_moving_obstacles():
    p = Planner(PlannerConfig(rows=150, cols=150, obstacle_decay=0.5))
    p.on_estimate(estimate(reading(1.2, 0.0), obstacle=reading(1.0, 0.4)))
    cell = p.grid.cell_of(*p.grid.pose[:2])
    i, j = p.grid.cell_of(1.0 * math.cos(0.4), 1.0 * math.sin(0.4))
    assert p.grid.obstacle[i, j] and cell is not None
    p.on_move_result(MoveResult(seq=0, move="left", outcome="completed"))
    assert p.grid.occupancy[i, j] == 127 and not p.grid.obstacle[i, j]
    p.on_move_result(MoveResult(seq=1, move="left", outcome="reversed"))  # no displacement
    assert p.grid.pose[2] == pytest.approx(RobotGeometry().turn_rad)


def _serpentine_planner(log_field: bool) -> Planner:
    """A 3 m map of 4-cell corridors in switchbacks (29 of them, ~4000 cells of path): at
    the robot, far down, the field is about 1e-1000, far below the smallest double."""
    # a point robot (no body outline, no blind-step rule): 8 cm corridors test the field
    cfg = msgspec.structs.replace(CFG, growth_m=0.0, trail_repulsion=False,
                                  recentre_margin_m=0.0, search_enabled=False,
                                  body_footprint=False, no_blind_steps=False)
    p = Planner(cfg)
    p.log_field = log_field
    g = p.grid
    H, W = g.shape
    for k, r in enumerate(range(5, H - 1, 5)):
        g.occupancy[r, 1:W - 1] = 255
        gap = slice(W - 6, W - 2) if k % 2 == 0 else slice(2, 6)
        g.occupancy[r, gap] = 0
    g.rebuild(p.growth_cells, cfg.occupancy_threshold)
    res, (ox, oy) = g.resolution, g.origin
    g.pose = (ox + 10.5 * res, oy + 2.5 * res, 0.0)  # bottom corridor, facing its gap (+x)
    p.set_target_xy(ox + 75.5 * res, oy + (H - 3.5) * res)  # the top corridor
    return p


def test_log_field_keeps_the_direction_where_the_linear_field_underflows():
    """Down a long serpentine the linear field is 0 at the robot (below 1e-308): no
    direction. The log field (solve_log, Wray et al. 2016) still ranks the moves: the robot
    steps along its corridor toward the gap."""
    linear = _serpentine_planner(log_field=False)
    cmd, state = linear.plan()
    assert cmd is None and state.state in ("flat", "unreachable")
    assert linear.grid.potential[2, 10] == 0.0
    p = _serpentine_planner(log_field=True)
    cmd, state = p.plan()
    assert state.state == "planning" and cmd is not None and cmd.move == "forward"
    assert p.grid.potential[2, 10] == 0.0  # the shared linear view underflows all the same
    assert -1e4 < p._lphi[2, 10] < math.log(1e-308)


def test_a_reached_ball_stays_reached_under_estimate_noise_until_it_moves():
    """Regression (kill campaign run005, blackboard mode): reached at 0.76 m ("ahead within
    one step"), the next estimate of the same ball came out a few cm off, the planner
    answered straight_ahead and the robot walked into the ball. Reached holds while the
    robot stands and the target stays within reached_hold_m; a moved ball is walked to."""
    p = Planner(CFG)
    p.on_estimate(estimate(reading(0.70, 0.0)))
    assert p.plan()[1].state == "reached"
    p.on_estimate(estimate(reading(0.70 + 0.8 * CFG.reached_hold_m, 0.15)))  # noise, not a move
    cmd, st = p.plan()
    assert cmd is None and st.state == "reached", st
    p.on_estimate(estimate(reading(1.4, 0.0)))  # the ball was moved 0.7 m away: walk again
    cmd, st = p.plan()
    assert cmd is not None and st.state != "reached", st
    # the robot moved: the hold is gone, the distance decides again
    q = Planner(CFG)
    q.on_estimate(estimate(reading(0.70, 0.0)))
    assert q.plan()[1].state == "reached"
    q.grid.pose = (-0.5, 0.0, 0.0)  # (an operator's step back) the same ball, 1.2 m away now
    q.on_estimate(target_estimate(q, 0.70, 0.0))
    cmd, st = q.plan()
    assert cmd is not None and st.state != "reached", st


def test_a_move_that_met_something_without_moving_is_not_chosen_again_from_there():
    """5 m room 15 of seed 7: a step back whose body met a wall end was aborted by the
    bumper where the robot stood, and the field chose the same step back 100 times."""
    p = Planner(CFG)
    p.on_estimate(estimate(reading(1.2, 0.3)))
    cmd, _ = p.plan()
    assert cmd is not None
    first = cmd.move
    pose = p.grid.pose
    p.on_motion_result(MoveResult(seq=cmd.seq, move=first, outcome="aborted", bumper_events=2,
                                  detail="the redone move failed too: full stop"))
    assert p.grid.pose == pose
    p.on_estimate(estimate(reading(1.2, 0.3)))
    again, _ = p.plan()
    assert again is not None and again.move != first
    # a move that changes the pose lifts the ban
    p.on_motion_result(MoveResult(seq=again.seq, move=again.move, outcome="completed"))
    assert not p._failed_moves
    # an abort without a contact (a stop) bans nothing
    p.on_estimate(estimate(reading(1.2, 0.3)))
    third, _ = p.plan()
    p.on_motion_result(MoveResult(seq=third.seq, move=third.move, outcome="aborted",
                                  detail="e-stop"))
    assert not p._failed_moves


def test_the_sonar_alone_does_not_move_a_target_the_camera_lost():
    """5 m room 14 of seed 11: with the ball out of the camera's view, a wall's echo in the
    predicted direction passed fusion's gate as the target; the remembered ball walked
    0.8 m off with it and the robot stopped "reached" at the wall."""
    def weighted(target, camera, sonar):
        w = {"camera": camera, "sonar": sonar, "predicted_target": 0.5}
        return FusionEstimate(target=target, obstacle=NONE,
                              weights={"target_distance": w, "target_angle": w})

    p = Planner(CFG)
    p.on_estimate(weighted(reading(1.2, 0.0), camera=0.3, sonar=0.0))
    seen_at = (p.grid.get("target_x"), p.grid.get("target_y"))
    cmd, _ = p.plan()
    p.on_move_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed"))
    assert p.unseen_moves == 1
    x, y, th = p.grid.pose
    wall = reading(0.6, 0.3)  # the sonar's echo of something else, fused as the target
    p.on_estimate(weighted(wall, camera=0.0, sonar=0.8))
    assert (p.grid.get("target_x"), p.grid.get("target_y")) == seen_at
    assert p.unseen_moves == 1
    # with the camera on it, the fused target moves the memory again
    p.on_estimate(weighted(wall, camera=0.3, sonar=0.8))
    assert (p.grid.get("target_x"), p.grid.get("target_y")) != seen_at
    assert p.unseen_moves == 0
    # nor does it bring back a target the planner has forgotten (room 15 of seed 11)
    p._forget_target()
    p.on_estimate(weighted(wall, camera=0.0, sonar=0.8))
    assert p.grid.get("target_valid") == 0.0
    assert p.plan(now=0.0)[1].state == "searching"


def test_a_target_remembered_for_long_is_not_reached_on_memory_alone():
    """5 m room 33 of seed 7: after 21 moves without a sighting the robot stood where the
    remembered ball should be, 1.06 m from the real one, and stopped "reached"."""
    def remembered_for(moves: int) -> Planner:
        p = Planner(CFG)
        p.on_estimate(estimate(reading(1.2, 0.0)))
        for k in range(moves):
            p.on_move_result(MoveResult(seq=k, move="left" if k % 2 else "right",
                                        outcome="completed"))
        p.grid.pose = (0.6, 0.0, 0.0)  # as if walked up to it
        p.on_estimate(estimate())  # nothing in view
        return p

    fresh = remembered_for(CFG.reach_unseen_moves)
    assert fresh.plan(now=0.0)[1].state == "reached"
    old = remembered_for(CFG.reach_unseen_moves + 1)
    cmd, st = old.plan(now=0.0)
    assert st.state == "searching" and "not in view where it should be" in st.detail
    assert old.grid.get("target_valid") == 0.0


def test_a_ban_that_leaves_no_move_is_lifted(monkeypatch):
    """The failed moves' ban must not box the robot in for good (an escape's inverse is
    barred as well: seed 7 room 30 with growth 0.19 ended boxed_in, autonomy-7)."""
    p = Planner(CFG)
    p._failed_moves.add("right")
    seen = []

    def fake(now):
        seen.append(set(p._failed_moves))
        if p._failed_moves:
            return None, p._state("boxed_in", "boxed in")
        return p._command("right"), p._state("planning", "")

    monkeypatch.setattr(p, "_plan", fake)
    cmd, st = p.plan(now=0.0)
    assert cmd is not None and cmd.move == "right" and st.state == "planning"
    assert seen == [{"right"}, set()]


def test_a_ball_gone_from_where_it_was_reached_is_searched_for_again():
    """Continuous mode: the ball was moved out of the camera's view while the robot stood
    at it; 28 of 50 continuous runs of seed 3 stood "reached" 1-4 m from the moved ball."""
    p = Planner(CFG)
    p.on_estimate(estimate(reading(0.6, 0.0)))
    assert p.plan(now=0.0)[1].state == "reached"
    p.on_estimate(estimate(reading(0.6, 0.0)))  # still there: stays reached
    assert p.plan(now=2.0)[1].state == "reached"
    for k in range(CFG.reached_unseen_looks):
        p.on_estimate(estimate())  # gone from view, the robot stands
        assert p.plan(now=4.0 + 2 * k)[1].state == "reached"
    p.on_estimate(estimate())
    cmd, st = p.plan(now=10.0)
    assert st.state == "searching" and "gone from where it was reached" in st.detail
    assert p.grid.get("target_valid") == 0.0 and not p.search.searched.any()
