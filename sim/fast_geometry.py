"""Exact speed-ups of the simulated world for the lock-step benchmark (system/lockstep.py).

One thing dominates the mechanics of a simulated control cycle and does not change a number:

* ``Scenario.clearance`` (the mechanics' contact test, 7 bumper points several times per
  integration step) loops over every polygon in Python. ``FastClearance`` computes the same
  signed distance (segment distance, even-odd inside test) in one compiled kernel over
  edge arrays built once; ``tests/test_rooms.py`` checks it against ``Scenario.clearance``.
(The sonar model caches a standing pose's echo geometry itself.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .scenario import Scenario


@njit(cache=True)
def _clearance(edges, poly_of_edge, n_polys, circles, px, py):  # pragma: no cover - compiled
    best = np.inf
    dmin = np.full(n_polys, np.inf)
    inside = np.zeros(n_polys, dtype=np.bool_)
    for k in range(edges.shape[0]):
        x0, y0, x1, y1 = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
        dx, dy = x1 - x0, y1 - y0
        l2 = dx * dx + dy * dy
        t = 0.0
        if l2 > 0:
            t = ((px - x0) * dx + (py - y0) * dy) / l2
            t = min(1.0, max(0.0, t))
        d = math.hypot(px - (x0 + t * dx), py - (y0 + t * dy))
        p = poly_of_edge[k]
        if d < dmin[p]:
            dmin[p] = d
        if (y0 > py) != (y1 > py) and px < (x1 - x0) * (py - y0) / (y1 - y0) + x0:
            inside[p] = not inside[p]
    for p in range(n_polys):
        v = -dmin[p] if inside[p] else dmin[p]
        if v < best:
            best = v
    for c in range(circles.shape[0]):
        v = math.hypot(px - circles[c, 0], py - circles[c, 1]) - circles[c, 2]
        if v < best:
            best = v
    return best


class FastClearance:
    """A stand-in for a Scenario where the mechanics use it: ``clearance`` compiled, every
    other attribute (the ball above all, which the continuous mode moves) read through to
    the scenario itself."""

    def __init__(self, scenario: Scenario) -> None:
        self._scenario = scenario
        edges, owner = [], []
        polys = scenario.solid_polygons()
        for p, (points, _height) in enumerate(polys):
            for i, (x0, y0) in enumerate(points):
                x1, y1 = points[(i + 1) % len(points)]
                edges.append((x0, y0, x1, y1))
                owner.append(p)
        self._edges = np.asarray(edges, dtype=np.float64).reshape(-1, 4)
        self._owner = np.asarray(owner, dtype=np.int64)
        self._n = len(polys)
        self._circles = np.asarray([(c.x, c.y, c.radius) for c in scenario.circles],
                                   dtype=np.float64).reshape(-1, 3)

    def clearance(self, x: float, y: float) -> float:
        return float(_clearance(self._edges, self._owner, self._n, self._circles,
                                float(x), float(y)))

    def __getattr__(self, name: str):
        return getattr(self._scenario, name)
