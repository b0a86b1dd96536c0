"""Frame sources behind one interface: OpenCV ``VideoCapture`` and the simulated renderer.

``read()`` returns a BGR uint8 frame or None when no frame came (device unplugged, end of a
file, a grab that failed); the caller reports that state instead of reusing an old frame.
"""

from __future__ import annotations

import time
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


class SharedFrameSource:
    """The simulated capture driver: frames the world renders into shared memory.

    It tells the frame server where the emulated head points (pan, tilt and, with zoom,
    the field of view) and returns a copy of the first frame rendered for that view, as a
    capture read blocks until the next frame; after ``wait_s`` (a starved machine) it
    returns the newest frame it has. None until the first frame. The segment layout lives
    with the simulator (``sim/frame_segment.py``).
    """

    wait_s = 0.5
    tolerance_rad = 1e-4

    def __init__(self, robot_id: str, pan_tilt: Callable[[], tuple[float, float]],
                 hfov_deg: Callable[[], float] | None = None) -> None:
        from pneurob.sim import frame_segment

        self._fs = frame_segment
        self.segment = frame_segment.attach_frames(robot_id)
        self.pan_tilt = pan_tilt
        self.hfov_deg = hfov_deg or (lambda: 0.0)
        self.last_pan_tilt: tuple[float, float] = (0.0, 0.0)
        self.requests = 0

    def read(self) -> np.ndarray | None:
        fs = self._fs
        pan, tilt = self.pan_tilt()
        self.last_pan_tilt = (pan, tilt)
        head = self.segment["head"]
        self.requests += 1
        head[fs.HEAD_PAN], head[fs.HEAD_TILT] = pan, tilt
        head[fs.HEAD_HFOV], head[fs.HEAD_COUNT] = self.hfov_deg(), self.requests
        head[fs.HEAD_VALID] = 1.0
        hfov = float(head[fs.HEAD_HFOV])
        deadline = time.monotonic() + self.wait_s
        snap = None
        while True:
            try:
                snap = self.segment.snapshot(("image", "meta"), timeout=0.2)
            except Exception:  # the writer held the lock too long: try again
                snap = None
            meta = None if snap is None else snap["meta"]
            if meta is not None and meta[fs.META_VALID] == 1.0 \
                    and abs(meta[fs.META_PAN] - pan) < self.tolerance_rad \
                    and abs(meta[fs.META_TILT] - tilt) < self.tolerance_rad \
                    and (hfov == 0.0 or abs(meta[fs.META_HFOV] - hfov) < 1e-3):
                break
            if time.monotonic() > deadline:
                break
            time.sleep(0.002)
        if snap is None or snap["meta"][fs.META_VALID] != 1.0:
            return None
        img = snap["image"]
        return img.reshape(img.shape[0], img.shape[1] // 3, 3)

    def close(self) -> None:
        pass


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
