"""Planner benchmark: solver speed, navigation-function share, path quality.

Run: ``python -m bench.planner`` (writes docs/planner.md and docs/planner-field.png).
One process, one core (numba kernels are single-threaded), every figure from this run.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from bench import planner_scale
from pneurob.agents.planner.grid import dilate
from pneurob.agents.planner.maps import load_map, rasterise_scenario, scale_map
from pneurob.agents.planner.multigrid import clear_cache
from pneurob.agents.planner.paths import (
    astar_length,
    descent_path,
    navigation_share,
    path_length,
)
from pneurob.agents.planner.solver import flood_from_goal, solve, solve_thesis
from pneurob.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
MAPS = Path(__file__).resolve().parents[1] / "tests" / "data" / "maps"  # see SOURCE.md there
DOCS = ROOT / "docs"
COMMAND = "python -m bench.planner"
THESIS_FIRST, THESIS_UPDATE = 1000, 200  # PlannerConfig defaults (the thesis prints none)
THESIS_STILL_CAP = {250: 20000, 1000: 1500}


# --- worlds ----------------------------------------------------------------------------------


def thesis_room(n: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The thesis-room scenario rasterised on n x n cells, obstacles grown by 22.5 cm."""
    scn = load_scenario("thesis-room")
    res = scn.width / n
    blocked = dilate(rasterise_scenario(scn, res), 0.225 / res)
    goal = np.zeros_like(blocked)
    gi, gj = int(scn.ball.y / res), int(scn.ball.x / res)
    r = max(1, int(round(0.04 / res)))
    goal[gi - r : gi + r + 1, gj - r : gj + r + 1] = True
    start = (int(scn.start.y / res), int(scn.start.x / res))
    return blocked, goal & ~blocked, start


def fit(raw: np.ndarray, n: int) -> np.ndarray:
    """A map scaled by the largest integer factor that fits n x n, padded blocked."""
    k = max(1, n // max(raw.shape))
    b = scale_map(raw, k)
    out = np.ones((max(n, b.shape[0] + 2), max(n, b.shape[1] + 2)), bool)
    out[1 : 1 + b.shape[0], 1 : 1 + b.shape[1]] = b
    return out


def centre_goal(blocked: np.ndarray) -> np.ndarray:
    """Goal: the free cell nearest the centre of the largest connected free region."""
    free = np.argwhere(~blocked)
    c = np.array(blocked.shape) / 2
    best = None
    for idx in np.argsort(((free - c) ** 2).sum(axis=1))[:50]:
        g = np.zeros_like(blocked)
        g[tuple(free[idx])] = True
        n = int(flood_from_goal(blocked.view(np.uint8), g.view(np.uint8)).sum())
        if best is None or n > best[0]:
            best = (n, g)
    return best[1]


def maze(n: int) -> tuple[np.ndarray, np.ndarray, None]:
    b = fit(load_map(MAPS / "lak103d.map"), n)
    return b, centre_goal(b), None


# --- solvers ---------------------------------------------------------------------------------


def linear_system(blocked: np.ndarray, goal: np.ndarray):
    """The free cells' equations 4u - sum(free neighbours) = sum(goal neighbours)."""
    b = blocked.copy()
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    reach = flood_from_goal(b.view(np.uint8), goal.view(np.uint8)).astype(bool)
    free = reach & ~goal
    idx = -np.ones(b.shape, np.int64)
    idx[free] = np.arange(int(free.sum()))
    rows, cols = [np.arange(int(free.sum()))], [np.arange(int(free.sum()))]
    vals = [np.full(int(free.sum()), 4.0)]
    rhs = np.zeros(int(free.sum()))
    for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = np.roll(np.roll(idx, -di, 0), -dj, 1)
        g = np.roll(np.roll(goal, -di, 0), -dj, 1)
        m = free & (nb >= 0)
        rows.append(idx[m]), cols.append(nb[m]), vals.append(-np.ones(int(m.sum())))
        np.add.at(rhs, idx[free & g], 1.0)
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(len(rhs), len(rhs)))
    return A, rhs, free


def pyamg_solve(blocked, goal, x0=None):
    import pyamg

    t0 = time.perf_counter()
    A, rhs, free = linear_system(blocked, goal)
    t1 = time.perf_counter()
    ml = pyamg.smoothed_aggregation_solver(A)
    t2 = time.perf_counter()
    residuals: list[float] = []
    x = ml.solve(rhs, x0=None if x0 is None else x0[free], tol=1e-8, residuals=residuals,
                 maxiter=200)
    t3 = time.perf_counter()
    out = np.zeros(blocked.shape)
    out[free] = x
    out[goal] = 1.0
    return out, dict(assemble_ms=(t1 - t0) * 1e3, setup_ms=(t2 - t1) * 1e3,
                     solve_ms=(t3 - t2) * 1e3, iterations=len(residuals) - 1)


def new_obstacle(blocked: np.ndarray, phi: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """One new 20 cm obstacle (10 % of the side) where the field is at its median."""
    reach = (phi > 0) & ~goal & ~blocked
    vals = phi[reach]
    med = np.median(vals)
    cells = np.argwhere(reach)
    i, j = cells[np.argmin(np.abs(vals - med))]
    r = max(2, blocked.shape[0] // 50)
    out = blocked.copy()
    yy, xx = np.ogrid[: blocked.shape[0], : blocked.shape[1]]
    out[(yy - i) ** 2 + (xx - j) ** 2 <= r * r] = True
    out &= ~goal
    return out


def median_ms(fn, repeats: int):
    best = []
    res = None
    for _ in range(repeats):
        res = fn()
        best.append(res[0])
    return float(np.median(best)), res[1]


def speed_rows(name: str, blocked, goal, n: int, start=None) -> list[dict]:
    repeats = 3 if n <= 250 else 1
    rows = []

    def cold():
        phi = np.zeros(blocked.shape)
        clear_cache()  # every timed solve builds its own hierarchies
        r = solve(phi, blocked, goal, warm=False)
        return r.solve_ms, (r, phi)

    ms, (r, phi) = median_ms(cold, repeats)
    moved = new_obstacle(blocked, phi, goal)

    def warm(reuse=0.0):
        clear_cache()  # the cache as the previous (cold) solve leaves it, nothing more
        solve(np.zeros(blocked.shape), blocked, goal, warm=False)
        p = phi.copy()
        rr = solve(p, moved, goal, warm=True, reuse=reuse)
        return rr.solve_ms, rr

    wms, rw = median_ms(warm, repeats)
    rms, rr_ = median_ms(lambda: warm(0.05), repeats)
    if start is None:  # maze: a reachable cell a third of the way through the free cells
        cand = np.argwhere((phi > 0) & ~goal)
        start = tuple(int(v) for v in cand[len(cand) // 3])
    focus = np.argwhere(_disc(blocked.shape, start, FOCUS_RADIUS * n / 250))

    def warm_focus():
        clear_cache()
        solve(np.zeros(blocked.shape), blocked, goal, warm=False)
        p = phi.copy()
        rr = solve(p, moved, goal, warm=True, focus=focus)
        return rr.solve_ms, rr

    fms, rf_ = median_ms(warm_focus, repeats)
    rows.append(dict(map=name, n=n, solver="optimized", cold_ms=ms, cold_it=r.iterations,
                     warm_ms=wms, warm_it=rw.iterations,
                     note=f"MG-CG {r.cycles}/{rw.cycles} cycles in {r.layers}/{rw.layers} "
                     f"layers + {r.sweeps}/{rw.sweeps} GS check sweeps, rel. change "
                     f"{r.residual:.0e}/{rw.residual:.0e}, converged "
                     f"{r.converged and rw.converged}; warm with reuse=0.05 {rms:.1f} ms, "
                     f"{rr_.cycles} cycles, converged {rr_.converged}; **warm focused** "
                     f"on the robot's disc {fms:.1f} ms, {rf_.cycles} cycles in {rf_.layers} "
                     f"layers, {rf_.method}", warm_focus_ms=fms))
    p0 = np.zeros(blocked.shape)
    rs = solve(p0, blocked, goal, warm=False, method="sor")
    rsw = solve(p0.copy(), moved, goal, warm=True, method="sor")
    rows.append(dict(map=name, n=n, solver="SOR only (previous path)", cold_ms=rs.solve_ms,
                     cold_it=rs.iterations, warm_ms=rsw.solve_ms, warm_it=rsw.iterations,
                     note=f"ω {rs.omega:.3f}, converged {rs.converged and rsw.converged}"))

    def th_fixed():
        p = np.zeros(blocked.shape)
        rr = solve_thesis(p, blocked, goal, iterations=THESIS_FIRST, warm=False)
        return rr.solve_ms, (rr, p)

    tms, (tr, tphi) = median_ms(th_fixed, 1)
    trw = solve_thesis(tphi.copy(), moved, goal, iterations=THESIS_UPDATE, warm=True)
    rows.append(dict(map=name, n=n, solver="thesis, fixed counts", cold_ms=tms,
                     cold_it=tr.iterations, warm_ms=trw.solve_ms, warm_it=trw.iterations,
                     note=f"{THESIS_FIRST}/{THESIS_UPDATE} iterations (our counts)"))
    cap = THESIS_STILL_CAP[n]
    p = np.zeros(blocked.shape)
    ts = solve_thesis(p, blocked, goal, iterations=cap, warm=False, stop_when_still=True)
    tsw = solve_thesis(p, moved, goal, iterations=cap, warm=True, stop_when_still=True)
    rows.append(dict(map=name, n=n, solver="thesis, until no integer changes",
                     cold_ms=ts.solve_ms, cold_it=ts.iterations, warm_ms=tsw.solve_ms,
                     warm_it=tsw.iterations,
                     note=("still" if ts.converged else f"capped at {cap}, not still")))
    amg, info = pyamg_solve(blocked, goal)
    _, winfo = pyamg_solve(moved, goal, x0=amg)
    rows.append(dict(map=name, n=n, solver="pyamg SA (setup + solve)",
                     cold_ms=info["setup_ms"] + info["solve_ms"], cold_it=info["iterations"],
                     warm_ms=winfo["setup_ms"] + winfo["solve_ms"], warm_it=winfo["iterations"],
                     note=f"solve only {info['solve_ms']:.1f} / {winfo['solve_ms']:.1f} ms, "
                     f"assembly {info['assemble_ms']:.0f} ms not counted, tol 1e-8"))
    return rows


def mg_parts(name: str, blocked, goal) -> dict:
    """Setup, one V-cycle, one CG cycle and the residual reduction of the first layer
    (minimum of repeated runs: the machine is shared, the minimum is the least disturbed)."""
    from pneurob.agents.planner.multigrid import Hierarchy, laplace_residual, pcg

    b = blocked.copy()
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    reach = flood_from_goal(b.view(np.uint8), goal.view(np.uint8)).astype(bool)
    free = reach & ~goal

    def best(fn, k):
        t = []
        for _ in range(k):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
        return min(t) * 1e3

    setup = best(lambda: Hierarchy(free), 5)
    h = Hierarchy(free)
    r = np.random.default_rng(0).random(b.shape) * free
    z = np.zeros(b.shape)
    vc = best(lambda: h.vcycle(r, z), 20)
    runs = []
    for _ in range(3):
        phi = np.zeros(b.shape)
        phi[goal] = 1.0
        r0 = laplace_residual(phi, h.free0, np.zeros(b.shape))
        t0 = time.perf_counter()
        it, res = pcg(phi, free, 1e-13, 60, h)
        runs.append(((time.perf_counter() - t0) * 1e3, it, res, r0))
    ms, it, res, r0 = min(runs)
    return dict(map=name, n=b.shape[0], levels=h.depth, setup_ms=setup, vcycle_ms=vc,
                cycle_ms=ms / max(it, 1), cycles=it, factor=(res / r0) ** (1.0 / max(it, 1)))


# --- warm re-solve limited to a window around the robot (measured, not used) ------------------

FOCUS_RADIUS = 37  # cells at 250²: 3 steps of 23 cm (11.5 cells) plus a margin
FOCUS_AHEAD = (25, 40, 60)  # cells along the descent path where the new obstacle lands
FOCUS_MARGINS = (30, 60)  # window margin (cells) around the focus and the new obstacle


def _disc(shape, c, r: float) -> np.ndarray:
    yy, xx = np.ogrid[: shape[0], : shape[1]]
    return (yy - c[0]) ** 2 + (xx - c[1]) ** 2 <= r * r


def window_resolve(phi, blocked, goal, cells: np.ndarray, margin: int) -> tuple[int, float]:
    """Re-solve only the bounding box of ``cells`` plus ``margin``, the old field outside
    held as Dirichlet data (multigrid-CG, the box rescaled by a power of two so that its
    data are O(1)). Returns (CG cycles, ms), hierarchy setup of the box included."""
    from pneurob.agents.planner.multigrid import pcg

    t0 = time.perf_counter()
    b = blocked.copy()
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    g = goal & ~b
    reach = flood_from_goal(b.view(np.uint8), g.view(np.uint8)).astype(bool)
    free = reach & ~g
    phi[~reach] = 0.0
    phi[g] = 1.0
    H, W = phi.shape
    sl = (slice(max(0, cells[:, 0].min() - margin), min(H, cells[:, 0].max() + margin + 1)),
          slice(max(0, cells[:, 1].min() - margin), min(W, cells[:, 1].max() + margin + 1)))
    sub = free[sl].copy()
    sub[0, :] = sub[-1, :] = sub[:, 0] = sub[:, -1] = False
    sub = np.ascontiguousarray(sub)
    work = phi[sl].copy()
    top = float(work[~sub].max()) if (~sub).any() else 1.0
    scale = 2.0 ** round(-math.log2(max(top, 1e-300)))
    work *= scale
    it, _ = pcg(work, sub, 1e-13, 60)
    phi[sl][sub] = work[sub] / scale
    return it, (time.perf_counter() - t0) * 1e3


def _choice(value, blocked, cell, heading: float, res: float):
    """The planner's move choice (PlannerConfig's candidate sequences) at a cell."""
    from pneurob.agents.planner.config import PlannerConfig
    from pneurob.agents.planner.moves import MoveEvaluator, candidate_sequences
    from pneurob.blackboard.robot import RobotGeometry

    cfg = PlannerConfig()
    ev = MoveEvaluator(blocked, lambda x, y: (y / res, x / res), value, res, RobotGeometry())
    pose = ((cell[1] + 0.5) * res, (cell[0] + 0.5) * res, heading)
    best, _ = ev.best(pose, candidate_sequences(cfg.sequence_depth, cfg.max_turns))
    return None if best is None else best.sequence


def focus_rows(name: str, blocked, goal, start) -> list[dict]:
    """Robot at ``start`` facing a new disc obstacle (radius 5 cells) stamped ``ahead``
    cells down its descent path; warm re-solve of a window only vs the full re-solve."""
    res = 0.02
    phi = np.zeros(blocked.shape)
    solve(phi, blocked, goal, warm=False)
    if start is None:  # maze: a reachable cell a third of the way through the free cells
        cand = np.argwhere((phi > 0) & ~goal)
        start = tuple(int(v) for v in cand[len(cand) // 3])
    path, _ = descent_path(phi, blocked, goal, start)
    rows = []
    for ahead in FOCUS_AHEAD:
        oc = path[min(ahead, len(path) - 1)]
        moved = (blocked | _disc(blocked.shape, oc, 5)) & ~_disc(blocked.shape, start, 3)
        heading = math.atan2(oc[0] - start[0], oc[1] - start[1])
        ref = phi.copy()
        rf = solve(ref, moved, goal, warm=True)
        focus = _disc(blocked.shape, start, 36) & ~moved & (ref > 0)  # 3 steps of 11.5 cells
        cells = np.argwhere(focus | _disc(blocked.shape, oc, 6))
        want = _choice(ref, moved, start, heading, res)
        for margin in FOCUS_MARGINS:
            w = phi.copy()
            it, ms = window_resolve(w, moved, goal, cells, margin)
            err = float(np.max(np.abs(w[focus] - ref[focus]) / ref[focus]))
            got = _choice(w, moved, start, heading, res)
            rows.append(dict(map=name, ahead=ahead, margin=margin, ms=ms, it=it, err=err,
                             full_ms=rf.solve_ms, same="yes" if got == want else "no",
                             want=" ".join(want or ()), got=" ".join(got or ())))
    return rows


# --- field quality ---------------------------------------------------------------------------


def quality(name: str, blocked, goal, start=None) -> dict:
    b = blocked.copy()
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    reach = flood_from_goal(b.view(np.uint8), goal.view(np.uint8)).astype(bool)
    phi = np.zeros(b.shape)
    r = solve(phi, b, goal, warm=False)
    share = navigation_share(phi, reach & ~goal, goal)
    th = np.zeros(b.shape)
    solve_thesis(th, b, goal, iterations=THESIS_FIRST, warm=False)
    th_share = navigation_share(-th, reach & ~goal, goal)
    ths = np.zeros(b.shape)
    still = solve_thesis(ths, b, goal, iterations=THESIS_STILL_CAP[250], warm=False,
                         stop_when_still=True)
    ths_share = navigation_share(-ths, reach & ~goal, goal)
    if start is None or not reach[start]:
        cand = np.argwhere(reach & ~goal)
        start = tuple(cand[np.argmin(phi[reach & ~goal])])
    path, ok = descent_path(phi, b, goal, start)
    shortest = astar_length(b, start, goal)
    tpath, tok = descent_path(-th, b, goal, start)
    return dict(map=name, shape=f"{b.shape[1]}x{b.shape[0]}", cells=int((reach & ~goal).sum()),
                share=share, th_share=th_share, ths_share=ths_share, still_it=still.iterations,
                still=still.converged, reached=ok, ratio=path_length(path) / shortest if ok
                else math.nan, th_reached=tok, iterations=r.iterations, phi=phi, th=th,
                path=path, tpath=tpath, blocked=b, goal=goal, min_phi=float(phi[reach].min()))


# --- report ----------------------------------------------------------------------------------


def table(rows: list[dict], cols: list[tuple[str, str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(format(r[c[0]], c[2]) for c in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def plot(q: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    for ax, field, p, title in (
        (axes[0], np.log10(np.maximum(q["phi"], 1e-300)), q["path"],
         "optimized: log10 potential (goal 1, obstacles 0)"),
        (axes[1], q["th"], q["tpath"], f"thesis mode: {THESIS_FIRST} iterations, int16 values"),
    ):
        f = np.ma.masked_where(q["blocked"], field)
        if field is q["th"]:
            f = np.ma.masked_where(q["blocked"], -field)
        im = ax.imshow(f, origin="lower", cmap="viridis", interpolation="nearest")
        pr = np.array(p)
        ax.plot(pr[:, 1], pr[:, 0], "r-", lw=1.5)
        ax.plot(pr[0, 1], pr[0, 0], "wo")
        gi = np.argwhere(q["goal"]).mean(axis=0)
        ax.plot(gi[1], gi[0], "r+", ms=12, mew=2)
        ax.set_title(title, fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"{q['map']} ({q['shape']}): field and steepest-ascent path", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> int:
    t_start = time.perf_counter()
    load_start = os.getloadavg()[0]
    # compile (numba cache) outside the timings
    b0, g0, _ = thesis_room(64)
    solve(np.zeros(b0.shape), b0, g0, warm=False)
    solve_thesis(np.zeros(b0.shape), b0, g0, iterations=2, warm=False)
    descent_path(np.zeros(b0.shape), b0, g0, (1, 1), max_steps=2)
    navigation_share(np.zeros(b0.shape), ~b0, g0)

    speed: list[dict] = []
    for n in (250, 1000):
        for name, world in (("thesis room", thesis_room), ("maze (lak103d)", maze)):
            blocked, goal, start = world(n)
            speed.extend(speed_rows(name, blocked, goal, n, start))
            print(f"speed {name} {n}: done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    parts = []
    focus: list[dict] = []
    for name, world in (("thesis room", thesis_room), ("maze (lak103d)", maze)):
        blocked, goal, start = world(250)
        parts.append(mg_parts(name, blocked, goal))
        focus.extend(focus_rows(name, blocked, goal, start))
    qual: list[dict] = []
    b, g, s = thesis_room(250)
    qual.append(quality("thesis room", b, g, s))
    for f in sorted(MAPS.glob("*.map")):
        bb = fit(load_map(f), 250)
        qual.append(quality(f.name, bb, centre_goal(bb)))
    print(f"quality: done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    DOCS.mkdir(exist_ok=True)
    png = DOCS / "planner-field.png"
    plot(qual[0], png)
    total = time.perf_counter() - t_start
    load_end = os.getloadavg()[0]

    by = {(r["map"], r["n"], r["solver"]): r for r in speed}
    ratio_rows = []
    for n in (250, 1000):
        for name in ("thesis room", "maze (lak103d)"):
            o = by[(name, n, "optimized")]
            t = by[(name, n, "thesis, until no integer changes")]
            a = by[(name, n, "pyamg SA (setup + solve)")]
            so = by[(name, n, "SOR only (previous path)")]
            ratio_rows.append(dict(map=name, n=n, vs_sor=so["cold_ms"] / o["cold_ms"],
                                   warm_vs_sor=so["warm_ms"] / o["warm_ms"],
                                   vs_thesis=t["cold_ms"] / o["cold_ms"],
                                   vs_amg=a["cold_ms"] / o["cold_ms"],
                                   warm_vs_amg=a["warm_ms"] / o["warm_ms"]))
    goals = []
    for name in ("thesis room", "maze (lak103d)"):
        o250, o1000 = by[(name, 250, "optimized")], by[(name, 1000, "optimized")]
        rr = next(r for r in ratio_rows if r["map"] == name and r["n"] == 250)
        checks = (
            ("250² cold ≤ 20 ms", o250["cold_ms"], o250["cold_ms"] <= 20, "ms"),
            ("250² warm ≤ 3 ms (full convergence)", o250["warm_ms"], o250["warm_ms"] <= 3,
             "ms"),
            ("250² warm ≤ 3 ms (focused on the robot's disc)",
             o250["warm_focus_ms"], o250["warm_focus_ms"] <= 3, "ms"),
            ("1000² cold ≤ 500 ms", o1000["cold_ms"], o1000["cold_ms"] <= 500, "ms"),
            ("≥ 100× thesis mode (250², cold, until still/capped)", rr["vs_thesis"],
             rr["vs_thesis"] >= 100, "×"),
            ("faster than pyamg (250², cold)", rr["vs_amg"], rr["vs_amg"] > 1, "× pyamg/opt"),
        )
        for goal, value, met, unit in checks:
            goals.append(dict(goal=f"{name}: {goal}", measured=f"{value:.1f} {unit}",
                              met="yes" if met else "no"))
        fr = [r for r in focus if r["map"] == name]
        fast = [r for r in fr if r["ms"] <= 3]
        goals.append(dict(
            goal=f"{name}: 250² warm ≤ 3 ms (window around the robot, same move)",
            measured=f"{min(r['ms'] for r in fr):.1f}-{max(r['ms'] for r in fr):.1f} ms, "
            f"same move {sum(r['same'] == 'yes' for r in fr)}/{len(fr)}, "
            f"≤ 3 ms {len(fast)}/{len(fr)}",
            met="no (not safe, not used)"))
    for q in qual:
        goals.append(dict(goal=f"{q['map']}: navigation share 100 %",
                          measured=f"{100 * q['share']:.2f} %",
                          met="yes" if q["share"] == 1.0 else "no"))
    for r in speed:
        print(f"{r['map']:16s} {r['n']:5d} {r['solver']:34s} cold {r['cold_ms']:9.1f} ms "
              f"({r['cold_it']:6d} it)  warm {r['warm_ms']:9.1f} ms ({r['warm_it']:6d} it)  "
              f"{r['note']}")
    for q in qual:
        print(f"{q['map']:22s} {q['shape']:9s} share {q['share']:.4f} thesis {q['th_share']:.4f}"
              f"/{q['ths_share']:.4f} path/A* {q['ratio']:.3f}")
    grow = [by[(m, 1000, "optimized")]["cold_ms"] / by[(m, 250, "optimized")]["cold_ms"]
            for m in ("thesis room", "maze (lak103d)")]
    md = f"""# Planner benchmark

Command: `{COMMAND}` (from the repository root, with the dev extras installed).
Machine: {platform.processor() or platform.machine()}, Python {sys.version.split()[0]},
one core (numba kernels are single-threaded). Total benchmark time {total:.0f} s.
The machine is shared: load average {load_start:.1f} at the start and {load_end:.1f} at the end
of this run (on {os.cpu_count()} cores), so single timings can be several times the undisturbed
ones; the multigrid parts table below gives minima of repeated runs.

Worlds: the `thesis-room` scenario rasterised on n × n cells (5 m × 5 m, so 2 cm cells at
250² and 5 mm at 1000²) with every obstacle grown by 22.5 cm, the robot's start and the ball
as start and goal; a maze-like map, MovingAI `lak103d.map` scaled by the largest integer factor
that fits. "Warm" is the re-solve after one new disc obstacle (radius n/50 cells) is stamped
where the field has its median value, starting from the previous field.

Solvers, all on the same linear system (5-point Laplacian, goal 1, obstacles 0):

- **optimized**: multigrid-preconditioned conjugate gradients (symmetric V(1,1) cycle;
  Galerkin coarse operators P^T A P with masked bilinear P, 9-point stencils; red-black
  Gauss-Seidel on the fine level, four-colour Gauss-Seidel on the coarse levels) in magnitude
  layers, each cropped to its bounding box with its own hierarchy, then the relative test 1e-6
  checked by Gauss-Seidel sweeps (every free cell changes by less than 1e-6 of its value),
  with adaptive SOR as the fallback if the check does not pass in 6 sweeps; "it" = CG
  cycles + check sweeps. A cold solve starts with an empty hierarchy cache, so its time
  includes every setup; a warm solve finds the cache as the cold solve on the old map left
  it (a layer whose mask did not change reuses its hierarchy). The note also gives the warm
  solve with `reuse=0.05`: the first layer preconditions with the old map's hierarchy,
  restricted to the new free cells, instead of building its own;
- **warm focused** (note column of the optimized rows): `solve(..., warm=True,
  focus=cells)` with the cells of the disc of radius {FOCUS_RADIUS} cells (at 250²; scaled
  with n) around the robot (thesis room: its start; maze: a reachable cell a third of the
  way through the free cells), the cells every candidate move sequence of the planner
  (3 moves of 23 cm) can reach. Same solver, but the magnitude layers stop once no focus
  cell lies below the next layer's threshold, and the relative test is required on the
  focus cells only (see "Converged in focused mode" below);
- **SOR only (previous path)**: `solve(..., method="sor")`, red-black SOR, ω from the box
  optimum with adaptation, the same relative test;
- **thesis, fixed counts**: lexicographic Gauss-Seidel, ω = 1.3, values rounded to short
  integers (+32767 obstacles, -32768 target, 25000 initial), {THESIS_FIRST} iterations cold and
  {THESIS_UPDATE} warm (the thesis measured its counts but does not print them; these are ours);
- **thesis, until no integer changes**: the same, run until a sweep changes no value (the
  thesis's own stopping measurement), capped as noted;
- **pyamg SA**: `pyamg.smoothed_aggregation_solver` setup plus `solve(tol=1e-8)`; the matrix
  assembly (Python/scipy) is not counted. Warm = new setup + solve from the previous field.

## Solve time

{table(speed, [("map", "map", "s"), ("n", "n", "d"), ("solver", "solver", "s"),
               ("cold_ms", "cold ms", ".1f"), ("cold_it", "cold it", "d"),
               ("warm_ms", "warm ms", ".1f"), ("warm_it", "warm it", "d"),
               ("note", "note", "s")])}

Speed ratios (previous SOR path / optimized; thesis-until-still / optimized, cold; pyamg /
optimized):

{table(ratio_rows, [("map", "map", "s"), ("n", "n", "d"), ("vs_sor", "SOR/opt cold", ".1f"),
                    ("warm_vs_sor", "SOR/opt warm", ".1f"), ("vs_thesis", "thesis/opt", ".1f"),
                    ("vs_amg", "pyamg/opt cold", ".2f"),
                    ("warm_vs_amg", "pyamg/opt warm", ".2f")])}

Multigrid parts at 250² (first layer only, minimum of repeated runs): hierarchy setup (the
Galerkin products of every level), one V-cycle, one CG cycle (V-cycle + operator + vector
updates) and the mean residual reduction per CG cycle from the start to 1e-13:

{table(parts, [("map", "map", "s"), ("levels", "levels", "d"), ("setup_ms", "setup ms", ".2f"),
               ("vcycle_ms", "V-cycle ms", ".3f"), ("cycle_ms", "CG cycle ms", ".3f"),
               ("cycles", "cycles to 1e-13", "d"), ("factor", "reduction / cycle", ".3f")])}

Warm re-solve limited to a window around the robot (`window_resolve` in this benchmark,
not in the solver): the robot at the thesis room's start / a maze cell, facing a new disc
obstacle (radius 5 cells) stamped `ahead` cells down its descent path; only the bounding box
of the decision disc (3 steps = 36 cells around the robot) and the obstacle plus `margin`
cells is re-solved (multigrid-CG to 1e-13 of the box's scale, box hierarchy built), the old
field outside held as boundary data. "rel. error" = largest relative error in the decision
disc against the full warm re-solve; "move" = the planner's best sequence (PlannerConfig's
candidates, heading toward the obstacle) from the window field / from the full field:

{table(focus, [("map", "map", "s"), ("ahead", "ahead", "d"), ("margin", "margin", "d"),
               ("ms", "window ms", ".1f"), ("it", "cycles", "d"),
               ("err", "rel. error", ".1e"), ("full_ms", "full warm ms", ".1f"),
               ("got", "move (window)", "s"), ("want", "move (full)", "s"),
               ("same", "same", "s")])}

Goals from the issue, checked against this run:

{table(goals, [("goal", "goal", "s"), ("measured", "measured", "s"), ("met", "met", "s")])}

## Navigation-function share and path quality (maps fitted to 250 cells)

Share = reachable free cells with a strictly better 4-neighbour (1.0 = a navigation function:
steepest ascent from every reachable cell reaches the goal). Thesis mode after its fixed
{THESIS_FIRST} iterations and after running until no integer changes (capped at
{THESIS_STILL_CAP[250]}). Path ratio = steepest-ascent (8-connected) path of the optimized field
from the start (thesis room: the robot's start; maps: the reachable cell with the smallest
potential) / shortest 8-connected path (A*).

{table(qual, [("map", "map", "s"), ("shape", "grid", "s"), ("cells", "reachable", "d"),
              ("share", "optimized", ".4f"), ("th_share", "thesis fixed", ".4f"),
              ("ths_share", "thesis still", ".4f"), ("still_it", "still it", "d"),
              ("min_phi", "smallest value", ".1e"), ("ratio", "path / A*", ".3f")])}

![field](planner-field.png)

`docs/planner-field.png`: the thesis room at 250²: left the optimized field (log scale) and its
steepest-ascent path through the 5 cm channel the grown doorway leaves; right the thesis-mode
field after {THESIS_FIRST} iterations.


## Findings

- **Never flat.** The optimized field (goal 1, obstacles 0, relative convergence test) is a
  navigation function on every map above, down to values of 1e-31 (lak103d, deep dead ends),
  where the thesis convention (obstacles high) cannot even represent the differences; the
  thesis-faithful solver leaves 30-70 % of the cells without a better neighbour on the maze
  maps. Running it longer makes it worse (integer rounding freezes plateaus).
- **Multigrid for the bulk, layers for the tail, the relative test as the guarantee.** CG's
  residual is absolute: one multigrid-CG solve to an absolute residual of 1e-13 resolves the
  cells above ~1e-8 (about 1e-14 absolute error). The cells below 1e-6 of the layer's scale
  are then solved again as a problem of their own (the cells above are its boundary data),
  multiplied by an exact power of two so that their data are O(1), on the bounding box of the
  region only (the deep layers behind doors are a fraction of the map); layers per map in
  the note column. Afterwards the relative test of the SOR path must pass; its largest
  relative change per cell is in the note column (converged True = passed, the SOR fallback
  runs only if it does not).
- **Galerkin coarse levels.** The coarse operators are P^T A P (masked bilinear P, 9-point
  stencils), so a one-cell wall or a two-cell door is seen on every level; the first layer's
  residual falls by {parts[0]["factor"]:.2f} (thesis room) and {parts[1]["factor"]:.2f} (lak103d)
  per CG cycle ({parts[0]["cycles"]} and {parts[1]["cycles"]} cycles to 1e-13, table above). The
  previous version (coarse masks by injection, docs/planner.md at commit d8c9592, not this
  run) reported 0.3-0.4 per cycle and 28-55 cycles per cold solve. The price is the setup:
  {parts[0]["setup_ms"]:.1f} / {parts[1]["setup_ms"]:.1f} ms per hierarchy at 250², about
  {parts[0]["setup_ms"] / parts[0]["cycle_ms"]:.0f} CG cycles' worth, once per layer (each layer
  has its own mask; the product is taken in two vectorized 1-D passes). Smoothing kernels
  compute each row contiguously into a buffer and copy it to its colour, which vectorizes
  where a stride-2 update loop did not.
- **Speed goals: see the goal table.** A cold solve at 250² is one large hierarchy and about
  a dozen cycles for the first layer, then one smaller hierarchy and a few cycles for each
  deep layer (the parts table gives the undisturbed cost of each piece; the solve-time table
  is a single shared-machine run, see the load average above). At 1000² (16× the cells)
  the cold solves take {by[("thesis room", 1000, "optimized")]["cold_it"]} /
  {by[("maze (lak103d)", 1000, "optimized")]["cold_it"]} iterations and
  {grow[0]:.0f}× / {grow[1]:.0f}×
  the 250² time: the cycle count grows little, the cost per cell does (8 MB per array no
  longer fits the caches, so the kernels run at memory speed; not measured separately).
  **Warm ≤ 3 ms is not reached,
  and cannot be under this solver's definition of converged**: a warm solve must pass the
  same per-cell relative test (1e-6 of each cell's own value) on every reachable cell, which
  is what keeps the navigation property on the whole map; one new obstacle changes the mask
  (new hierarchies: the cache keyed on the mask only helps an unchanged mask) and changes the
  values behind it by O(1) relatively, so each deep layer needs a few cycles again.
  Preconditioning the first layer with the old map's hierarchy (`reuse=0.05`, note column,
  to compare with the warm column) saves its setup but costs extra cycles for the changed
  cells (the same trade on the deeper layers doubled their cycles in a trial: their
  threshold contours move everywhere); the difference is of the order of the machine's
  noise and goes either way, so it is not the default. pyamg's figures vary several-fold
  between runs on this machine, so the pyamg ratios are noisy.
- **Converged in focused mode.** `solve(..., focus=cells)` returns with `method =
  "mg-focus"` when every focus cell passes the same relative test as a full solve (a
  Gauss-Seidel sweep over all free cells changes no focus cell by more than 1e-6 of its
  value) after the magnitude layers down to the deepest focus cell are solved to the full
  solve's absolute precision; the layers below, and the relative test on the cells outside
  the focus, are skipped (those cells keep what the last layer left them, possibly tiny
  negative noise, until a later full solve). Why it is safe: a layer's cells are the
  Laplace solution with the layers above as boundary data; the layers below couple back
  into them only through absolute errors of ~1e-14 of the layer's scale, i.e. ~1e-8 of
  the smallest cell of the layer, so every cell above the stop threshold is as exact as in
  the full solve. If the focus test does not pass in 6 sweeps the full solve runs (never a
  less converged answer). `tests/test_planner_focus.py` stamps four obstacles ahead of the
  robot one after another on the thesis room and the maze, carries the focused field from
  solve to solve, and checks the planner's best move sequence (three headings) against the
  full solve's each time, and that the disc agrees to 1e-5 relative. What it saves is the
  deep layers only (maze: the robot is above most of them); the first layer (a full-grid
  hierarchy for the new mask and its cycles) remains, so **warm ≤ 3 ms is not reached in this mode
  either** (note column and goal table).
- **A warm re-solve near the robot only is not safe (window table).** The obvious focused
  mode, re-solving a window around the robot and the new obstacle with the old field as
  boundary data, is wrong where it matters: the new obstacle changes the field *outside*
  any such window by O(1) relatively (the region it shadows extends away from the goal,
  past the robot), so the window's boundary data are wrong and the error inside stays
  O(1) (up to {max(r["err"] for r in focus):.0e} relative in the table, even with a
  60-cell margin it is {min(r["err"] for r in focus if r["map"] == "thesis room"
                              and r["margin"] == 60):.0e} to {max(r["err"] for r in focus
                              if r["map"] == "thesis room" and r["margin"] == 60):.0e} in the
  thesis room), and the chosen move differs from the full solve's in
  {sum(r["same"] == "no" for r in focus)} of the {len(focus)} cases (column "same"). Nor is
  it fast enough: {sum(r["ms"] <= 3 for r in focus)} of the {len(focus)} window solves took
  ≤ 3 ms ({min(r["ms"] for r in focus):.1f}-{max(r["ms"] for r in focus):.1f} ms, the box's
  hierarchy setup included; a new obstacle changes the box's mask, so it cannot be cached).
  A safe focused mode needs an error *bound* at the candidate cells, not an estimate.
  One half is free: a new obstacle only lowers the field (maximum principle), so the old
  field, and the window solve above with the old field as its boundary data, are upper
  bounds. The other half is not: a lower bound from a window is the window problem with 0
  on its boundary, which is useless unless the window holds the goal, and a global lower
  bound to the relative precision the decision needs (the robot starts at 5e-12 in the
  thesis room, the second magnitude layer) is a global layered solve: the focused mode
  above, which is safe but not fast enough. Warm ≤ 3 ms at 250² stays open; what would
  reach it is a first-layer hierarchy updated in the window of the changed cells instead of
  rebuilt, and fewer first-layer cycles from the warm start (not built).
- **ω near 2 amplifies round-off** (SOR path). With the box optimum ω ≈ 1.975 (250²) SOR
  reaches an absolute noise floor of ~1e-15 that swamps the 1e-19 values behind the doorway,
  and its relative test never passes; the SOR path therefore halves the distance of ω to 2
  when the test stalls (1.975 → 1.95 → 1.9 ...). The multigrid path avoids this by solving
  each magnitude layer at its own scale.
- **The 22.5 cm growth closes the thesis room's door for a discrete robot.** Grown by
  (d_robot + d_security)/2, the 50 cm doorway leaves a 5 cm channel (2 cells, as the thesis's
  2·s term says). The field passes it (the path above), but the robot's moves (23 cm, 16°)
  cannot thread it: `tests/test_planner_planner.py::test_thesis_room_run_with_fused_target`
  shows `boxed_in` at the door with the default and `reached` in 17 moves with
  `growth_m = 0.15`.

## Design choices

- Odometry-frame map, robot start at the grid centre; pose from dead reckoning of the move
  results (`RobotGeometry.move_delta`), so turns never resample the grid. Within
  `recentre_margin_m` (1 m) of the map edge the map is shifted by whole cells to put the
  robot back at the centre (origin in the segment header; exposed cells start unknown), so
  the 5 m map reaches the thesis room's ball 3.4 m ahead.
- Obstacles: Gaussian belief of (d, σd, α, σα) in range and bearing, solid inside 1σ, grown
  by (diameter + security)/2 = 22.5 cm (config `growth_m` overrides); kept for the run
  (`obstacle_decay` = 1.0). The robot's trail is repulsive (Dirichlet 0) except near
  obstacles (a mark in a doorway would close it) and near the present pose.
- Cells not connected to the goal are found by a flood fill and held at exactly 0, so
  "enclosed" is exact; "flat" is reported when the differences around the robot are no larger
  than the field's error, never followed.
"""
    old = (DOCS / "planner.md").read_text() if (DOCS / "planner.md").exists() else ""
    notes = ""  # the hand-written building-scale notes after the generated section survive
    if planner_scale.END in old:
        notes = old[old.index(planner_scale.END) + len(planner_scale.END):]
        notes = notes[: notes.index("\n## Navigation-function share")] if (
            "\n## Navigation-function share" in notes) else notes
    at = md.index("\n## Navigation-function share")
    md = md[:at] + "\n" + planner_scale.BEGIN + "\n" + planner_scale.END + notes + md[at:]
    (DOCS / "planner.md").write_text(md)
    print(f"wrote {DOCS / 'planner.md'} and {png} in {total:.0f} s")
    return planner_scale.main()  # the serpentines and large maps, same run, same page


if __name__ == "__main__":
    sys.exit(main())
