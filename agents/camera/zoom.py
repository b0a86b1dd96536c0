"""Zoom optics and the zoom decision (thesis ch. 7 "Zooming target tracking", future work).

The EVI-D31's lens runs from 5.4 mm (48.8°) to 64.8 mm (4.3°) over the VISCA zoom positions
0000h..03FFh (appendix C). The focal length in pixels at a zoom position is the wide-end focal
length times the magnification there, so the tracker's angles and the distance model
d = a / (w/f) + b stay right at every zoom: both use f(zoom). The datasheet gives only the
two ends; between them the magnification is modelled as exponential in the position
(12^(z/03FFh)) unless measured pairs are configured (``zoom_table``).

The decision: zoom in when the locked ball is small and near the image centre, to a position
that makes it ``zoom_target_radius_frac`` of the image width; zoom out when it is large or
the track is lost, since the narrow view loses a moving ball and the search needs the wide one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import CameraConfig

ZOOM_WIDE, ZOOM_TELE = 0x000, 0x3FF


class ZoomError(ValueError):
    """A zoom table that cannot describe the lens."""


@dataclass(frozen=True)
class ZoomOptics:
    positions: tuple[float, ...]
    mags: tuple[float, ...]

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> ZoomOptics:
        if cfg.zoom_table:
            try:
                rows = [(float(p), float(m)) for p, m in cfg.zoom_table]
            except (TypeError, ValueError):
                raise ZoomError("rows must be [position, magnification] pairs") from None
            pos = [p for p, _ in rows]
            mag = [m for _, m in rows]
            if len(rows) < 2 or any(b <= a for a, b in zip(pos, pos[1:], strict=False)) \
                    or any(b < a for a, b in zip(mag, mag[1:], strict=False)) or mag[0] <= 0 \
                    or pos[0] != 0 or pos[-1] > ZOOM_TELE:
                raise ZoomError("positions must rise from 0 to at most 03FFh, magnifications "
                                "must be > 0 and not fall")
            return cls(tuple(pos), tuple(mag))
        # exponential model through the datasheet's ends, tabulated every 64 positions
        pos = [float(p) for p in range(0, ZOOM_TELE + 1, 64)] + [float(ZOOM_TELE)]
        mag = [cfg.zoom_max_mag ** (p / ZOOM_TELE) for p in pos]
        return cls(tuple(pos), tuple(mag))

    def magnification(self, position: float) -> float:
        p = min(max(position, self.positions[0]), self.positions[-1])
        # log-linear interpolation: exact for the exponential model
        return float(math.exp(np.interp(p, self.positions, np.log(self.mags))))

    def position_for(self, magnification: float) -> int:
        m = min(max(magnification, self.mags[0]), self.mags[-1])
        return int(round(float(np.interp(math.log(m), np.log(self.mags), self.positions))))

    def hfov_deg(self, wide_hfov_deg: float, position: float) -> float:
        half = math.tan(math.radians(wide_hfov_deg) / 2) / self.magnification(position)
        return math.degrees(2 * math.atan(half))


class ZoomController:
    """Chooses the zoom position from the locked ball's apparent size; None = no change."""

    def __init__(self, cfg: CameraConfig, optics: ZoomOptics | None = None) -> None:
        self.cfg = cfg
        self.optics = optics or ZoomOptics.from_config(cfg)

    def target(self, position: int, locked: bool, radius_px: float | None,
               offset_px: float | None, width_px: int, lost: bool) -> int | None:
        """``locked``: a steady lock (zooming in needs one); ``lost``: the track is going."""
        c = self.cfg
        if not c.zoom_enabled:
            return None
        if lost or radius_px is None:
            return ZOOM_WIDE if position > ZOOM_WIDE and lost else None
        frac = radius_px / width_px
        if frac > c.zoom_out_radius_frac and position > ZOOM_WIDE:
            want = self.optics.magnification(position) * c.zoom_target_radius_frac / frac
            return self.optics.position_for(want)
        if locked and frac < c.zoom_in_radius_frac and position < c.zoom_limit \
                and offset_px is not None and offset_px < c.zoom_centre_frac * width_px:
            want = self.optics.magnification(position) * c.zoom_target_radius_frac / frac
            return min(c.zoom_limit, self.optics.position_for(want))
        return None
