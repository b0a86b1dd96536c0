"""The adaptive hue interval of the target (thesis ch. 4 "Colour classification").

OpenCV stores hue as 0..179 (degrees / 2), so red sits on both ends of the scale: the
interval is kept as a centre and half-width on the circle and classified through a 256-entry
lookup table, which handles the wrap-around at no cost. The learned interval is the thesis's
"system constants": it is saved to a TOML file and loaded at start-up, so the tracker needs no
retraining, and it keeps adapting from every well-segmented target.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import tomli_w

HUE_PERIOD = 180.0


class HueModelError(ValueError):
    """A constants file that cannot describe a hue model."""


def circular_stats(hues: np.ndarray) -> tuple[float, float]:
    """Circular mean and standard deviation of OpenCV hues, in hue units."""
    ang = hues.astype(np.float32) * (2 * math.pi / HUE_PERIOD)
    c, s = float(np.cos(ang).mean()), float(np.sin(ang).mean())
    r = min(1.0, math.hypot(c, s))
    mean = math.atan2(s, c) * HUE_PERIOD / (2 * math.pi) % HUE_PERIOD
    std = math.sqrt(max(0.0, -2.0 * math.log(max(r, 1e-12)))) * HUE_PERIOD / (2 * math.pi)
    return mean, std


def hue_distance(a: float, b: float) -> float:
    d = (a - b) % HUE_PERIOD
    return min(d, HUE_PERIOD - d)


@dataclass
class HueModel:
    center: float = 0.0
    halfwidth: float = 10.0
    sat_min: int = 90
    val_min: int = 35
    halfwidth_min: float = 4.0
    halfwidth_max: float = 18.0
    prior_center: float = 0.0
    max_shift: float = 12.0  # the learned centre stays this close to red (ours)
    samples: int = 0  # detections learned from so far
    # the ball's own saturation and value (running means over accepted detections; 0 = none)
    sat_mean: float = 0.0
    val_mean: float = 0.0
    # bounds of the exposure adaptation of sat_min / val_min (ours)
    sat_min_lo: int = 55
    sat_min_hi: int = 140
    val_min_lo: int = 20
    val_min_hi: int = 70
    sat_min_base: int = 90
    val_min_base: int = 35
    _lut: np.ndarray | None = field(default=None, repr=False)

    def lut(self) -> np.ndarray:
        if self._lut is None:
            h = np.arange(256, dtype=np.float32)
            d = np.abs((h - self.center + HUE_PERIOD / 2) % HUE_PERIOD - HUE_PERIOD / 2)
            self._lut = np.where((d <= self.halfwidth) & (h < HUE_PERIOD), 255, 0).astype(np.uint8)
        return self._lut

    def classify(self, hsv: np.ndarray) -> np.ndarray:
        """Target mask (uint8 0/255) of an HSV image."""
        mask = cv2.LUT(cv2.extractChannel(hsv, 0), self.lut())
        sv = cv2.inRange(hsv, (0, self.sat_min, self.val_min), (255, 255, 255))
        cv2.bitwise_and(mask, sv, dst=mask)
        return mask

    def update(self, hues: np.ndarray, rate: float, k: float,
               background: np.ndarray | None = None, bg_frac: float = 0.02) -> None:
        """Blend the interval towards mean ± k·σ of the target's hues.

        ``background`` holds the saturated hues around the target; the half-width is capped
        so that at most ``bg_frac`` of them fall inside (the brown floor must stay out).
        """
        if hues.size < 10:
            return
        mean, std = circular_stats(hues)
        if hue_distance(mean, self.prior_center) > self.max_shift:
            return  # that is not red any more: refuse to follow
        cap = self.halfwidth_max
        if background is not None and background.size >= 20:
            d = np.abs((background.astype(np.float32) - mean + HUE_PERIOD / 2) % HUE_PERIOD
                       - HUE_PERIOD / 2)
            cap = min(cap, max(self.halfwidth_min, float(np.quantile(d, bg_frac)) - 0.5))
        self.samples += 1
        w = max(rate, 1.0 / self.samples)  # learning phase: running mean, then slow adaption
        delta = ((mean - self.center + HUE_PERIOD / 2) % HUE_PERIOD) - HUE_PERIOD / 2
        self.center = (self.center + w * delta) % HUE_PERIOD
        target = min(cap, max(self.halfwidth_min, k * std + 1.0))
        self.halfwidth += w * (target - self.halfwidth)
        self._lut = None

    def learn_colour(self, sat: float, val: float, rate: float) -> None:
        """Running mean of the accepted ball's saturation and value; sat_min follows it.

        In dim light or glare the ball's saturation falls: the limit goes down with it (never
        below ``sat_min_lo``), so the ball stays segmented without letting grey in.
        """
        w = max(rate, 1.0 / max(self.samples, 1))
        self.sat_mean = sat if self.sat_mean <= 0 else self.sat_mean + w * (sat - self.sat_mean)
        self.val_mean = val if self.val_mean <= 0 else self.val_mean + w * (val - self.val_mean)
        target = min(self.sat_min_base, 0.6 * self.sat_mean)
        self.sat_min = int(round(max(self.sat_min_lo, min(self.sat_min_hi, target))))

    def adapt_exposure(self, scene_value: float) -> None:
        """val_min scales with the scene's median brightness (auto exposure, AGC), bounded."""
        target = self.val_min_base * scene_value / 128.0
        self.val_min = int(round(max(self.val_min_lo, min(self.val_min_hi, target))))

    # --- system constants file --------------------------------------------------------
    def to_dict(self) -> dict:
        return {"center": round(self.center, 3), "halfwidth": round(self.halfwidth, 3),
                "sat_min": self.sat_min, "val_min": self.val_min, "samples": self.samples,
                "sat_mean": round(self.sat_mean, 2), "val_mean": round(self.val_mean, 2)}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(tomli_w.dumps({"hue": self.to_dict()}))

    def load(self, path: str | Path) -> None:
        try:
            data = tomllib.loads(Path(path).read_text())["hue"]
            center, halfwidth = float(data["center"]), float(data["halfwidth"])
            sat_min, val_min = int(data["sat_min"]), int(data["val_min"])
        except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as exc:
            raise HueModelError(f"cannot read hue constants from {path}: {exc}") from None
        if not (math.isfinite(center) and 0 < halfwidth <= 90):
            raise HueModelError(f"{path}: hue centre/half-width out of range")
        self.center, self.halfwidth = center % HUE_PERIOD, halfwidth
        self.sat_min, self.val_min = sat_min, val_min
        self.samples = max(int(data.get("samples", 0)), 1)
        self.sat_mean = float(data.get("sat_mean", 0.0))
        self.val_mean = float(data.get("val_mean", 0.0))
        self._lut = None
