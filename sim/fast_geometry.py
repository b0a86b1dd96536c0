"""Exact speed-ups of the simulated world for the lock-step benchmark (sim/lockstep.py).

Two things dominate a simulated control cycle and neither changes a number:

* ``Scenario.clearance`` (the mechanics' contact test, 7 bumper points several times per
  integration step) loops over every polygon in Python. ``FastClearance`` computes the same
  signed distance (segment distance, even-odd inside test) in one compiled kernel over
  edge arrays built once; ``tests/test_rooms.py`` checks it against ``Scenario.clearance``.
* ``SonarWorld.echoes`` (the beam's geometry: ray casts, Fresnel zones, multipath) is a
  pure function of the pose, the sensor and the room, but a measurement (thesis Fig. 26)
  pings each sensor 24 times from one standing pose. ``MemoSonarWorld`` remembers the
  echo list of the last poses; every random part of a ping (level fluctuation, misses,
  timing noise, cross-talk of earlier pings) still runs in ``SonarWorld.ping`` per ping.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .scenario import Scenario
from .sonar_model import Echo, SonarWorld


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


class MemoSonarWorld(SonarWorld):
    """``SonarWorld`` that computes a standing pose's echoes once per sensor and ball place."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._memo: dict[tuple, list[Echo]] = {}

    def echoes(self, pose: tuple[float, float, float], sensor: int) -> list[Echo]:
        b = self.scenario.ball
        key = (tuple(float(v) for v in pose), int(sensor), b.x, b.y, b.radius)
        hit = self._memo.get(key)
        if hit is None:
            if len(self._memo) > 8:
                self._memo.clear()
            hit = super().echoes(pose, sensor)
            self._memo[key] = hit
        return list(hit)
