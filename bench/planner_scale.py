"""Planner at building scale: serpentines and large maps (issue 16), side by side.

Run: ``python -m bench.planner_scale`` (rewrites the "Building scale" section of
docs/planner.md; ``python -m bench.planner`` runs it too). Every case runs in a fresh
process so its peak memory (growth of the resident set during the solve) is its own;
times are wall and CPU time of that process (CPU time is what a solve costs on a free core:
the machine is shared, see the load average in the section).
"""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.planner.maps import load_map, serpentine
from pneurob.agents.planner.paths import astar_length, descent_path, navigation_share, path_length
from pneurob.agents.planner.solver import (
    SizeError,
    check_size,
    flood_from_goal,
    solve_log,
    solve_thesis,
)

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
MAPS = ROOT / "tests" / "data" / "maps"
COMMAND = "python -m bench.planner_scale"
BEGIN, END = "<!-- building-scale: begin -->", "<!-- building-scale: end -->"
SERPENTINES = [(w, s) for w in (6, 10, 20) for s in (5, 10, 20, 40)]
LARGE = (1000, 2000, 4000)
ASTAR_MAX_CELLS = 300_000  # the A* reference is pure Python: bigger maps take minutes


def world(kind: str, a: int, b: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(blocked, goal, start) of a case: ``serp`` width a, b switchbacks (250 columns, as
    many rows as the corridors need, at least 250); ``maze`` lak103d scaled to a x a."""
    if kind == "serp":
        rows = max(250, (b + 1) * a + b + 2)
        blocked, start, g = serpentine(a, b, cols=250, rows=rows)
        goal = np.zeros_like(blocked)
        goal[g] = True
        return blocked, goal, start
    raw = load_map(MAPS / "lak103d.map")
    k = max(1, a // max(raw.shape))
    sb = np.repeat(np.repeat(raw, k, axis=0), k, axis=1)[: a - 2, : a - 2]
    blocked = np.ones((a, a), bool)
    blocked[1 : 1 + sb.shape[0], 1 : 1 + sb.shape[1]] = sb
    goal = np.zeros_like(blocked)
    free = np.argwhere(~blocked)
    c = np.array(blocked.shape) / 2
    goal[tuple(free[np.argmin(((free - c) ** 2).sum(axis=1))])] = True
    reach = flood_from_goal(blocked.view(np.uint8), goal.view(np.uint8)).view(bool) & ~goal
    cells = np.argwhere(reach)
    start = tuple(int(v) for v in cells[np.argmax(((cells - np.argwhere(goal)[0]) ** 2).sum(1))])
    return blocked, goal, start


def _pyamg(blocked, goal):
    import pyamg

    from bench.planner import linear_system

    A, rhs, free = linear_system(blocked, goal)
    ml = pyamg.smoothed_aggregation_solver(A)
    x = ml.solve(rhs, tol=1e-8, maxiter=200)
    out = np.zeros(blocked.shape)
    out[free] = x
    out[goal] = 1.0
    return out


def _log_check_warmup() -> None:
    from pneurob.agents.planner.solver import _log_gs

    z = np.zeros((3, 3))
    _log_gs(z, np.zeros((3, 3), np.uint8), np.zeros((3, 3), np.uint8), 1e-6, 1)


def one(kind: str, a: int, b: int, solver: str) -> dict:
    """One case in this process: solve, then measure the field (after the peak is read)."""
    blocked, goal, start = world(kind, a, b)
    # compile / load the numba cache outside the figures: a small serpentine reaches every
    # kernel (bands, the log-space check); a one-layer warm-up did not (docs/planner.md)
    sb, _, sgc = serpentine(3, 6, cols=40)
    sg = np.zeros_like(sb)
    sg[sgc] = True
    solve_log(np.zeros(sb.shape), sb, sg, warm=False)
    _log_check_warmup()
    try:
        check_size(*blocked.shape, PlannerConfig().max_cells)
    except SizeError as exc:
        return dict(refused=str(exc))
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    field = np.zeros(blocked.shape)
    t0, c0 = time.perf_counter(), time.process_time()
    info: dict = {}
    if solver == "optimized":
        r = solve_log(field, blocked, goal, warm=False)
        info = dict(layers=r.layers, cycles=r.cycles, sweeps=r.sweeps, converged=r.converged)
    elif solver == "thesis":
        r = solve_thesis(field, blocked, goal, iterations=1000, warm=False)
        info = dict(iterations=r.iterations)
    else:
        field = _pyamg(blocked, goal)
    ms, cpu = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
    peak = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) * 1024
    value = -field if solver == "thesis" else field
    reach = flood_from_goal(np.pad(blocked[1:-1, 1:-1], 1, constant_values=True).view(np.uint8),
                            goal.view(np.uint8)).view(bool) & ~goal
    share = navigation_share(value, reach, goal)
    path, reached = descent_path(value, blocked, goal, start)
    out = dict(shape=f"{blocked.shape[0]}x{blocked.shape[1]}", cells=int(blocked.size),
               reachable=int(reach.sum()), ms=ms, cpu_ms=cpu, peak=peak,
               share=share, reached=bool(reached), **info)
    if solver == "optimized":
        out["log10_min"] = float(field[reach].min() / math.log(10))
    if reached and blocked.size <= ASTAR_MAX_CELLS:
        out["path_ratio"] = path_length(path) / astar_length(blocked, start, goal)
    return out


def run_case(kind: str, a: int, b: int, solver: str) -> dict:
    cmd = [sys.executable, "-m", "bench.planner_scale", "--one", kind, str(a), str(b), solver]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=3600)
    if done.returncode != 0:
        return dict(error=done.stderr.strip().splitlines()[-1][:200])
    return json.loads(done.stdout.strip().splitlines()[-1])


def _fmt(r: dict, key: str, spec: str, none: str = "—") -> str:
    v = r.get(key)
    return none if v is None else format(v, spec)


def _row(name: str, solver: str, r: dict) -> str:
    if "refused" in r:
        return f"| {name} | {solver} | refused by the size guard: `{r['refused']}` ||||||||||"
    if "error" in r:
        return f"| {name} | {solver} | error: {r['error']} ||||||||||"
    note = ""
    if solver == "optimized":
        note = (f"{r['layers']} layers, {r['cycles']} CG cycles, {r['sweeps']} check sweeps, "
                f"converged {r['converged']}")
    elif solver == "thesis":
        note = f"{r['iterations']} iterations (fixed)"
    return (f"| {name} | {solver} | {r['shape']} | {r['ms']:.0f} | {r['cpu_ms']:.0f} | "
            f"{r['peak'] / 2**20:.0f} | {r['peak'] / r['cells']:.0f} | "
            f"{100 * r['share']:.2f} % | {'yes' if r['reached'] else 'no'} | "
            f"{_fmt(r, 'path_ratio', '.3f')} | {_fmt(r, 'log10_min', '.0f')} | {note} |")


def main() -> int:
    t_start = time.perf_counter()
    load_start = os.getloadavg()[0]
    rows: list[str] = []
    results: dict = {}
    for w, s in SERPENTINES:
        for solver in ("optimized", "pyamg", "thesis"):
            r = run_case("serp", w, s, solver)
            results[("serp", w, s, solver)] = r
            rows.append(_row(f"serpentine w {w}, {s} switchbacks", solver, r))
            print(rows[-1], flush=True)
    for n in LARGE:
        for solver in (("optimized", "pyamg") if n <= 1000 else ("optimized",)):
            r = run_case("maze", n, 0, solver)
            results[("maze", n, 0, solver)] = r
            rows.append(_row(f"maze (lak103d) {n}²", solver, r))
            print(rows[-1], flush=True)
    total = time.perf_counter() - t_start
    load_end = os.getloadavg()[0]
    opt = [r for k, r in results.items() if k[3] == "optimized" and "cells" in r]
    serp250 = [r for k, r in results.items() if k[0] == "serp" and k[3] == "optimized"
               and r.get("shape", "").startswith("250x")]
    worst_b = max(r["peak"] / r["cells"] for r in opt)
    goals = [
        ("serpentines at 250² cold ≤ 100 ms (CPU)",
         f"{min(r['cpu_ms'] for r in serp250):.0f}-{max(r['cpu_ms'] for r in serp250):.0f} ms",
         all(r["cpu_ms"] <= 100 for r in serp250)),
        ("share 100 % on every serpentine and large map (optimized)",
         f"{100 * min(r['share'] for r in opt):.2f} % lowest", all(r["share"] == 1.0 for r in opt)),
        ("peak ≤ 64 B/cell", f"{worst_b:.0f} B/cell highest", worst_b <= 64),
    ]
    for n, limit in ((1000, 500), (2000, 3000)):
        r = results.get(("maze", n, 0, "optimized"), {})
        if "cpu_ms" in r:
            goals.append((f"{n}² cold ≤ {limit} ms (maze, CPU)", f"{r['cpu_ms']:.0f} ms",
                          r["cpu_ms"] <= limit))
    r2 = results.get(("maze", 2000, 0, "optimized"), {})
    if "peak" in r2:
        goals.append(("2000² peak ≤ 256 MB", f"{r2['peak'] / 2**20:.0f} MB",
                      r2["peak"] <= 256 * 2**20))
    section = f"""{BEGIN}
## Building scale: serpentines and large maps

Command: `{COMMAND}` (this section only; {total:.0f} s, load average {load_start:.1f} at the
start and {load_end:.1f} at the end on {os.cpu_count()} cores: wall times are inflated by
the other engineers' work, CPU time is the process's own). Each case runs in a fresh
process; "peak" is the growth of its resident set during the solve (field, masks, CG
vectors, multigrid hierarchy, pyamg's matrices), "B/cell" that over the map's cells.
Serpentine: 250 columns, corridors of width w joined at alternate ends, one-cell walls
(`maps.serpentine`; rows as the corridors need, at least 250 with the walls sharing the
rest), goal at the far end of the first corridor, start at the far end of the last. Maze:
`lak103d.map` scaled to n², goal at the centre, start the reachable cell farthest from it.
Solvers: **optimized** = `solve_log` (log-space magnitude layers, multigrid-CG, banded deep
layers, relative test 1e-6); **pyamg** = smoothed aggregation, tol 1e-8, on the linear field
(assembly included); **thesis** = short-integer Gauss-Seidel, ω 1.3, 1000 iterations.
Share = reachable cells with a strictly better neighbour; reached = steepest ascent from the
start ends in the goal; path / A* = its length over the shortest 8-connected path (A* only
up to {ASTAR_MAX_CELLS:,} cells: the reference is pure Python); log10 min = the smallest
value of the field (optimized), as a power of ten: far below the smallest double, 1e-308.

| map | solver | grid | wall ms | CPU ms | peak MB | B/cell | share | reached | path / A* | log10 min | note |
|---|---|---|---|---|---|---|---|---|---|---|---|
""" + "\n".join(rows) + """

| goal (issue 16) | measured | met |
|---|---|---|
""" + "\n".join(f"| {g} | {m} | {'yes' if ok else 'no'} |" for g, m, ok in goals) + f"""
{END}"""
    doc = DOCS / "planner.md"
    text = doc.read_text()
    if BEGIN in text and END in text:
        text = text[: text.index(BEGIN)] + section + text[text.index(END) + len(END):]
    else:
        marker = "\n## Navigation-function share"
        at = text.index(marker) if marker in text else len(text)
        text = text[:at] + "\n" + section + "\n" + text[at:]
    doc.write_text(text)
    print(f"wrote {doc} ({total:.0f} s)")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "--one":
        print(json.dumps(one(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])))
        sys.exit(0)
    sys.exit(main())
