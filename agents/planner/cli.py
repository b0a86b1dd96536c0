"""``pneurob plan``: stand-alone planning on a map file, as the thesis's planner could.

Coordinates are the map's own cells: x = column, y = row, (0, 0) the top-left cell
(MovingAI convention). ``--scale K`` turns each map cell into K x K grid cells of
``--resolution`` metres; the robot's moves (23 cm, 16°) are metric, so scale and resolution
decide how many moves a path takes. Exit codes: 0 path found, 1 no path (unreachable, boxed
in, flat), 2 bad input (not a map, start or goal outside or blocked).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import msgspec
import numpy as np

from pneurob.blackboard.agent import common_arguments
from pneurob.blackboard.schemas import STEPS, MoveResult
from pneurob.system.config import config_from_args

from .grid import Grid
from .maps import MapError, load_map, scale_map
from .paths import descent_path, path_length
from .planner import Planner
from .render import field_image
from .solver import flood_from_goal, solve, solve_thesis


class PlanError(Exception):
    """A request ``pneurob plan`` cannot serve; ``code`` is the exit status."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"coordinates must be finite, got {text!r}")
    return x, y


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="MovingAI .map file or image (PNG/PGM; dark = blocked)")
    p.add_argument("--start", type=_point, required=True, help="start cell X,Y (x = column)")
    p.add_argument("--goal", type=_point, required=True, help="goal cell X,Y")
    p.add_argument("--out", type=Path, help="write a PNG of the field with the path")
    p.add_argument("--grid-path", action="store_true",
                   help="path of grid cells (steepest ascent) instead of discrete robot moves")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--scale", type=int, default=1, help="grid cells per map cell (default 1)")
    p.add_argument("--resolution", type=float, default=None,
                   help="metres per grid cell (default 0.02, thesis ch. 6)")
    p.add_argument("--mode", choices=("optimized", "thesis"), default=None,
                   help="solver (default: planner.mode of the configuration)")
    p.add_argument("--grow-m", type=float, default=0.0,
                   help="grow obstacles by this many metres (default 0: the map is final)")
    p.add_argument("--max-moves", type=int, default=2000)
    common_arguments(p)


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``plan`` to the ``pneurob`` command's subparsers."""
    p = subparsers.add_parser("plan", help="plan a path on a map file (thesis ch. 6)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(handler=run)
    return p


def _grid_cell(x: float, y: float, k: int) -> tuple[int, int]:
    """Map cell (x, y) → (row, col) of the padded, scaled grid (the cell's centre)."""
    return int(math.floor(y)) * k + k // 2 + 1, int(math.floor(x)) * k + k // 2 + 1


def _map_point(row: float, col: float, k: int) -> list[float]:
    """Grid (row, col) → map (x, y) in map cells."""
    return [round((col - 1 + 0.5) / k - 0.5, 3), round((row - 1 + 0.5) / k - 0.5, 3)]


def plan_on_map(args: argparse.Namespace) -> dict:
    if args.scale < 1:
        raise PlanError(f"--scale must be >= 1, got {args.scale}", 2)
    shared = config_from_args(args)  # the shared configuration's planner and robot tables
    if args.resolution is None:
        args.resolution = shared.planner.resolution_m
    if args.mode is None:
        args.mode = shared.planner.mode
    if not (math.isfinite(args.resolution) and args.resolution > 0):
        raise PlanError(f"--resolution must be > 0, got {args.resolution}", 2)
    try:
        raw = load_map(args.map)
    except MapError as exc:
        raise PlanError(str(exc), 2) from None
    mh, mw = raw.shape
    for name, (x, y) in (("start", args.start), ("goal", args.goal)):
        if not (0 <= x < mw and 0 <= y < mh):
            raise PlanError(f"{name} ({x:g}, {y:g}) is outside the {mw} x {mh} map", 2)
        if raw[int(y), int(x)]:
            raise PlanError(f"{name} ({x:g}, {y:g}) is in a blocked cell", 2)
    k = args.scale
    blocked_raw = np.pad(scale_map(raw, k), 1, constant_values=True)
    config = msgspec.structs.replace(
        shared.planner, rows=blocked_raw.shape[0], cols=blocked_raw.shape[1],
        resolution_m=args.resolution, mode=args.mode, growth_m=max(0.0, args.grow_m),
        goal_reached_m=shared.robot.step_m,
        target_radius_m=0.5 * args.resolution, clamp_target_to_map=False,
        recentre_margin_m=0.0,  # the map file is the whole world: never shift it
    )
    grid = Grid.allocate(*blocked_raw.shape, args.resolution, (0.0, 0.0))
    grid.occupancy[blocked_raw] = 255
    si, sj = _grid_cell(*args.start, k)
    gi, gj = _grid_cell(*args.goal, k)
    sx, sy = grid.centre(si, sj)
    gx, gy = grid.centre(gi, gj)
    grid.pose = (sx, sy, math.atan2(gy - sy, gx - sx))
    planner = Planner(config, grid=grid)
    planner.set_target_xy(gx, gy)
    grid.goal[:] = False  # the goal is exactly the goal's map cell
    r0, c0 = int(math.floor(args.goal[1])) * k + 1, int(math.floor(args.goal[0])) * k + 1
    grid.goal[r0 : r0 + k, c0 : c0 + k] = True
    blocked = grid.blocked()
    if blocked[si, sj] or blocked[gi, gj]:
        raise PlanError(f"start or goal lies within {args.grow_m} m of an obstacle", 2)
    reach = flood_from_goal(blocked.view(np.uint8), grid.goal.view(np.uint8))
    if not reach[si, sj]:
        raise PlanError("no path: the start is not connected to the goal", 1)

    t0 = time.perf_counter()
    if args.mode == "thesis":
        res = solve_thesis(grid.potential, blocked, grid.goal, warm=False,
                           iterations=config.thesis_first_iterations)
        value = -grid.potential
    else:
        res = solve(grid.potential, blocked, grid.goal, warm=False, tol=config.tolerance,
                    max_iter=config.max_iterations)
        value = grid.potential
    solve_ms = (time.perf_counter() - t0) * 1e3
    grid.put("field_valid", 1.0)
    out: dict = {"mode": args.mode, "solve_ms": round(solve_ms, 3), "iterations": res.iterations,
                 "converged": res.converged, "scale": k}
    if args.grid_path:
        cells, reached = descent_path(value, blocked, grid.goal, (si, sj))
        out.update(reached=reached, path=[_map_point(r, c, k) for r, c in cells],
                   length=round(path_length(cells) / k, 3),
                   state="reached" if reached else "flat")
        drawn = [(float(r), float(c)) for r, c in cells]
        field = value.copy()
    else:
        drawn = [grid.to_cell(sx, sy)]
        moves: list[str] = []
        state = "planning"
        detail = ""
        for _ in range(args.max_moves):
            cmd, st = planner.plan()
            state, detail = st.state, st.detail
            if cmd is None:
                break
            moves.append(cmd.move)
            planner.on_move_result(MoveResult(seq=cmd.seq, move=cmd.move, outcome="completed"))
            if cmd.move in STEPS:
                drawn.append(grid.to_cell(*grid.pose[:2]))
        else:
            detail = f"no arrival within {args.max_moves} moves"
        length = sum(math.dist(a, b) for a, b in zip(drawn, drawn[1:], strict=False)) / k
        field = grid.potential if args.mode == "optimized" else -grid.potential
        out.update(reached=state == "reached", state=state, detail=detail, moves=moves,
                   path=[_map_point(r - 0.5, c - 0.5, k) for r, c in drawn],
                   length=round(length, 3))
        drawn = [(r - 0.5, c - 0.5) for r, c in drawn]
    if args.out is not None:
        img = field_image(field, blocked, drawn, (si, sj), (gi, gj),
                          log_scale=args.mode == "optimized")
        if not cv2.imwrite(str(args.out), img):
            raise PlanError(f"could not write {args.out}", 2)
        out["image"] = str(args.out)
    return out


def run(args: argparse.Namespace) -> int:
    try:
        out = plan_on_map(args)
    except PlanError as exc:
        if args.json:
            print(json.dumps({"reached": False, "error": str(exc)}))
        print(f"pneurob plan: {exc}", file=sys.stderr)
        return exc.code
    if args.json:
        print(json.dumps(out))
    else:
        what = "cells" if args.grid_path else f"map cells, {len(out.get('moves', []))} moves"
        print(f"{out['state']}: path length {out['length']:.2f} {what}; "
              f"solve {out['solve_ms']:.1f} ms, {out['iterations']} iterations")
        if out.get("image"):
            print(f"field written to {out['image']}")
    if not out["reached"]:
        print(f"pneurob plan: goal not reached ({out['state']}) {out.get('detail', '')}",
              file=sys.stderr)
        return 1
    return 0
