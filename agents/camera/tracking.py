"""The hue tracker (thesis ch. 4 "Target recognition and tracking"), usable without the bus.

One :meth:`HueTracker.step` per frame: segment the ball inside a window around its predicted
position, turn the blob centre into a robot-frame bearing/elevation with the head's pan/tilt,
filter with the constant-velocity Kalman filter, and produce a pan/tilt rate command, the
abstract reading (distance from the apparent size, d = f·D/w, with σ) and the state. A frame
without a detection never yields a number: the reading is then invalid with status "lost".
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from pneurob.blackboard.robot import RobotGeometry, wrap_angle
from pneurob.blackboard.schemas import AbstractReading, CameraState
from pneurob.blackboard.visca_units import PAN_MAX_RAD_S, TILT_MAX_RAD_S

from .config import CameraConfig
from .controller import PIAxis
from .hue import HueModel
from .kalman import BearingKalman


class TrackerError(ValueError):
    """Bad input to the tracker (not an image, wrong shape or type)."""


# --- camera geometry --------------------------------------------------------------------

def pixel_to_angles(u: float, v: float, pan: float, tilt: float, f: float, cx: float,
                    cy: float) -> tuple[float, float]:
    """Robot-frame bearing and elevation of pixel (u, v) for a head at pan/tilt."""
    fwd, left, up = f, cx - u, cy - v
    ct, st = math.cos(tilt), math.sin(tilt)
    fwd2, up2 = fwd * ct - up * st, fwd * st + up * ct
    cp, sp = math.cos(pan), math.sin(pan)
    x, y = fwd2 * cp - left * sp, fwd2 * sp + left * cp
    return math.atan2(y, x), math.atan2(up2, math.hypot(x, y))


def angles_to_pixel(az: float, el: float, pan: float, tilt: float, f: float, cx: float,
                    cy: float) -> tuple[float, float] | None:
    """Inverse of :func:`pixel_to_angles`; None when the direction is behind the camera."""
    ce = math.cos(el)
    x, y, z = ce * math.cos(az - pan), ce * math.sin(az - pan), math.sin(el)
    ct, st = math.cos(tilt), math.sin(tilt)
    fwd, up = x * ct + z * st, -x * st + z * ct
    if fwd <= 1e-6:
        return None
    return cx - f * y / fwd, cy - f * up / fwd


# --- distance model ---------------------------------------------------------------------

@dataclass
class DistanceModel:
    """Slant distance from the ball's angular diameter w/f: d = a / (w/f) + b.

    The pinhole model gives a = D (the ball diameter) and b = 0; calibration fits both and the
    residual spread (ch. 4: "this measurement must be carefully calibrated").
    """

    a: float = 0.24
    b: float = 0.0
    sigma_floor: float = 0.03
    sigma_rel: float = 0.02
    sigma_width_px: float = 1.0

    def slant(self, width_px: float, f: float) -> float:
        return self.a / (width_px / f) + self.b

    def sigma(self, distance: float, width_px: float, partial: bool) -> float:
        quant = distance * self.sigma_width_px / max(width_px, 1.0)
        s = math.sqrt(self.sigma_floor ** 2 + (self.sigma_rel * distance) ** 2 + quant ** 2)
        return s * (3.0 if partial else 1.0)

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> DistanceModel:
        m = cls(a=cfg.distance_a or cfg.ball_diameter_m, b=cfg.distance_b,
                sigma_floor=cfg.sigma_distance_floor_m, sigma_rel=cfg.sigma_distance_rel,
                sigma_width_px=cfg.sigma_width_px)
        if cfg.calibration_file and Path(cfg.calibration_file).is_file():
            m.load(cfg.calibration_file)
        return m

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        data = {"distance": {"a": self.a, "b": self.b, "sigma_floor": self.sigma_floor,
                             "sigma_rel": self.sigma_rel, "sigma_width_px": self.sigma_width_px}}
        if extra:
            data["calibration"] = extra
        Path(path).write_text(tomli_w.dumps(data))

    def load(self, path: str | Path) -> None:
        try:
            d = tomllib.loads(Path(path).read_text())["distance"]
            vals = {k: float(d[k]) for k in ("a", "b", "sigma_floor", "sigma_rel")}
        except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as exc:
            raise TrackerError(f"cannot read distance calibration {path}: {exc}") from None
        if not all(math.isfinite(v) for v in vals.values()) or vals["a"] <= 0:
            raise TrackerError(f"{path}: calibration coefficients out of range")
        self.a, self.b = vals["a"], vals["b"]
        self.sigma_floor, self.sigma_rel = max(vals["sigma_floor"], 1e-3), vals["sigma_rel"]
        self.sigma_width_px = float(d.get("sigma_width_px", self.sigma_width_px))


# --- segmentation -----------------------------------------------------------------------

@dataclass(frozen=True)
class Detection:
    u: float  # blob centre, full-image pixels
    v: float
    radius: float  # px
    area: int
    fill: float
    partial: bool  # touching a border or visibly cut (short range, robot body in view)


class BallDetector:
    """Hue classification, noise reduction, morphology and blob choice on one window."""

    def __init__(self, cfg: CameraConfig, hue: HueModel, camera_height_m: float = 0.45) -> None:
        self.cfg = cfg
        self.hue = hue
        self.camera_height_m = camera_height_m
        k = max(1, cfg.morph_ksize)
        self.kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))

    def detect(self, frame: np.ndarray, window: tuple[int, int, int, int] | None,
               predicted: tuple[float, float] | None = None, learn: bool = True,
               ) -> Detection | None:
        H, W = frame.shape[:2]
        x0, y0, x1, y1 = window if window else (0, 0, W, H)
        roi = frame[y0:y1, x0:x1]
        if roi.size == 0:
            return None
        k = round(self.cfg.blur_ksize * W / self.cfg.image_width)  # same blur in angle
        if k > 1:
            roi = cv2.blur(roi, (k, k))
        hsv = cv2.cvtColor(roi, cv2.COLOR_BGR2HSV)
        mask = self.hue.classify(hsv)
        if self.cfg.median_ksize > 1:
            mask = cv2.medianBlur(mask, self.cfg.median_ksize)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self.kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self.kernel)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        best, best_score = -1, 0.0
        max_area = self.cfg.max_area_frac * W * H
        for i in range(1, n):
            bx, by, bw, bh, area = stats[i]
            if area < self.cfg.min_area_px or area > max_area:
                continue
            r = max(bw, bh) / 2
            fill = area / (math.pi * r * r)
            cut = (bx + x0 <= 0 or by + y0 <= 0 or bx + x0 + bw >= W or by + y0 + bh >= H
                   or min(bw, bh) < 0.85 * max(bw, bh))
            if fill < (self.cfg.min_fill_partial if cut else self.cfg.min_fill):
                continue
            score = area * fill
            if predicted is not None:
                du, dv = cents[i][0] + x0 - predicted[0], cents[i][1] + y0 - predicted[1]
                score /= 1.0 + math.hypot(du, dv) / max(r, 4.0)
            if score > best_score:
                best, best_score = i, score
        if best < 0:
            return None
        bx, by, bw, bh, area = (int(v) for v in stats[best])
        comp = (labels[by:by + bh, bx:bx + bw] == best).astype(np.uint8)
        border = (bx + x0 <= 0 or by + y0 <= 0 or bx + x0 + bw >= W or by + y0 + bh >= H)
        aspect = min(bw, bh) / max(bw, bh)
        partial = border or aspect < 0.85
        contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        c = max(contours, key=len)
        if partial:
            # the chord of the visible part is a lower bound of the diameter
            radius = max(bw, bh) / 2
            u, v = bx + x0 + bw / 2, by + y0 + bh / 2
            fit = _fit_visible_circle(c[:, 0, :], bw, bh) if self.cfg.partial_circle_fit \
                else None
            if fit is not None and radius * 0.95 <= fit[2] <= radius * 3:
                u, v, radius = fit[0] + bx + x0 + 0.5, fit[1] + by + y0 + 0.5, fit[2]
        else:
            filled = cv2.contourArea(c) + len(c) / 2 + 1  # Pick's theorem: pixels incl. holes
            radius = math.sqrt(filled / math.pi)
            m = cv2.moments(comp, binaryImage=True)
            u = bx + x0 + m["m10"] / m["m00"] + 0.5
            v = by + y0 + m["m01"] / m["m00"] + 0.5
        f = self.cfg.focal_length_px() * W / self.cfg.image_width
        drop = self.camera_height_m - self.cfg.ball_diameter_m / 2
        nearest = math.hypot(self.cfg.min_range_m, drop)
        if radius > 1.2 * f * self.cfg.ball_diameter_m / (2 * nearest):
            return None  # bigger than the ball can look: a red wall or the floor
        fill = min(1.0, area / (math.pi * radius * radius))
        if learn and not partial and fill > 0.7:
            sel = hsv[by:by + bh, bx:bx + bw, 0][comp.astype(bool)]
            if sel.size > 2000:
                sel = sel[:: sel.size // 2000]
            self.hue.update(sel, self.cfg.hue_adapt_rate, self.cfg.hue_sigma_k,
                            self._background(hsv, labels == best, bx, by, bw, bh))
        return Detection(float(u), float(v), float(radius), area, float(fill), partial)

    def _background(self, hsv: np.ndarray, comp: np.ndarray, bx: int, by: int, bw: int,
                    bh: int) -> np.ndarray:
        """Saturated, bright-enough hues in a ring around the blob (not the blob itself)."""
        H, W = comp.shape
        m = max(bw, bh) // 2 + 4
        x0, y0, x1, y1 = max(0, bx - m), max(0, by - m), min(W, bx + bw + m), min(H, by + bh + m)
        ring = ~cv2.dilate(comp[y0:y1, x0:x1].astype(np.uint8), self.kernel, iterations=2
                           ).astype(bool)
        sub = hsv[y0:y1, x0:x1]
        ok = ring & (sub[..., 1] >= self.hue.sat_min) & (sub[..., 2] >= self.hue.val_min)
        bg = sub[..., 0][ok]
        return bg[:: max(1, bg.size // 4000)]


def _fit_visible_circle(pts: np.ndarray, bw: int, bh: int) -> tuple[float, float, float] | None:
    """Least-squares circle through the outline, leaving out the straight cut edges."""
    x, y = pts[:, 0].astype(float), pts[:, 1].astype(float)
    keep = (x > 1) & (x < bw - 2) & (y > 1) & (y < bh - 2)
    if keep.sum() < 12:
        return None
    x, y = x[keep], y[keep]
    A = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r2 = sol[2] + cx * cx + cy * cy
    if not (r2 > 0 and math.isfinite(r2)):
        return None
    return float(cx), float(cy), math.sqrt(r2)


# --- tracker ----------------------------------------------------------------------------

@dataclass
class TrackResult:
    """Everything one frame produced; ``reading``/``state`` go straight onto the bus."""

    reading: AbstractReading
    state: CameraState
    detection: Detection | None
    pan_rate: float  # rad/s command for the head (robot frame, + left); 0 when fixed
    tilt_rate: float
    window: tuple[int, int, int, int] | None
    locked: bool
    distance_slant: float | None = None
    # When the loop period is too long for rate control, the head is pointed instead: the
    # absolute robot-frame pan/tilt (rad) to go to; None = use the rates above.
    pan_target: float | None = None
    tilt_target: float | None = None


class HueTracker:
    """The tracker; ``fixed=True`` runs it on a static camera (video files, CLI)."""

    def __init__(self, cfg: CameraConfig | None = None, *, fixed: bool = False,
                 distance_model: DistanceModel | None = None,
                 hue: HueModel | None = None, camera_height_m: float | None = None) -> None:
        self.cfg = cfg or CameraConfig()
        c = self.cfg
        if camera_height_m is None:
            camera_height_m = RobotGeometry().camera_height_m
        self.fixed = fixed
        self.hue = hue or HueModel(center=c.hue_center, halfwidth=c.hue_halfwidth,
                                   sat_min=c.sat_min, val_min=c.val_min,
                                   halfwidth_min=c.hue_halfwidth_min,
                                   halfwidth_max=c.hue_halfwidth_max,
                                   prior_center=c.hue_center, max_shift=c.hue_max_shift)
        if hue is None and c.constants_file and Path(c.constants_file).is_file():
            self.hue.load(c.constants_file)
        self.detector = BallDetector(c, self.hue, camera_height_m)
        self.distance = distance_model or DistanceModel.from_config(c)
        self.geometry_height = camera_height_m
        self.kf = BearingKalman(math.radians(c.kalman_q_dps2), math.radians(c.kalman_r_deg))
        db = math.radians(c.pi_deadband_deg)
        self.pan_pi = PIAxis(c.pi_kp, c.pi_ki, PAN_MAX_RAD_S, db, c.velocity_feedforward)
        self.tilt_pi = PIAxis(c.pi_kp, c.pi_ki, TILT_MAX_RAD_S, db, c.velocity_feedforward)
        self.hits = 0
        self.misses = 0
        self.locked = False
        self.last_radius = 0.0
        self._last_t: float | None = None
        self._saved = False
        self.period = 0.0  # smoothed nominal frame period (s): picks rate or position control
        self.position_mode = False

    def reset(self) -> None:
        """Forget the target (after a search jump or a lost link)."""
        self.kf.reset()
        self.pan_pi.reset()
        self.tilt_pi.reset()
        self.hits = self.misses = 0
        self.locked = False
        self._last_t = None

    def _update_period(self, dt: float) -> None:
        """Smoothed frame period with hysteresis, so one late frame does not flip the mode."""
        self.period = dt if self.period <= 0 else 0.7 * self.period + 0.3 * dt
        limit = self.cfg.rate_control_max_period_s
        if self.position_mode:
            self.position_mode = self.period > 0.7 * limit
        else:
            self.position_mode = self.period > limit
        if self.position_mode:
            self.pan_pi.reset()
            self.tilt_pi.reset()

    def _check(self, frame: object) -> np.ndarray:
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
                or frame.shape[2] != 3 or frame.shape[0] < 16 or frame.shape[1] < 16:
            desc = (f"{type(frame).__name__} {getattr(frame, 'shape', '')} "
                    f"{getattr(frame, 'dtype', '')}")
            raise TrackerError(f"expected a BGR uint8 image (H, W, 3), got {desc}")
        return frame

    def _window(self, W: int, H: int, f: float, pan: float, tilt: float):
        if not (self.cfg.use_window and self.kf.initialised and self.last_radius > 0):
            return None, None
        uv = angles_to_pixel(self.kf.az.angle, self.kf.el.angle, pan, tilt, f, W / 2, H / 2)
        if uv is None:
            return None, None
        sig_px = f * math.hypot(self.kf.az.sigma, self.kf.el.sigma)
        half = self.cfg.window_scale * self.last_radius + self.cfg.window_margin_px + 2 * sig_px
        x0, y0 = int(max(0, uv[0] - half)), int(max(0, uv[1] - half))
        x1, y1 = int(min(W, uv[0] + half)), int(min(H, uv[1] + half))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None, uv
        return (x0, y0, x1, y1), uv

    def step(self, frame: np.ndarray | None, pan: float = 0.0, tilt: float = 0.0,
             now: float = 0.0, robot_turn: float = 0.0, head_rate: float = 0.0,
             head_motion: float | None = None) -> TrackResult:
        """Process one frame taken with the head at (pan, tilt) rad at time ``now`` (s).

        ``robot_turn`` is the robot's rotation since the last frame (rad, + left), from the
        motion agent; ``head_rate`` the pan rate at exposure time, which widens σ_angle.
        ``head_motion`` (rad), when given, bounds how far the head can have moved between the
        pan readback and the exposure instead (a positional move has a known remaining travel).
        """
        if self._last_t is None:
            dt = 1.0 / max(self.cfg.loop_hz, 1e-3)
        else:
            dt = max(1e-3, min(self.cfg.kalman_max_dt_s, now - self._last_t))
            self._update_period(dt)
        self._last_t = now
        self.kf.predict(dt, robot_turn)
        if frame is None:
            return self._miss(now, pan, tilt, dt, None, "no frame")
        frame = self._check(frame)
        H, W = frame.shape[:2]
        f = self.cfg.focal_length_px() * W / self.cfg.image_width
        window, uv = self._window(W, H, f, pan, tilt)
        det = self.detector.detect(frame, window, uv)
        if det is None and window is not None:
            det = self.detector.detect(frame, None, uv)  # the window lost it: one full look
            window = None
        if det is None:
            return self._miss(now, pan, tilt, dt, window, "no target in view")
        az, el = pixel_to_angles(det.u, det.v, pan, tilt, f, W / 2, H / 2)
        self.kf.update(az, el)
        self.hits += 1
        self.misses = 0
        self.last_radius = det.radius
        if self.hits >= self.cfg.lock_frames:
            self.locked = True
        self._maybe_save()
        # an off-axis sphere images as an ellipse ~1/cos θ wider and 1/cos² θ longer
        cos_off = f / math.sqrt(f * f + (det.u - W / 2) ** 2 + (det.v - H / 2) ** 2)
        width = 2 * det.radius * cos_off ** 1.5
        slant = self.distance.slant(width, f)
        dist = slant * math.cos(el)
        pr, tr, pt, tt = self._control(pan, tilt, dt)
        blur = abs(head_rate) * dt if head_motion is None else abs(head_motion)
        sig_a = math.sqrt(math.radians(self.cfg.sigma_angle_floor_deg) ** 2
                          + (1.0 / f) ** 2 + blur ** 2
                          + ((det.radius / f) if det.partial else 0.0) ** 2)
        sig_d = self.distance.sigma(dist, width, det.partial)
        trained = min(1.0, self.hue.samples / max(1, self.cfg.training_frames))
        sig_d *= 1.0 + 4.0 * (1.0 - trained)  # the hue interval is still being learned
        consistent = True
        if self.cfg.ground_check and el < -0.02:
            drop = self.geometry_height - self.cfg.ball_diameter_m / 2
            d_ground = drop / math.tan(-el)
            sig_g = drop / math.sin(el) ** 2 * sig_a
            gap = abs(d_ground - dist)
            base = math.hypot(sig_d, sig_g)
            if gap > 3 * base:
                # wildly apart: the blob is not the ball alone (floor, red clutter)
                consistent = gap < 0.5 * min(dist, d_ground) + 3 * base
                sig_d = max(sig_d, gap)
        if not consistent:
            reading = AbstractReading(stamp=now, source="camera", valid=False, status="invalid")
            state = CameraState(stamp=now, state="tracking" if self.locked else "searching",
                                pan=pan, tilt=tilt, detail="size and elevation disagree")
            return TrackResult(reading, state, det, pr, tr, window, self.locked, slant, pt, tt)
        if self.locked and math.isfinite(dist) and dist > 0 and math.isfinite(sig_d):
            reading = AbstractReading(
                stamp=now, source="camera", valid=True, status="ok", distance=dist,
                sigma_distance=sig_d,
                angle=wrap_angle(az), sigma_angle=sig_a)
            state = CameraState(stamp=now, state="tracking", pan=pan, tilt=tilt,
                                detail="partial view" if det.partial else "")
        else:
            reading = AbstractReading(stamp=now, source="camera", valid=False, status="lost")
            state = CameraState(stamp=now, state="searching" if not self.locked else "lost",
                                pan=pan, tilt=tilt, detail="acquiring")
        return TrackResult(reading, state, det, pr, tr, window, self.locked, slant, pt, tt)

    def _control(self, pan: float, tilt: float, dt: float,
                 ) -> tuple[float, float, float | None, float | None]:
        """Pan/tilt rates from the PI regulator, or at long periods absolute targets."""
        if self.fixed or not self.kf.initialised:
            return 0.0, 0.0, None, None
        lim_t = math.radians(self.cfg.tilt_limit_deg)
        lim_p = math.radians(self.cfg.pan_limit_deg)
        target_p = max(-lim_p, min(lim_p, self.kf.az.angle))
        target_t = max(-lim_t, min(lim_t, self.kf.el.angle))
        if self.position_mode:
            # A rate held for a long period overshoots; a position move cannot. The target
            # is the filtered bearing now (no lead: a robot turn lasts only a few frames, so
            # extrapolating its rate over a whole long period overshoots when it stops).
            return 0.0, 0.0, target_p, target_t
        pr = self.pan_pi.step(wrap_angle(target_p - pan), self.kf.az.rate, dt)
        tr = self.tilt_pi.step(target_t - tilt, self.kf.el.rate, dt)
        return pr, tr, None, None

    def _miss(self, now: float, pan: float, tilt: float, dt: float, window, why: str,
              ) -> TrackResult:
        self.misses += 1
        self.hits = 0
        coasting = self.locked and self.misses < self.cfg.lost_frames
        if not coasting:
            if self.locked:
                self.reset()
            self.locked = False
        pr, tr, pt, tt = self._control(pan, tilt, dt) if coasting else (0.0, 0.0, None, None)
        status = "fault" if why == "no frame" else "lost"
        reading = AbstractReading(stamp=now, source="camera", valid=False, status=status)
        state = CameraState(stamp=now, state="lost", pan=pan, tilt=tilt,
                            detail=f"{why} (coasting {self.misses})" if coasting else why)
        return TrackResult(reading, state, None, pr, tr, window, False, None, pt, tt)

    def _maybe_save(self) -> None:
        c = self.cfg
        if c.constants_file and not self._saved and self.hue.samples >= c.training_frames:
            self.hue.save(c.constants_file)
            self._saved = True


def annotate(frame: np.ndarray, result: TrackResult) -> np.ndarray:
    """A copy of the frame with the window, the blob circle and the reading drawn on it."""
    out = frame.copy()
    if result.window:
        x0, y0, x1, y1 = result.window
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), (255, 200, 0), 1)
    d = result.detection
    if d is not None:
        colour = (0, 255, 0) if result.locked else (0, 255, 255)
        cv2.circle(out, (round(d.u), round(d.v)), max(1, round(d.radius)), colour, 2)
    r = result.reading
    text = (f"{r.distance:.2f} m  {math.degrees(r.angle):+.1f} deg" if r.valid
            else f"{result.state.state}: {result.state.detail}")
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    return out


Clock = Callable[[], float]
