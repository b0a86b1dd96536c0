"""Shared helpers for the camera tests: synthetic scenes and videos."""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np


def fast_clock():
    """The emulated head runs four times faster than the wall clock: shorter tests."""
    t0 = time.monotonic()
    return lambda: t0 + 4 * (time.monotonic() - t0)


def cluttered_background(w: int, h: int, seed: int = 1) -> np.ndarray:
    """Random non-red rectangles and circles on a grey-brown texture."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), (70, 95, 120), np.uint8)
    palette = [(40, 80, 140), (200, 180, 40), (60, 160, 60), (220, 220, 220), (30, 30, 30),
               (0, 140, 255), (180, 60, 160), (120, 120, 120), (60, 110, 170)]
    for _ in range(40):
        c = palette[rng.integers(len(palette))]
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        if rng.random() < 0.6:
            x1, y1 = x + int(rng.integers(10, 80)), y + int(rng.integers(10, 80))
            cv2.rectangle(img, (x, y), (x1, y1), c, -1)
        else:
            cv2.circle(img, (x, y), int(rng.integers(5, 30)), c, -1)
    noise = rng.normal(0, 4, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def draw_ball(img: np.ndarray, u: float, v: float, r: float, bgr=(25, 30, 205)) -> None:
    """A shaded ball with a highlight, drawn in place."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    d2 = (xx - u) ** 2 + (yy - v) ** 2
    inside = d2 <= r * r
    nz = np.sqrt(np.clip(1 - d2 / (r * r), 0, 1))
    shade = 0.45 + 0.55 * np.clip((-(xx - u) * 0.3 - (yy - v) * 0.5) / r + nz * 0.8, 0, 1)
    col = np.asarray(bgr, np.float32)[None, None, :] * shade[..., None]
    img[inside] = np.clip(col[inside], 0, 255).astype(np.uint8)


def write_video(path: Path, frames: int = 40, w: int = 320, h: int = 240,
                seed: int = 3) -> list[tuple[float, float, float]]:
    """MJPG .avi of a red ball moving on a cluttered background; returns (u, v, r) truth."""
    bg = cluttered_background(w, h, seed)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (w, h))
    assert out.isOpened(), "MJPG writer unavailable"
    truth = []
    for i in range(frames):
        t = i / frames
        u = w * (0.2 + 0.6 * t)
        v = h * (0.5 + 0.25 * math.sin(2 * math.pi * t))
        r = 14 + 6 * t
        img = bg.copy()
        draw_ball(img, u, v, r)
        out.write(img)
        truth.append((u, v, r))
    out.release()
    return truth


def wooden_fence(img: np.ndarray, x0: int, y0: int, x1: int, y1: int, seed: int = 4,
                 bgr=(35, 45, 115), plank_px: int = 0, gap_px: int = 2) -> None:
    """A dark-brown plank fence with wood grain and dark gaps, drawn in place (synthetic).

    Dark red-brown wood has a red-orange hue (OpenCV ~3-10) and a high saturation at low value: the
    colour alone passes a red prior, so only shape can keep it out.
    """
    rng = np.random.default_rng(seed)
    h, w = y1 - y0, x1 - x0
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    plank_w = plank_px or max(12, w // 7)
    grain = 0.8 + 0.2 * np.sin(xx * 0.9 + 6 * np.sin(yy * 0.05 + rng.random() * 6)) \
        + 0.08 * rng.standard_normal((h, w))
    base = np.asarray(bgr, np.float32)[None, None, :] * grain[..., None]
    gap = (xx.astype(int) % plank_w) < gap_px
    base[gap] *= 0.35
    img[y0:y1, x0:x1] = np.clip(base, 0, 255).astype(np.uint8)


def red_strip(img: np.ndarray, x0: int, y0: int, x1: int, y1: int, bgr=(35, 30, 190)) -> None:
    """A long, straight red edge strip (tape on a board)."""
    cv2.rectangle(img, (x0, y0), (x1, y1), bgr, -1)


def skin_blob(img: np.ndarray, u: int, v: int, seed: int = 2) -> None:
    """A hand-like skin-toned region: an elongated palm with fingers (synthetic)."""
    col = (120, 150, 215)  # light skin, OpenCV hue ~10, low-moderate saturation
    cv2.ellipse(img, (u, v), (38, 26), 20, 0, 360, col, -1)
    for k in range(4):
        cv2.ellipse(img, (u + 30 + 6 * k, v - 30 + 12 * k), (22, 6), 20 - 8 * k, 0, 360, col, -1)
