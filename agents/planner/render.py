"""A picture of a solved field with a path on it (like thesis Fig. 59), drawn with OpenCV."""

from __future__ import annotations

import cv2
import numpy as np


def field_image(
    value: np.ndarray,
    blocked: np.ndarray,
    path: list[tuple[float, float]] | None = None,
    start: tuple[float, float] | None = None,
    goal: tuple[float, float] | None = None,
    log_scale: bool = True,
    min_side: int = 500,
    values_are_logs: bool = False,
) -> np.ndarray:
    """BGR image: the field on a log colour scale, obstacles black, path red.

    ``path``, ``start`` and ``goal`` are (row, col) in the array's cells (floats allowed).
    ``values_are_logs``: ``value`` is the log field of ``solve_log`` (-inf = no value).
    """
    v = value.astype(float)
    if values_are_logs:
        finite = v[(~blocked) & np.isfinite(v)]
        lo = float(finite.min()) if finite.size else -1.0
        norm = np.where(np.isfinite(v), (v - lo) / max(1e-12, -lo), 0.0) if lo < 0 \
            else np.zeros_like(v)
    elif log_scale:
        with np.errstate(divide="ignore"):
            lv = np.log10(np.maximum(v, 1e-300))
        finite = lv[(~blocked) & (v > 0)]
        lo = float(finite.min()) if finite.size else -1.0
        norm = (lv - lo) / max(1e-12, -lo) if lo < 0 else np.zeros_like(lv)
    else:
        free = v[~blocked]
        lo, hi = (float(free.min()), float(free.max())) if free.size else (0.0, 1.0)
        norm = (v - lo) / max(hi - lo, 1e-12)
    img = cv2.applyColorMap((np.clip(norm, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    img[blocked] = (0, 0, 0)
    k = max(1, int(np.ceil(min_side / max(v.shape))))
    img = cv2.resize(img, (v.shape[1] * k, v.shape[0] * k), interpolation=cv2.INTER_NEAREST)

    def px(p: tuple[float, float]) -> tuple[int, int]:
        return int(round((p[1] + 0.5) * k)), int(round((p[0] + 0.5) * k))

    if path and len(path) > 1:
        pts = np.array([px(p) for p in path], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, (0, 0, 255), max(1, k // 2), cv2.LINE_AA)
    if start is not None:
        cv2.circle(img, px(start), max(3, 2 * k), (255, 255, 255), -1)
    if goal is not None:
        cv2.drawMarker(img, px(goal), (0, 0, 255), cv2.MARKER_CROSS, max(8, 4 * k), 2)
    return img
