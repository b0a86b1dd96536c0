"""Harmonic potential field: red-black SOR for Laplace's equation (thesis ch. 6).

Convention of the optimized solver: the goal is held at 1, obstacles, borders and cells
that cannot reach the goal at 0. Far from the goal the field decays geometrically toward 0,
where float64 keeps its *relative* precision (down to 1e-308), instead of creeping toward the
obstacle level 1.0 where it rounds to exactly 1.0 (the thesis convention, ch. 6; docs/planner.md).
The convergence test is relative too: a sweep is converged when no free cell changed by
more than ``tol`` times its own value, so the tiny values far down a corridor are resolved
as well as the large ones near the goal.

The thesis-faithful mode reproduces ch. 6 "The Gauss-Seidel method": lexicographic
Gauss-Seidel with ω = 1.3, values rounded to short integers, obstacles +32767, target
-32768, free cells initialised to 25000, a fixed number of iterations.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from .multigrid import pcg

GOAL_VALUE = 1.0
LOW_VALUE = 0.0
THESIS_OBSTACLE = 32767.0
THESIS_TARGET = -32768.0
THESIS_FREE_INIT = 25000.0


class SolverError(ValueError):
    """Arrays the solver cannot work on (shape, dtype, missing goal); the message says which."""


@dataclass(frozen=True)
class SolveResult:
    iterations: int
    residual: float  # largest relative change of the last tested sweep (thesis: absolute)
    converged: bool
    solve_ms: float
    reachable: int  # free cells connected to the goal
    omega: float = 0.0  # the relaxation factor in use at the end
    method: str = "sor"  # "mg": multigrid-CG layers + relative check; "sor": SOR only
    cycles: int = 0  # multigrid-preconditioned CG iterations (all layers)
    layers: int = 0  # magnitude layers solved by multigrid-CG
    sweeps: int = 0  # fine-grid SOR/Gauss-Seidel sweeps (the relative check and polish)


def optimal_omega(rows: int, cols: int) -> float:
    """Optimal SOR factor of the Dirichlet box (Young): 2 / (1 + sqrt(1 - mu^2)).

    mu is the Jacobi spectral radius (cos(pi/(rows-1)) + cos(pi/(cols-1))) / 2; for a square
    n x n grid this is about 2 / (1 + sin(pi/n)). Obstacles only shrink mu, and a slightly too
    large omega costs far less than a too small one, so the box value is a safe choice.
    """
    if rows < 3 or cols < 3:
        raise SolverError(f"grid must be at least 3 x 3, got {rows} x {cols}")
    mu = 0.5 * (math.cos(math.pi / (rows - 1)) + math.cos(math.pi / (cols - 1)))
    return 2.0 / (1.0 + math.sqrt(max(0.0, 1.0 - mu * mu)))


@njit(cache=True)
def flood_from_goal(blocked: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Cells 4-connected to a goal cell through unblocked cells (1), others 0."""
    H, W = blocked.shape
    reach = np.zeros((H, W), dtype=np.uint8)
    stack = np.empty(H * W, dtype=np.int64)
    top = 0
    for i in range(H):
        for j in range(W):
            if goal[i, j] and not blocked[i, j]:
                reach[i, j] = 1
                stack[top] = i * W + j
                top += 1
    while top > 0:
        top -= 1
        k = stack[top]
        i = k // W
        j = k - i * W
        for d in range(4):
            ni = i + (1 if d == 0 else (-1 if d == 1 else 0))
            nj = j + (1 if d == 2 else (-1 if d == 3 else 0))
            if 0 <= ni < H and 0 <= nj < W and reach[ni, nj] == 0 and not blocked[ni, nj]:
                reach[ni, nj] = 1
                stack[top] = ni * W + nj
                top += 1
    return reach


@njit(cache=True)
def _half_sweep(phi, free, colour, keep, quarter):
    H, W = phi.shape
    for i in range(1, H - 1):
        start = 1 + ((i + colour + 1) & 1)
        row, up, down, fr = phi[i], phi[i - 1], phi[i + 1], free[i]
        for j in range(start, W - 1, 2):
            if fr[j]:
                row[j] = keep * row[j] + quarter * (up[j] + down[j] + row[j - 1] + row[j + 1])


@njit(cache=True)
def _half_sweep_check(phi, free, colour, keep, quarter, worst):
    H, W = phi.shape
    for i in range(1, H - 1):
        start = 1 + ((i + colour + 1) & 1)
        row, up, down, fr = phi[i], phi[i - 1], phi[i + 1], free[i]
        for j in range(start, W - 1, 2):
            if fr[j]:
                old = row[j]
                new = keep * old + quarter * (up[j] + down[j] + row[j - 1] + row[j + 1])
                row[j] = new
                d = abs(new - old)
                if d > worst * abs(new):
                    worst = d / abs(new) if new != 0.0 else np.inf
    return worst


@njit(cache=True)
def _sor_sweeps(phi, free, omega, tol, max_iter, check_every):
    """Red-black SOR over the free cells; the outer ring must not be free."""
    quarter = 0.25 * omega
    keep = 1.0 - omega
    it = 0
    worst = np.inf
    while it < max_iter:
        it += 1
        if (it % check_every) == 0 or it == max_iter:
            worst = _half_sweep_check(phi, free, 0, keep, quarter, 0.0)
            worst = _half_sweep_check(phi, free, 1, keep, quarter, worst)
            if worst <= tol:
                return it, worst, True
        else:
            _half_sweep(phi, free, 0, keep, quarter)
            _half_sweep(phi, free, 1, keep, quarter)
    return it, worst, False


@njit(cache=True)
def _thesis_sweeps(phi, free, omega, iterations, stop_when_still):
    """Lexicographic Gauss-Seidel SOR on short-integer values (thesis ch. 6)."""
    H, W = phi.shape
    it = 0
    change = 0.0
    while it < iterations:
        it += 1
        change = 0.0
        for i in range(1, H - 1):
            for j in range(1, W - 1):
                if free[i, j]:
                    old = phi[i, j]
                    avg = 0.25 * (phi[i - 1, j] + phi[i + 1, j] + phi[i, j - 1] + phi[i, j + 1])
                    new = np.floor(old + omega * (avg - old) + 0.5)
                    if new > 32767.0:
                        new = 32767.0
                    elif new < -32768.0:
                        new = -32768.0
                    phi[i, j] = new
                    d = abs(new - old)
                    if d > change:
                        change = d
        if stop_when_still and change == 0.0:
            break
    return it, change


def _check(phi: np.ndarray, blocked: np.ndarray, goal: np.ndarray) -> None:
    if phi.ndim != 2 or phi.dtype != np.float64 or not phi.flags.c_contiguous:
        raise SolverError("potential must be a C-contiguous 2-D float64 array")
    if blocked.shape != phi.shape or goal.shape != phi.shape:
        raise SolverError(
            f"shapes differ: potential {phi.shape}, blocked {blocked.shape}, goal {goal.shape}"
        )
    if phi.shape[0] < 3 or phi.shape[1] < 3:
        raise SolverError(f"grid must be at least 3 x 3, got {phi.shape}")


def _ring_blocked(blocked: np.ndarray) -> np.ndarray:
    """The outer ring is always held fixed (a bounded map, thesis: borders blocked)."""
    b = blocked.astype(bool, copy=True)
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    return b


def solve(
    phi: np.ndarray,
    blocked: np.ndarray,
    goal: np.ndarray,
    *,
    omega: float | None = None,
    tol: float = 1e-6,
    max_iter: int = 20000,
    check_every: int = 4,
    warm: bool = True,
    adapt: bool | None = None,
    method: str = "mg",
    reuse: float = 0.0,
    focus: np.ndarray | None = None,
) -> SolveResult:
    """Solve in place: goal 1, blocked and goal-disconnected cells 0, free cells harmonic.

    ``omega`` None starts from the box optimum and adapts (``adapt``); pass the ω of the
    last result with ``adapt=True`` to continue from it. ``warm`` keeps the previous values
    of free cells as the start (re-solve after a map change); otherwise they start from 0.
    Cells that cannot reach the goal are set to exactly 0 and left out of the iteration,
    so "enclosed" is an exact test, not a slow decay.

    ``method="mg"`` (default) gets the field from multigrid-preconditioned CG in magnitude
    layers (``_mg_layers``) and then requires the same relative test as the SOR path: Gauss-
    Seidel sweeps until no free cell changes by more than ``tol`` of its value, falling back
    to adaptive SOR when a few sweeps do not pass. ``method="sor"`` is SOR alone.
    ``reuse`` > 0 lets the first layer precondition with a cached multigrid hierarchy whose
    mask differs from this one in at most that fraction of the cells (the previous map,
    before one new obstacle) instead of building its own: one setup saved for about two
    extra cycles at 250² (docs/planner.md), so it is off by default.

    ``focus`` (an (k, 2) array of cells, mg only): converge only what a decision reading
    these cells needs. The magnitude layers stop after the first layer whose next threshold
    lies below every focus cell (those cells and every cell above them are then as exact as
    in a full solve: a layer's cells do not depend on the layers below it, beyond ~1e-8
    relative), and the relative test is required on the focus cells only; the cells below
    are left as the last layer left them (possibly tiny negative noise) for a later full
    solve. If the focus test does not pass, the full solve runs.
    """
    _check(phi, blocked, goal)
    t0 = time.perf_counter()
    b = _ring_blocked(blocked)
    g = goal.astype(bool) & ~b
    if not g.any():
        raise SolverError("no goal cell outside the blocked cells")
    reach = flood_from_goal(b.view(np.uint8), g.view(np.uint8)).astype(bool)
    free = reach & ~g
    if not warm:
        phi[free] = LOW_VALUE
    phi[~reach] = LOW_VALUE
    phi[g] = GOAL_VALUE
    np.clip(phi, LOW_VALUE, GOAL_VALUE, out=phi)
    w = optimal_omega(*phi.shape) if omega is None else float(omega)
    if not 0.0 < w < 2.0:
        raise SolverError(f"omega must be in (0, 2), got {w}")
    if method not in ("mg", "sor"):
        raise SolverError(f"method must be 'mg' or 'sor', got {method!r}")
    adapt = (omega is None) if adapt is None else adapt
    if method == "mg" and free.any():
        fmask = None if focus is None else _focus_mask(focus, phi.shape)
        return _solve_mg(phi, free, w, float(tol), int(max_iter), adapt, t0, float(reuse),
                         fmask)
    it, res, ok, w = _adaptive_sor(phi, free.view(np.uint8), w, float(tol), int(max_iter),
                                   max(1, int(check_every)), adapt=adapt)
    ms = (time.perf_counter() - t0) * 1e3
    return SolveResult(int(it), float(res), bool(ok), ms, int(free.sum()), w, "sor",
                       sweeps=int(it))


# Magnitude layers: multigrid-CG drives the absolute residual to MG_ATOL (relative to the
# layer's scale), which leaves an absolute error of about 1e-14 of that scale; cells above
# LAYER_STEP of the scale are then known to about 1e-8 relative and become Dirichlet data
# for the next layer, which solves only the cells below, rescaled by an exact power of two.
MG_ATOL = 1e-13
LAYER_STEP = 1e-6
MG_MAX_CYCLES = 60
MAX_LAYERS = 60
CHECK_SWEEPS = 6  # Gauss-Seidel sweeps allowed for the relative check before falling back


def _focus_mask(focus: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    cells = np.asarray(focus)
    if cells.ndim != 2 or cells.shape[1] != 2 or not np.issubdtype(cells.dtype, np.integer):
        raise SolverError(f"focus must be a (k, 2) integer array of cells, got {cells.shape}")
    inside = ((cells[:, 0] >= 0) & (cells[:, 0] < shape[0]) & (cells[:, 1] >= 0)
              & (cells[:, 1] < shape[1]))
    m = np.zeros(shape, dtype=bool)
    m[cells[inside, 0], cells[inside, 1]] = True
    return m


def _mg_layers(phi: np.ndarray, free: np.ndarray, reuse: float = 0.0,
               focus: np.ndarray | None = None) -> tuple[int, int]:
    """Solve in place by multigrid-CG, layer by layer down the magnitudes (see above).

    Why layers: CG's residual is absolute, so one solve resolves values above ~1e-8 only;
    the values far behind doors (down to 1e-31 on the maze) are the Laplace solution of the
    region below the threshold with the cells above it as boundary data, a problem of its
    own that is well scaled once multiplied by the inverse threshold.
    """
    cycles = layers = 0
    region = free
    scale = 1.0
    while region.any() and layers < MAX_LAYERS:
        sl = _bbox(region)  # a deep layer is often a small corner of the map: crop to it
        sub = np.ascontiguousarray(region[sl])
        work = phi[sl] * scale  # a copy; exact (power of two)
        # only the first layer reuses: its mask is the reachable set, which one obstacle
        # changes locally; the deeper layers' threshold contours move everywhere (measured:
        # reuse there doubled their cycles)
        it, _ = pcg(work, sub, MG_ATOL, MG_MAX_CYCLES,
                    reuse=reuse if layers == 0 else 0.0)
        view = phi[sl]
        view[sub] = work[sub] / scale
        cycles += it
        layers += 1
        threshold = LAYER_STEP / scale
        region = free & (phi < threshold)
        if focus is not None and not (region & focus).any():
            break  # every focus cell is above the next layer: resolved
        scale = 2.0 ** round(-math.log2(threshold))  # exact: no rounding of the data
    return cycles, layers


def _bbox(region: np.ndarray) -> tuple[slice, slice]:
    """The region's bounding box plus the one-cell ring of fixed cells around it."""
    rows = np.flatnonzero(region.any(axis=1))
    cols = np.flatnonzero(region.any(axis=0))
    return (slice(max(0, rows[0] - 1), rows[-1] + 2), slice(max(0, cols[0] - 1), cols[-1] + 2))


def _solve_mg(phi, free, omega, tol, max_iter, adapt, t0, reuse=0.0,
              focus=None) -> SolveResult:
    f8 = free.view(np.uint8)
    if focus is not None:
        focus = focus & free
        cycles, layers = _mg_layers(phi, free, reuse, focus)
        it, res, ok = _gs_focus_check(phi, f8, focus.view(np.uint8), tol, CHECK_SWEEPS)
        if ok:
            ms = (time.perf_counter() - t0) * 1e3
            return SolveResult(int(cycles + it), float(res), True, ms, int(free.sum()), omega,
                               "mg-focus", int(cycles), int(layers), int(it))
        c0, l0, s0 = cycles, layers, it  # not passed: the full solve, from here
        result = _solve_mg(phi, free, omega, tol, max_iter, adapt, t0, reuse)
        return SolveResult(result.iterations + c0 + s0, result.residual, result.converged,
                           result.solve_ms, result.reachable, result.omega, result.method,
                           result.cycles + c0, result.layers + l0, result.sweeps + s0)
    cycles, layers = _mg_layers(phi, free, reuse)
    it, res, ok = _sor_sweeps(phi, f8, 1.0, tol, CHECK_SWEEPS, 1)
    sweeps = it
    if not ok:  # robustness first: the SOR path finishes what the layers left
        it, res, ok, omega = _adaptive_sor(phi, f8, omega, tol, max(1, max_iter - sweeps), 4,
                                           adapt=adapt)
        sweeps += it
    ms = (time.perf_counter() - t0) * 1e3
    return SolveResult(int(cycles + sweeps), float(res), bool(ok), ms, int(free.sum()), omega,
                       "mg", int(cycles), int(layers), int(sweeps))


@njit(cache=True)
def _gs_focus_check(phi, free, focus, tol, max_sweeps):
    """Gauss-Seidel sweeps (red-black, ω = 1) over all free cells until no focus cell
    changes by more than tol of its value: the relative test of ``solve`` on the focus."""
    H, W = phi.shape
    worst = np.inf
    for it in range(1, max_sweeps + 1):
        worst = 0.0
        for colour in range(2):
            for i in range(1, H - 1):
                start = 1 + ((i + colour + 1) & 1)
                row, up, down, fr, fo = phi[i], phi[i - 1], phi[i + 1], free[i], focus[i]
                for j in range(start, W - 1, 2):
                    if fr[j]:
                        old = row[j]
                        new = 0.25 * (up[j] + down[j] + row[j - 1] + row[j + 1])
                        row[j] = new
                        if fo[j]:
                            d = abs(new - old)
                            if new <= 0.0:
                                worst = np.inf
                            elif d > worst * new:
                                worst = d / new
        if worst <= tol:
            return it, worst, True
    return max_sweeps, worst, False


_CHUNK = 128


def _adaptive_sor(phi, free, omega, tol, max_iter, check_every, adapt):
    """SOR in chunks; when the relative change stops falling, move omega away from 2.

    Why: near ω = 2 the SOR iteration is strongly non-normal and amplifies round-off; the
    noise floor (about 1e-15 absolute, injected where the field is near 1) then swamps the tiny
    values far behind a door, and the relative test never passes. The box's optimal ω is the
    right start for open rooms; a domain split by grown obstacles has a smaller optimum.
    """
    done = 0
    prev = np.inf
    stalls = 0
    res = np.inf
    while done < max_iter:
        n = min(_CHUNK, max_iter - done)
        it, res, ok = _sor_sweeps(phi, free, omega, tol, n, check_every)
        done += it
        if ok:
            return done, res, True, omega
        if adapt and np.isfinite(prev) and res > 0.5 * prev:
            stalls += 1
            if stalls >= 2 and omega > 1.5:
                omega = 2.0 - 2.0 * (2.0 - omega)  # double the distance to 2
                stalls = 0
        else:
            stalls = 0
        prev = min(prev, res) if np.isfinite(res) else prev
    return done, res, False, omega


def solve_thesis(
    phi: np.ndarray,
    blocked: np.ndarray,
    goal: np.ndarray,
    *,
    iterations: int,
    omega: float = 1.3,
    warm: bool = True,
    stop_when_still: bool = False,
) -> SolveResult:
    """The thesis's solver: high is bad (obstacles +32767, target -32768, free init 25000).

    No reachability test (the thesis had none): every unblocked cell is iterated.
    ``stop_when_still`` ends early once a sweep changes no integer value (the thesis's
    "change became low enough" measurement that fixed its iteration counts).
    """
    _check(phi, blocked, goal)
    t0 = time.perf_counter()
    b = _ring_blocked(blocked)
    g = goal.astype(bool) & ~b
    if not g.any():
        raise SolverError("no goal cell outside the blocked cells")
    free = ~b & ~g
    if not warm:
        phi[free] = THESIS_FREE_INIT
    phi[b] = THESIS_OBSTACLE
    phi[g] = THESIS_TARGET
    it, change = _thesis_sweeps(phi, free.view(np.uint8), float(omega), int(iterations),
                                bool(stop_when_still))
    ms = (time.perf_counter() - t0) * 1e3
    return SolveResult(int(it), float(change), change == 0.0, ms, int(free.sum()))
