"""The live planner on a 10 m x 10 m room (500 x 500 cells of 2 cm): compute per cycle.

Run: ``python -m bench.planner_live``. The thesis room drawn at twice its size (every wall,
the doorway and the ball's distance doubled), the robot driven by the planner's own moves
from the thesis start with fused target estimates each cycle and four sonar obstacles on the
way (as tests/test_planner_focus.py), growth 15 cm. Prints the planner's time per cycle
(``on_estimate`` + ``plan``: stamping, the focused warm solve, the move choice), wall and
CPU, as p50 / p99 / max over the cycles of the run; the autonomy budget is p99 <= 100 ms for
fusion and planner together.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.grid import Grid
from pneurob.agents.planner.maps import rasterise_scenario
from pneurob.agents.planner.planner import Planner
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult
from pneurob.sim.scenario import load_scenario

COMMAND = "python -m bench.planner_live"
RES = 0.02


def _reading(d: float, a: float) -> AbstractReading:
    return AbstractReading(source="fusion", valid=True, distance=d, sigma_distance=0.05,
                           angle=a, sigma_angle=0.05)


def run(cycles: int = 80) -> dict:
    scn = load_scenario("thesis-room")
    blocked = rasterise_scenario(scn, RES / 2)  # 5 m at 1 cm = 10 m at 2 cm
    n = blocked.shape[0]
    grid = Grid.allocate(n, blocked.shape[1], RES, (0.0, 0.0))
    grid.occupancy[blocked] = 255
    sx, sy, bx, by = 2 * scn.start.x, 2 * scn.start.y, 2 * scn.ball.x, 2 * scn.ball.y
    grid.pose = (sx, sy, scn.start.theta)
    cfg = PlannerConfig(rows=n, cols=blocked.shape[1], growth_m=0.15, recentre_margin_m=0.0)
    p = Planner(cfg, grid=grid)
    obstacles = {1: (0.9, 0.35), 3: (0.8, -0.4), 6: (1.0, 0.5), 9: (0.7, -0.3)}
    wall, cpu, states = [], [], []
    for step in range(cycles):
        x, y, th = p.grid.pose
        a = math.atan2(by - y, bx - x) - th
        target = _reading(math.hypot(bx - x, by - y), math.atan2(math.sin(a), math.cos(a)))
        ob = (_reading(*obstacles[step]) if step in obstacles
              else AbstractReading(source="fusion", valid=False, status="no_echo"))
        t0, c0 = time.perf_counter(), time.process_time()
        p.on_estimate(FusionEstimate(target=target, obstacle=ob, behaviour="plan"))
        cmd, st = p.plan()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        states.append(st.state)
        if cmd is None:
            break
        p.on_move_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed"))
    return dict(grid=f"{n}x{blocked.shape[1]}", cycles=len(wall), final=states[-1],
                wall=np.array(wall), cpu=np.array(cpu))


def warm_250() -> list[str]:
    """The 250^2 warm re-solve after one new obstacle (bench.planner's worlds), full and
    focused on the robot's disc: minimum CPU time of 7, with the solver's layers and cycles."""
    from bench.planner import _disc, maze, new_obstacle, thesis_room
    from pneurob.agents.planner.solver import solve

    lines = []
    for name, world in (("thesis room", thesis_room), ("maze (lak103d)", maze)):
        b, g, start = world(250)
        phi = np.zeros(b.shape)
        solve(phi, b, g, warm=False)
        if start is None:
            cand = np.argwhere((phi > 0) & ~g)
            start = tuple(int(v) for v in cand[len(cand) // 3])
        moved = new_obstacle(b, phi, g)
        focus = np.argwhere(_disc(b.shape, start, 37))
        out = []
        for label, f in (("full", None), ("focused", focus)):
            best, r = math.inf, None
            for _ in range(7):
                p = phi.copy()
                c0 = time.process_time()
                r = solve(p, moved, g, warm=True, focus=f)
                best = min(best, (time.process_time() - c0) * 1e3)
            out.append(f"{label} {best:.1f} ms CPU ({r.method}, {r.layers} layers, "
                       f"{r.cycles} cycles)")
        lines.append(f"250² warm after one obstacle, {name}: " + "; ".join(out))
    return lines


def main() -> int:
    load = os.getloadavg()[0]
    for line in warm_250():
        print(line)
    r = run()
    first_wall, first_cpu = r["wall"][0], r["cpu"][0]  # the cold solve (and numba load)
    w, c = r["wall"][1:], r["cpu"][1:]
    print(f"command: {COMMAND}; load average {load:.1f}")
    print(f"grid {r['grid']}, {r['cycles']} cycles, final state {r['final']}; first (cold) "
          f"cycle {first_wall:.0f} ms wall / {first_cpu:.0f} ms CPU")
    for name, v in (("wall", w), ("CPU", c)):
        print(f"warm cycles {name}: p50 {np.percentile(v, 50):.1f} ms, p99 "
              f"{np.percentile(v, 99):.1f} ms, max {v.max():.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
