"""Fit the distance model d = a / (w/f) + b from views of the ball at known distances.

The thesis calibrated the camera by hand under several lights (ch. 4 Fig. 12); here the views
come from the simulated renderer (or any list of (frame, true distance) pairs), the fit is
least squares on the slant distance, and the residual spread becomes σ's floor.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from pneurob.blackboard.robot import RobotGeometry
from pneurob.sim.scenario import Ball, Scenario, StartPose

from .config import CameraConfig
from .tracking import DistanceModel, HueTracker, TrackerError


def range_scenario(light: float = 1.0) -> Scenario:
    """An empty 9 m × 5 m hall with the ball near the far wall: clear views up to ~6 m."""
    return Scenario(name="camera-range", width=9.0, height=5.0, start=StartPose(1.0, 2.5, 0.0),
                    ball=Ball(7.5, 2.5, 0.12), light=light,
                    description="camera calibration range (ours)")


@dataclass
class CalibrationResult:
    model: DistanceModel
    distances: list[float] = field(default_factory=list)  # horizontal, true
    measured: list[float] = field(default_factory=list)  # horizontal, after the fit
    rms_before: float = 0.0
    rms_after: float = 0.0


def measure_width(tracker: HueTracker, frame: np.ndarray, tilt: float, repeats: int = 3):
    """Angular diameter w/f of the ball in one view, or None when it is not found."""
    f = tracker.cfg.focal_length_px() * frame.shape[1] / tracker.cfg.image_width
    res = None
    for i in range(repeats):
        res = tracker.step(frame, 0.0, tilt, now=i * 0.04)
    if res is None or res.detection is None:
        return None
    return 2 * res.detection.radius / f, res.detection.partial


def fit(samples: Iterable[tuple[float, float]], cfg: CameraConfig) -> DistanceModel:
    """Least squares of slant = a·(1/wn) + b over (angular width, true slant) pairs."""
    pts = [(wn, s) for wn, s in samples if wn > 0]
    if len(pts) < 3:
        raise TrackerError(f"calibration needs 3 views with the ball found, got {len(pts)}")
    x = np.array([1 / wn for wn, _ in pts])
    y = np.array([s for _, s in pts])
    A = np.column_stack([x, np.ones_like(x)])
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - (a * x + b)
    floor = max(0.01, float(np.std(resid)))
    return DistanceModel(a=float(a), b=float(b), sigma_floor=floor,
                         sigma_rel=cfg.sigma_distance_rel, sigma_width_px=cfg.sigma_width_px)


def calibrate_sim(cfg: CameraConfig, distances: list[float], light: float = 1.0,
                  geometry: RobotGeometry | None = None) -> CalibrationResult:
    """Render the ball at each distance, fit the model on the full (uncut) views."""
    from pneurob.sim.camera_render import CameraRenderer, Intrinsics, ball_view

    g = geometry or RobotGeometry()
    scen = range_scenario(light)
    renderer = CameraRenderer(scen, Intrinsics(cfg.image_width, cfg.image_height, cfg.hfov_deg),
                              g, light=light)
    drop = g.camera_height_m - scen.ball.radius
    rows = []
    for d in distances:
        tilt = max(-math.radians(cfg.tilt_limit_deg), math.atan2(-drop, d))
        tracker = HueTracker(cfg, fixed=True, camera_height_m=g.camera_height_m)
        got = measure_width(tracker, ball_view(renderer, d, tilt=tilt), tilt)
        if got is not None:
            rows.append((d, got[0], got[1]))
    model = fit([(wn, math.hypot(d, drop)) for d, wn, partial in rows if not partial], cfg)
    pinhole = DistanceModel(a=cfg.ball_diameter_m)
    res = CalibrationResult(model)
    before, after = [], []
    for d, wn, _ in rows:
        res.distances.append(d)
        s = model.a / wn + model.b
        res.measured.append(math.sqrt(max(s * s - drop * drop, 0.0)))
        s0 = pinhole.a / wn
        before.append(math.sqrt(max(s0 * s0 - drop * drop, 0.0)) - d)
        after.append(res.measured[-1] - d)
    res.rms_before = float(np.sqrt(np.mean(np.square(before)))) if before else 0.0
    res.rms_after = float(np.sqrt(np.mean(np.square(after)))) if after else 0.0
    return res
