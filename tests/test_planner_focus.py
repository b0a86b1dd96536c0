"""The focused warm solve: the move it leads to equals the move of a fully converged field."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.grid import dilate
from pneurob.agents.planner.maps import load_map, rasterise_scenario, scale_map
from pneurob.agents.planner.moves import MoveEvaluator, candidate_sequences
from pneurob.agents.planner.paths import descent_path
from pneurob.agents.planner.solver import SolverError, solve
from pneurob.blackboard.robot import RobotGeometry
from pneurob.sim.scenario import load_scenario

MAPS = Path(__file__).parent / "data" / "maps"  # SOURCE.md there: origin and licence
RES = 0.02
N = 250


def _room():
    scn = load_scenario("thesis-room")
    res = scn.width / N
    blocked = dilate(rasterise_scenario(scn, res), 0.225 / res)
    goal = np.zeros_like(blocked)
    gi, gj = int(scn.ball.y / res), int(scn.ball.x / res)
    goal[gi - 2: gi + 3, gj - 2: gj + 3] = True
    return blocked, goal & ~blocked, (int(scn.start.y / res), int(scn.start.x / res))


def _maze():
    raw = load_map(MAPS / "lak103d.map")
    b = scale_map(raw, max(1, N // max(raw.shape)))
    blocked = np.ones((N, N), bool)
    blocked[1: 1 + b.shape[0], 1: 1 + b.shape[1]] = b[: N - 2, : N - 2]
    free = np.argwhere(~blocked)
    goal = np.zeros_like(blocked)
    goal[tuple(free[np.argmin(((free - N / 2) ** 2).sum(axis=1))])] = True
    return blocked, goal, None


def _disc(shape, c, r):
    yy, xx = np.ogrid[: shape[0], : shape[1]]
    return (yy - c[0]) ** 2 + (xx - c[1]) ** 2 <= r * r


def _choice(value, blocked, cell, heading):
    cfg = PlannerConfig()
    ev = MoveEvaluator(blocked, lambda x, y: (y / RES, x / RES), value, RES, RobotGeometry())
    pose = ((cell[1] + 0.5) * RES, (cell[0] + 0.5) * RES, heading)
    best, _ = ev.best(pose, candidate_sequences(cfg.sequence_depth, cfg.max_turns))
    return None if best is None else best.sequence


@pytest.mark.parametrize("world", [_room, _maze], ids=["thesis-room", "maze"])
def test_focused_warm_solves_choose_the_converged_move(world):
    """A sequence of obstacles stamped ahead of the robot; the focused field is carried from
    solve to solve (its deep cells unresolved), the reference is a full solve each time."""
    blocked, goal, start = world()
    phi = np.zeros(blocked.shape)
    solve(phi, blocked, goal, warm=False)
    if start is None or phi[start] <= 0:
        cand = np.argwhere((phi > 0) & ~goal)
        start = tuple(int(v) for v in cand[len(cand) // 3])
    path, _ = descent_path(phi, blocked, goal, start)
    focus = np.argwhere(_disc(blocked.shape, start, 37))  # 3 steps of 11.5 cells + margin
    full, fast, current = phi.copy(), phi.copy(), blocked
    compared = 0
    for ahead, side in ((60, 0), (40, 6), (25, -6), (50, 10)):
        oi, oj = path[min(ahead, len(path) - 1)]
        oc = (oi + side, oj)
        current = (current | _disc(blocked.shape, oc, 5)) & ~_disc(blocked.shape, start, 3)
        current &= ~goal
        rf = solve(full, current, goal, warm=True)
        rr = solve(fast, current, goal, warm=True, focus=focus)
        assert rf.converged and rr.converged
        assert rr.method == "mg-focus"  # passed its own test, no fallback
        assert rr.layers <= rf.layers
        heading = math.atan2(oc[0] - start[0], oc[1] - start[1])
        for h in (heading, heading + math.pi / 2, heading + math.pi):
            assert _choice(fast, current, start, h) == _choice(full, current, start, h)
            compared += 1
        near = _disc(blocked.shape, start, 37) & (full > 0)
        rel = np.abs(fast[near] - full[near]) / full[near]
        assert rel.max() < 1e-5  # the focus is converged to the full solve's precision
    assert compared == 12


def test_focus_must_be_cells():
    blocked = np.zeros((20, 20), bool)
    goal = np.zeros_like(blocked)
    goal[10, 10] = True
    with pytest.raises(SolverError, match="focus"):
        solve(np.zeros(blocked.shape), blocked, goal, focus=np.zeros((3, 3), int))


def _run(focus_solve: bool, obstacles: dict[int, tuple[float, float]]):
    """The thesis-room run of test_planner_planner with sonar obstacles fused on the way."""
    from pneurob.agents.planner.grid import Grid
    from pneurob.agents.planner.planner import Planner
    from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult

    scn = load_scenario("thesis-room")
    blocked = rasterise_scenario(scn, RES)
    grid = Grid.allocate(*blocked.shape, RES, (0.0, 0.0))
    grid.occupancy[blocked] = 255
    grid.pose = (scn.start.x, scn.start.y, scn.start.theta)
    p = Planner(PlannerConfig(growth_m=0.15, recentre_margin_m=0.0, focus_solve=focus_solve),
                grid=grid)

    def rd(d, a):
        return AbstractReading(source="fusion", valid=True, distance=d, sigma_distance=0.05,
                               angle=a, sigma_angle=0.05)

    out = []
    for step in range(40):
        x, y, th = p.grid.pose
        a = math.atan2(scn.ball.y - y, scn.ball.x - x) - th
        target = rd(math.hypot(scn.ball.x - x, scn.ball.y - y), math.atan2(math.sin(a),
                                                                            math.cos(a)))
        ob = rd(*obstacles[step]) if step in obstacles else AbstractReading(
            source="fusion", valid=False, status="no_echo")
        p.on_estimate(FusionEstimate(target=target, obstacle=ob, behaviour="plan"))
        cmd, st = p.plan()
        out.append((st.state, tuple(st.best_sequence)))
        if cmd is None:
            break
        p.on_move_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed"))
    return out


def test_planner_with_focused_solves_moves_as_with_full_solves():
    obstacles = {1: (0.9, 0.35), 3: (0.8, -0.4), 6: (1.0, 0.5), 9: (0.7, -0.3)}
    focused, full = _run(True, obstacles), _run(False, obstacles)
    assert focused == full
    assert len(full) > 5
