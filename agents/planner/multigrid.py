"""Geometric multigrid for the masked 5-point Laplacian, used as a CG preconditioner.

Why a preconditioner and not a stand-alone solver: the coarse grids are taken from the fine
mask by injection (coarse point (I, J) is free when fine cell (2I, 2J) is), so a one-cell
wall can vanish and a two-cell door can close on a coarse level. The V-cycle is then a poor
solver for the modes those leaks touch, but it stays symmetric positive definite (symmetric
Gauss-Seidel smoothing, restriction = transpose of the masked bilinear prolongation), and
conjugate gradients repair the few bad modes. The equations are the correction form
``4 e_i - sum(free neighbours e) = f_i`` on free cells, e = 0 on every fixed cell.

Absolute precision only: the residual CG drives down is absolute, so the caller
(``solver.solve``) runs it in magnitude layers and checks the relative test afterwards.
"""

from __future__ import annotations

import numpy as np
from numba import njit

COARSEST = 8  # stop coarsening when a side would fall below this many points
COARSE_SWEEPS = 24  # symmetric Gauss-Seidel sweep pairs on the coarsest grid


@njit(cache=True)
def _coarse_mask(free):
    H, W = free.shape
    Hc, Wc = (H - 1) // 2 + 1, (W - 1) // 2 + 1
    fc = np.zeros((Hc, Wc), dtype=np.uint8)
    for i in range(1, Hc - 1):
        for j in range(1, Wc - 1):
            fc[i, j] = free[2 * i, 2 * j]
    return fc


@njit(cache=True)
def _gs(e, f, free, colour):
    """One Gauss-Seidel half-sweep over one colour ((i + j) % 2 == colour)."""
    H, W = e.shape
    for i in range(1, H - 1):
        start = 1 + ((i + colour + 1) & 1)
        row, up, down, fr, ff = e[i], e[i - 1], e[i + 1], free[i], f[i]
        for j in range(start, W - 1, 2):  # branch-free: free is 1.0 / 0.0
            row[j] = fr[j] * 0.25 * (ff[j] + up[j] + down[j] + row[j - 1] + row[j + 1])


@njit(cache=True)
def _residual(e, f, free, out):
    H, W = e.shape
    for i in range(1, H - 1):
        for j in range(1, W - 1):
            out[i, j] = free[i, j] * (f[i, j] - (4.0 * e[i, j] - e[i - 1, j] - e[i + 1, j]
                                                 - e[i, j - 1] - e[i, j + 1]))


@njit(cache=True)
def _restrict(r, free_c, fc):
    """fc = P^T r (full weighting times 4, the scale of the coarse 5-point operator)."""
    Hc, Wc = fc.shape
    for a in range(1, Hc - 1):
        for b in range(1, Wc - 1):
            i, j = 2 * a, 2 * b
            fc[a, b] = free_c[a, b] * (
                r[i, j] + 0.5 * (r[i - 1, j] + r[i + 1, j] + r[i, j - 1] + r[i, j + 1])
                + 0.25 * (r[i - 1, j - 1] + r[i - 1, j + 1] + r[i + 1, j - 1] + r[i + 1, j + 1]))


@njit(cache=True)
def _prolong_add(ec, free, e):
    """e += P ec on the free fine cells (bilinear; fixed coarse points carry 0)."""
    H, W = e.shape
    for i in range(1, H - 1):
        a = i >> 1
        odd_i = i & 1
        for j in range(1, W - 1):
            b = j >> 1
            if odd_i:
                if j & 1:
                    v = 0.25 * (ec[a, b] + ec[a + 1, b] + ec[a, b + 1] + ec[a + 1, b + 1])
                else:
                    v = 0.5 * (ec[a, b] + ec[a + 1, b])
            elif j & 1:
                v = 0.5 * (ec[a, b] + ec[a, b + 1])
            else:
                v = ec[a, b]
            e[i, j] += free[i, j] * v


@njit(cache=True)
def _apply(p, free, out):
    """out = A p on free cells (p is 0 on fixed cells), 0 elsewhere."""
    H, W = p.shape
    for i in range(1, H - 1):
        for j in range(1, W - 1):
            out[i, j] = free[i, j] * (4.0 * p[i, j] - p[i - 1, j] - p[i + 1, j] - p[i, j - 1]
                                      - p[i, j + 1])


@njit(cache=True)
def laplace_residual(phi, free, out):
    """out = sum of the 4 neighbours - 4 phi on free cells (Dirichlet data in phi), 0 elsewhere.

    Returns the largest |out|."""
    H, W = phi.shape
    worst = 0.0
    for i in range(H):
        for j in range(W):
            if i == 0 or j == 0 or i == H - 1 or j == W - 1 or not free[i, j]:
                out[i, j] = 0.0
            else:
                v = phi[i - 1, j] + phi[i + 1, j] + phi[i, j - 1] + phi[i, j + 1] - 4.0 * phi[i, j]
                out[i, j] = v
                if abs(v) > worst:
                    worst = abs(v)
    return worst


class Hierarchy:
    """Masks and work arrays of every level for one fine mask (the outer ring must be fixed)."""

    def __init__(self, free: np.ndarray, nu: int = 2):
        self.nu = nu
        masks = [np.ascontiguousarray(free, dtype=np.uint8)]
        while min(masks[-1].shape) >= 2 * COARSEST:
            fc = _coarse_mask(masks[-1])
            if not fc.any():
                break
            masks.append(fc)
        self.free = [m.astype(np.float64) for m in masks]  # 1.0 free, 0.0 fixed
        self.e = [np.zeros(f.shape) for f in self.free]
        self.f = [np.zeros(f.shape) for f in self.free]
        self.r = [np.zeros(f.shape) for f in self.free]

    @property
    def depth(self) -> int:
        return len(self.free)

    def vcycle(self, rhs: np.ndarray, out: np.ndarray) -> None:
        """out = M^-1 rhs: one symmetric V(nu, nu) cycle from zero (a fixed linear SPD map)."""
        L = self.depth
        self.f[0] = rhs
        self.e[0] = out
        for lev in range(L):
            self.e[lev][...] = 0.0
            fr, e, f = self.free[lev], self.e[lev], self.f[lev]
            sweeps = COARSE_SWEEPS if lev == L - 1 else self.nu
            for _ in range(sweeps):
                _gs(e, f, fr, 0)
                _gs(e, f, fr, 1)
            if lev == L - 1:
                for _ in range(sweeps):
                    _gs(e, f, fr, 1)
                    _gs(e, f, fr, 0)
                break
            r = self.r[lev]
            _residual(e, f, fr, r)
            _restrict(r, self.free[lev + 1], self.f[lev + 1])
        for lev in range(L - 2, -1, -1):
            fr, e, f = self.free[lev], self.e[lev], self.f[lev]
            _prolong_add(self.e[lev + 1], fr, e)
            for _ in range(self.nu):
                _gs(e, f, fr, 1)
                _gs(e, f, fr, 0)


@njit(cache=True)
def _dot(a, b):
    """Sum of a * b (both are 0 on fixed cells)."""
    s = 0.0
    H, W = a.shape
    for i in range(H):
        for j in range(W):
            s += a[i, j] * b[i, j]
    return s


@njit(cache=True)
def _update(x, r, p, q, alpha):
    """x += alpha p, r -= alpha q; returns max |r|."""
    H, W = x.shape
    worst = 0.0
    for i in range(H):
        for j in range(W):
            x[i, j] += alpha * p[i, j]
            v = r[i, j] - alpha * q[i, j]
            r[i, j] = v
            if abs(v) > worst:
                worst = abs(v)
    return worst


@njit(cache=True)
def _direction(p, z, beta):
    H, W = p.shape
    for i in range(H):
        for j in range(W):
            p[i, j] = z[i, j] + beta * p[i, j]


def pcg(phi: np.ndarray, free: np.ndarray, atol: float, max_iter: int,
        hierarchy: Hierarchy | None = None) -> tuple[int, float]:
    """Solve the Laplace equation on ``free`` in place, Dirichlet data = phi elsewhere.

    Stops when the true largest absolute residual is at most ``atol`` (or after max_iter
    iterations). Returns (iterations, largest residual).
    """
    h = hierarchy if hierarchy is not None else Hierarchy(free)
    fr = h.free[0]
    r = np.zeros(phi.shape)
    worst = laplace_residual(phi, fr, r)
    if worst <= atol:
        return 0, worst
    z = np.zeros(phi.shape)
    q = np.zeros(phi.shape)
    h.vcycle(r, z)
    p = z.copy()
    rz = _dot(r, z)
    it = 0
    while it < max_iter:
        it += 1
        _apply(p, fr, q)
        pq = _dot(p, q)
        if pq <= 0.0:
            break
        alpha = rz / pq
        worst = _update(phi, r, p, q, alpha)
        if worst <= atol or it == max_iter:
            worst = laplace_residual(phi, fr, r)  # the recurrence drifts; trust only this
            if worst <= atol:
                break
        h.vcycle(r, z)
        rz_new = _dot(r, z)
        if rz_new <= 0.0:
            break
        _direction(p, z, rz_new / rz)
        rz = rz_new
    return it, worst
