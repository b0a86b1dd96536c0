"""The planner's map for viewers: colours as ``pneurob plan`` draws a field, and the
foxglove.Grid that carries them with the raw uint8 layers."""

from __future__ import annotations

import cv2
import numpy as np

from pneurob.blackboard.schemas import PlannerMap
from pneurob.viz import messages as fx


def map_colours(m: PlannerMap) -> np.ndarray:
    """(H, W, 4) RGBA of a planner map: the log-scaled potential through viridis, stretched
    over the free cells as ``pneurob plan`` draws a field, blocked cells black."""
    potential = np.frombuffer(m.potential, np.uint8).reshape(m.height, m.width).astype(float)
    occupancy = np.frombuffer(m.occupancy, np.uint8).reshape(m.height, m.width)
    blocked = occupancy == 255
    free = potential[(~blocked) & (potential > 0)]
    lo = float(free.min()) if free.size else 0.0
    hi = float(free.max()) if free.size else 255.0
    norm = np.clip((potential - lo) / max(hi - lo, 1.0), 0.0, 1.0)
    bgr = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    rgba = np.dstack([bgr[..., ::-1], np.full(potential.shape, 255, np.uint8)])
    rgba[blocked] = (0, 0, 0, 255)
    return rgba


def grid_message(m: PlannerMap, stamp: float, frame_id: str) -> dict:
    """A foxglove.Grid: ``red green blue alpha`` (shown with colour mode rgba-fields), then the
    planner's own ``potential`` and ``occupancy`` bytes for colour maps of one's own."""
    potential = np.frombuffer(m.potential, np.uint8).reshape(m.height, m.width)
    occupancy = np.frombuffer(m.occupancy, np.uint8).reshape(m.height, m.width)
    cells = np.dstack([map_colours(m), potential, occupancy]).astype(np.uint8)
    fields = [("red", fx.UINT8), ("green", fx.UINT8), ("blue", fx.UINT8), ("alpha", fx.UINT8),
              ("potential", fx.UINT8), ("occupancy", fx.UINT8)]
    return fx.grid(stamp, frame_id, (m.origin_x, m.origin_y), m.resolution, m.width, fields,
                   cells.tobytes())
