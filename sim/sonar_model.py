"""Simulated Polaroid 6500 sonar: echo times from the scenario (thesis ch. 4, appendix B).

Model, per ping of one sensor:

* the transducer is a 38.4 mm piston at 49.4 kHz (ka about 17.4): one-way intensity
  pattern (2 J1(x)/x)^2 with x = ka sin(phi), pulse-echo pattern its square, first null
  near 12.7 deg. Side lobes are suppressed (the module's variable-bandwidth amplifier
  "minimises side-lobe detection", appendix B) unless ``side_lobes`` is set;
* echoes are specular: a plane returns only from the foot of the perpendicular from the
  sensor, so a wall seen beyond about the beam half-angle returns nothing directly; a ray
  of the beam that glances off a plane may come back from a second surface hit near
  normal incidence (a later multipath echo); cylinders and the ball return along the line
  to their centre, and the ball also returns via the floor (Fig. 22);
* returned intensity K * D(phi) * exp(-2 alpha R) / ((2R)^2 (1 + 2R/rho1)(1 + 2R/rho2))
  (the thesis's K_r I0 e^-2aR / 16 pi^2 R^4 for a sphere, with the curvature radii rho of
  the reflector), plus the module's time-varying gain, against one threshold that is set
  so the ball on axis sits exactly at the threshold at ``ball_limit_m`` (ch. 4: the ball is
  not detected beyond about 4.5 m);
* 2.38 ms blanking (a strong echo inside it reads as the minimum range), the ~0.1 ms
  module delay (Fig. 29), Gaussian timing noise, per-ping level fluctuation, occasional
  missed direct echoes (the next echo is measured instead: Fig. 30's over-estimates),
  echoes of the previous pings of either sensor still in the air (cross-talk when fired
  too close together), and the speed of sound from the room's true temperature.

Obstacles lower than the sensor are invisible (``Scenario.segments(min_height=...)``).
Deterministic for a given seed (numpy Generator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from pneurob.blackboard.robot import RobotGeometry, wrap_angle

from .scenario import Scenario, raycast

_J1_NODES = np.linspace(-np.pi, np.pi, 64, endpoint=False)


def bessel_j1(x: np.ndarray | float) -> np.ndarray:
    """J1 from its integral form (1/2pi) int cos(t - x sin t) dt over one period.

    The trapezoid rule on a full period converges exponentially; 64 nodes give ~1e-15
    for |x| < 20, which covers ka = 17.4. Avoids scipy at run time.
    """
    x = np.asarray(x, dtype=float)
    return np.cos(_J1_NODES - x[..., None] * np.sin(_J1_NODES)).mean(axis=-1)


class SonarSimParams(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    frequency_hz: float = 49_400.0  # 16 pulses at 49.4 kHz (appendix B)
    piston_diameter_m: float = 0.0384  # transducer 3.8 cm (appendix B; issue: 38.4 mm)
    blanking_s: float = 2.38e-3  # internal blanking (appendix B)
    blanking_ring_db: float = 25.0  # an echo this far above threshold inside blanking rings on
    module_delay_s: float = 1.0e-4  # systematic delay of the ranging module (Fig. 29)
    timing_noise_s: float = 2.5e-5  # sigma of the echo time (~4 mm)
    absorption_np_m: float = 0.18  # alpha of e^(-2 alpha R) at 50 kHz (~1.6 dB/m two-way)
    k_plane: float = 0.9  # reflection coefficients K_r (ch. 4 "Influencing factors")
    k_ball: float = 0.5  # the ball's surface is "more diffuse" (ch. 4)
    k_cylinder: float = 0.8
    k_ground: float = 0.5  # floor bounce of the ball echo (Fig. 22)
    gain_cap_m: float = 3.0  # range beyond which the time-varying gain stops rising
    ball_limit_m: float = 4.9  # on-axis ball at threshold: series lose it near 4.5 m (ch. 4)
    fluctuation_db: float = 1.5  # sigma of the per-echo level fluctuation
    miss_probability: float = 0.03  # chance the first detectable echo is missed
    miss_offaxis: float = 0.3  # extra miss chance at the first null, growing as (phi/null)^2
    miss_whole_packet: float = 0.5  # a miss also loses echoes overlapping it (floor bounce)
    pulse_s: float = 16 / 49_400.0  # 16 transmit cycles: echoes closer than this overlap
    rays: int = 9  # rays across the main lobe for multipath
    multipath_max_incidence_deg: float = 8.0  # second surface must be hit this near normal
    side_lobes: bool = False
    history_s: float = 0.2  # how long echoes of earlier pings are tracked (cross-talk)
    gamma: float = 1.4
    gas_constant: float = 287.0


@dataclass(frozen=True)
class Echo:
    tau: float  # out-and-back time after the ping, s
    level: float  # returned intensity, linear, before gain
    kind: str
    offaxis: float = 0.0  # rad


class SonarWorld:
    """Echo-time oracle for the two sensors of a robot in a scenario."""

    def __init__(
        self,
        scenario: Scenario,
        geometry: RobotGeometry | None = None,
        params: SonarSimParams | None = None,
        seed: int = 0,
    ) -> None:
        self.scenario = scenario
        self.geometry = geometry or RobotGeometry()
        self.params = params or SonarSimParams()
        self.rng = np.random.default_rng(seed)
        self.height = self.geometry.sonar_height_m
        self.segments = scenario.segments(min_height=self.height)
        self.circles = scenario.circle_array(min_height=self.height)
        p = self.params
        self.c = math.sqrt(p.gamma * p.gas_constant * scenario.temperature_k)
        self.ka = math.pi * p.frequency_hz * p.piston_diameter_m / self.c
        self.null_rad = math.asin(3.8317059702 / self.ka)
        self._history: list[tuple[float, list[Echo]]] = []
        self.threshold_db = self._threshold_db()

    # --- beam and levels ---------------------------------------------------------------------

    def one_way(self, phi: np.ndarray | float) -> np.ndarray:
        """One-way intensity pattern (2 J1(x)/x)^2, zero beyond the first null without lobes."""
        phi = np.asarray(phi, dtype=float)
        x = self.ka * np.sin(np.abs(phi))
        with np.errstate(invalid="ignore", divide="ignore"):
            b = np.where(x < 1e-9, 1.0, 2 * bessel_j1(x) / np.where(x < 1e-9, 1.0, x))
        pattern = b * b
        if not self.params.side_lobes:
            pattern = np.where(np.abs(phi) < self.null_rad, pattern, 0.0)
        return np.where(np.abs(phi) < math.pi / 2, pattern, 0.0)

    def directivity(self, phi: np.ndarray | float) -> np.ndarray:
        """Pulse-echo directivity: the square of the one-way pattern."""
        return self.one_way(phi) ** 2

    def _spread(self, r: float, rho1: float, rho2: float) -> float:
        a = self.params.absorption_np_m
        return math.exp(-2 * a * r) / ((2 * r) ** 2 * (1 + 2 * r / rho1) * (1 + 2 * r / rho2))

    def gain_db(self, tau: float) -> float:
        """Time-varying gain: intensity gain rising as t^2 until ``gain_cap_m``, 0 dB after."""
        cap = 2 * self.params.gain_cap_m / self.c
        return 20 * math.log10(min(max(tau, 1e-4), cap) / cap)

    def _threshold_db(self) -> float:
        p = self.params
        r = p.ball_limit_m
        R = self.scenario.ball.radius
        level = p.k_ball * self._spread(r, R, R)
        return 10 * math.log10(level) + self.gain_db(2 * r / self.c)

    def _ball_radius_at_height(self) -> float:
        R, h = self.scenario.ball.radius, self.height
        return math.sqrt(max(R * R - (h - R) ** 2, 0.0))

    # --- geometry ------------------------------------------------------------------------------

    def sensor_pose(
        self, pose: tuple[float, float, float], sensor: int
    ) -> tuple[float, float, float]:
        """World position and heading of sensor 0 (left) or 1 (right)."""
        x, y, th = pose
        lateral = self.geometry.sonar_baseline_m / 2 * (1 if sensor == 0 else -1)
        fwd = self.geometry.sonar_offset_m
        return (x + fwd * math.cos(th) - lateral * math.sin(th),
                y + fwd * math.sin(th) + lateral * math.cos(th), th)

    def _occluders(self, with_ball: bool) -> np.ndarray:
        circles = self.circles
        rb = self._ball_radius_at_height()
        if with_ball and rb > 0:
            b = self.scenario.ball
            circles = np.vstack([circles, [[b.x, b.y, rb, 2 * b.radius]]])
        return circles

    def _clear(self, sx: float, sy: float, ang: float, dist: float, with_ball: bool) -> bool:
        t, _ = raycast(self.segments, self._occluders(with_ball), sx, sy, ang)
        return t >= dist - 1e-3

    def _fresnel_clear(self, sx, sy, fx, fy, ex, ey, r) -> float:
        """Unobstructed fraction of the first Fresnel zone around a plane's specular point.

        A small body (the ball) in front of a wall shadows only part of the zone that
        returns the wall's echo, so it weakens the echo rather than removing it.
        """
        zone = math.sqrt(self.c / self.params.frequency_hz * r)
        length = math.hypot(ex, ey)
        ux, uy = ex / length, ey / length
        clear = 0
        offsets = (-1.0, -0.5, 0.0, 0.5, 1.0)
        for k in offsets:
            px, py = fx + k * zone * ux, fy + k * zone * uy
            dist = math.hypot(px - sx, py - sy)
            if self._clear(sx, sy, math.atan2(py - sy, px - sx), dist, with_ball=True):
                clear += 1
        return clear / len(offsets)

    def echoes(self, pose: tuple[float, float, float], sensor: int) -> list[Echo]:
        """Every echo one ping of ``sensor`` produces, unsorted, without detection."""
        p = self.params
        sx, sy, th = self.sensor_pose(pose, sensor)
        h = self.height
        out: list[Echo] = []

        # the ball: direct, mixed (direct one way, floor the other) and floor-floor paths
        ball = self.scenario.ball
        R = ball.radius
        rb = self._ball_radius_at_height()
        dx, dy = ball.x - sx, ball.y - sy
        rho = math.hypot(dx, dy)
        if rb > 0 and rho > rb:
            az = math.atan2(dy, dx)
            cos_az = math.cos(az - th)
            if self._clear(sx, sy, az, rho - rb, with_ball=False):
                d3 = math.hypot(rho, R - h)
                dg = math.hypot(rho, R + h)
                r, rg = d3 - R, dg - R
                phi = math.acos(np.clip(cos_az * rho / d3, -1, 1))
                phig = math.acos(np.clip(cos_az * rho / dg, -1, 1))
                bd, bg = float(self.one_way(phi)), float(self.one_way(phig))
                out.append(Echo(2 * r / self.c, p.k_ball * bd * bd * self._spread(r, R, R),
                                "ball", phi))
                rm = (r + rg) / 2
                out.append(Echo((r + rg) / self.c,
                                p.k_ball * p.k_ground * bd * bg * self._spread(rm, R, R),
                                "ball-floor", phi))
                out.append(Echo(2 * rg / self.c,
                                p.k_ball * p.k_ground**2 * bg * bg * self._spread(rg, R, R),
                                "ball-floor2", phig))

        # planes: specular return from the foot of the perpendicular
        for x0, y0, x1, y1, _ in self.segments:
            ex, ey = x1 - x0, y1 - y0
            u = ((sx - x0) * ex + (sy - y0) * ey) / (ex * ex + ey * ey)
            if not 0 <= u <= 1:
                continue
            fx, fy = x0 + u * ex, y0 + u * ey
            r = math.hypot(fx - sx, fy - sy)
            if r < 1e-6:
                continue
            ang = math.atan2(fy - sy, fx - sx)
            phi = wrap_angle(ang - th)
            d = float(self.directivity(phi))
            if d <= 0:
                continue
            clear = self._fresnel_clear(sx, sy, fx, fy, ex, ey, r)
            if clear <= 0:
                continue
            level = p.k_plane * d * clear * self._spread(r, math.inf, math.inf)
            out.append(Echo(2 * r / self.c, level, "plane", phi))

        # cylinders: return along the line to the axis
        for cx, cy, a, _ in self.circles:
            rho = math.hypot(cx - sx, cy - sy)
            if rho <= a:
                continue
            ang = math.atan2(cy - sy, cx - sx)
            phi = wrap_angle(ang - th)
            d = float(self.directivity(phi))
            if d <= 0 or not self._clear(sx, sy, ang, rho - a, with_ball=True):
                continue
            out.append(Echo(2 * (rho - a) / self.c,
                            p.k_cylinder * d * self._spread(rho - a, a, math.inf), "cylinder", phi))

        out.extend(self._multipath(sx, sy, th))
        return [e for e in out if e.level > 0]

    def _multipath(self, sx: float, sy: float, th: float) -> list[Echo]:
        """Rays glancing off a plane and returning from a surface hit near normal incidence.

        Only a plane reflects a ray coherently; a ray that first meets a cylinder or the
        ball is scattered (its direct echo is modelled above). The second surface sends
        the ray back along its path: a plane with plane spreading, a curved body with its
        curvature in the spreading law.
        """
        p = self.params
        out = []
        circles = self._occluders(with_ball=True)
        no_circles = circles[:0]
        max_inc = math.radians(p.multipath_max_incidence_deg)
        half = self.null_rad * 0.95
        for phi in np.linspace(-half, half, p.rays):
            ang = th + phi
            t1, inc1 = raycast(self.segments, no_circles, sx, sy, ang)
            t1c, _ = raycast(self.segments[:0], circles, sx, sy, ang)
            if not math.isfinite(t1) or t1c < t1 or inc1 <= max_inc:
                continue  # nothing, a curved body first, or near normal (direct echo)
            hx, hy = sx + t1 * math.cos(ang), sy + t1 * math.sin(ang)
            bx, by = hx - 1e-5 * math.cos(ang), hy - 1e-5 * math.sin(ang)
            for sign in (1.0, -1.0):
                ref = ang + sign * (math.pi - 2 * inc1)
                t2, inc2 = raycast(self.segments, circles, bx, by, ref)
                if t2 < 1e-3:
                    continue  # this candidate points into the first surface
                if math.isfinite(t2) and inc2 <= max_inc:
                    t2s, _ = raycast(self.segments, no_circles, bx, by, ref)
                    curved = t2s > t2 + 1e-6
                    rho = self.scenario.ball.radius if curved else math.inf
                    L = t1 + t2
                    d = float(self.directivity(phi))
                    k2 = p.k_ball if curved else p.k_plane
                    level = p.k_plane * k2 * d * self._spread(L, rho, rho)
                    out.append(Echo(2 * L / self.c, level, "multipath", float(phi)))
                break
        return out

    # --- one ping ------------------------------------------------------------------------------

    def ping(self, pose: tuple[float, float, float], sensor: int, t_fire: float) -> float | None:
        """Time from INIT to ECHO of one ping fired at ``t_fire`` (s), or None if no echo."""
        p = self.params
        rng = self.rng
        own = self.echoes(pose, sensor)
        # a clock that went backwards (a new run) invalidates the echoes still "in the air"
        self._history = [(t, ev) for t, ev in self._history if t <= t_fire]
        candidates = [(e.tau, e) for e in own]
        for t_prev, prev in self._history:
            for e in prev:
                arrival = t_prev + e.tau - t_fire
                if arrival > 0:
                    candidates.append((arrival, e))
        candidates.sort(key=lambda c: c[0])
        result = None
        missable = True
        lost_until = -math.inf
        for arrival, e in candidates:
            if e.level <= 0 or arrival <= lost_until:
                continue
            level_db = 10 * math.log10(e.level) + self.gain_db(arrival)
            level_db += rng.normal(0.0, p.fluctuation_db)
            if level_db < self.threshold_db:
                continue
            if arrival < p.blanking_s:
                if level_db >= self.threshold_db + p.blanking_ring_db:
                    result = p.blanking_s
                    break
                continue
            if missable:
                missable = False
                q = p.miss_probability + p.miss_offaxis * min(1.0, (e.offaxis / self.null_rad) ** 2)
                if rng.random() < q:
                    # interference of the overlapping direct and floor paths can lose the
                    # whole packet; otherwise the floor bounce is a "second chance" (Fig. 22)
                    if rng.random() < p.miss_whole_packet:
                        lost_until = arrival + p.pulse_s
                    continue
            result = arrival
            break
        self._history = [(t, ev) for t, ev in self._history if t_fire - t < p.history_s]
        self._history.append((t_fire, own))
        if result is None:
            return None
        return max(0.0, result + p.module_delay_s + rng.normal(0.0, p.timing_noise_s))

