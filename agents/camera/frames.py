"""Frame sources behind one interface: OpenCV ``VideoCapture`` and the simulated renderer.

``read()`` returns a BGR uint8 frame or None when no frame came (device unplugged, end of a
file, a grab that failed); the caller reports that state instead of reusing an old frame.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import cv2
import numpy as np


class FrameSourceError(RuntimeError):
    """A frame source that cannot be opened; the message names it."""


class FrameSource(Protocol):
    def read(self) -> np.ndarray | None: ...

    def close(self) -> None: ...


def parse_source(spec: str | int) -> str | int:
    """"sim" stays, a plain number is a device index, anything else a file path or URL."""
    if isinstance(spec, int):
        return spec
    s = str(spec).strip()
    return int(s) if s.isdigit() else s


class OpenCVSource:
    """A camera device (index), a video file or a stream URL through ``cv2.VideoCapture``."""

    def __init__(self, spec: str | int, width: int | None = None,
                 height: int | None = None) -> None:
        self.spec = parse_source(spec)
        self.cap = cv2.VideoCapture(self.spec)
        if not self.cap.isOpened():
            self.cap.release()
            raise FrameSourceError(f"cannot open video source {spec!r}")
        if isinstance(self.spec, int) and width and height:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self.frames_read = 0

    def read(self) -> np.ndarray | None:
        if self.cap is None:
            return None
        ok, frame = self.cap.read()
        if not ok or frame is None or frame.ndim != 3:
            return None
        self.frames_read += 1
        return frame

    @property
    def fps(self) -> float:
        return float(self.cap.get(cv2.CAP_PROP_FPS)) if self.cap is not None else 0.0

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None

    def __enter__(self) -> OpenCVSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimSource:
    """Renders what the emulated head sees: pose from the world, pan/tilt from the emulator."""

    def __init__(self, renderer, pose: Callable[[], tuple[float, float, float]],
                 pan_tilt: Callable[[], tuple[float, float]],
                 hfov: Callable[[], float] | None = None) -> None:
        self.renderer = renderer
        self.pose = pose
        self.pan_tilt = pan_tilt
        self.hfov = hfov  # the zoom lens's horizontal field of view now (degrees)
        self.last_pan_tilt: tuple[float, float] = (0.0, 0.0)

    def read(self) -> np.ndarray | None:
        pan, tilt = self.pan_tilt()
        self.last_pan_tilt = (pan, tilt)
        fov = self.hfov() if self.hfov is not None else None
        return self.renderer.render(self.pose(), pan, tilt, fov)

    def close(self) -> None:
        pass
