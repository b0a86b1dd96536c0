"""The simulated camera's frame buffer: a shared-memory segment between world and camera.

The world process renders what the emulated head sees (``sim/frame_server.py``) and writes
each frame here; the camera's simulated capture driver (``agents/camera/frames.py``)
writes where the head points and reads the newest frame, as a capture card's driver
reads its frame buffer. So the renderer runs outside the camera's tracking loop and only
when the pose, the head or the ball changed.

Arrays: ``image`` (height x width*3 BGR bytes); ``head`` written by the camera side:
pan, tilt (rad), horizontal field of view (deg, 0 = the configured one), request count,
valid flag; ``meta`` written by the world: pan, tilt, field of view the frame was
rendered with, frame number, the robot pose x, y, theta, valid flag.
"""

from __future__ import annotations

import numpy as np

from pneurob.blackboard import shm

KIND_FRAMES = 3
FRAME_ARRAYS = (
    shm.ArraySpec("image", "<u1", True),
    shm.ArraySpec("head", "<f8", False, 8),
    shm.ArraySpec("meta", "<f8", False, 8),
)
HEAD_PAN, HEAD_TILT, HEAD_HFOV, HEAD_COUNT, HEAD_VALID = range(5)
META_PAN, META_TILT, META_HFOV, META_FRAME, META_X, META_Y, META_TH, META_VALID = range(8)


def frame_segment_name(robot_id: str) -> str:
    return shm.segment_name(robot_id, "frames")


def create_frames(robot_id: str, height: int, width: int) -> shm.Segment:
    return shm.create_segment(frame_segment_name(robot_id), KIND_FRAMES, FRAME_ARRAYS,
                              height, width * 3)


def attach_frames(robot_id: str) -> shm.Segment:
    return shm.attach_segment(frame_segment_name(robot_id), KIND_FRAMES, FRAME_ARRAYS)


def frames_exist(robot_id: str) -> bool:
    return (shm.SHM_DIR / frame_segment_name(robot_id)).exists()


def image_view(segment: shm.Segment) -> np.ndarray:
    """The image array as (height, width, 3)."""
    img = segment["image"]
    return img.reshape(img.shape[0], img.shape[1] // 3, 3)
