"""The camera agent's declaration (blackboard/manifest.py)."""

from pneurob.agents.camera.config import CameraConfig
from pneurob.blackboard.manifest import AgentManifest

MANIFEST = AgentManifest(
    name="camera",
    summary="VISCA pan/tilt head tracking the ball by hue (thesis ch. 4)",
    inputs=("motion/result",),
    outputs=("camera/reading", "camera/state", "camera/frame"),
    config="camera", config_type=CameraConfig,
    # 320x240 keeps the simulated renderer affordable on 2 cores; a real capture card can
    # take the camera table's own default of 640x480.
    config_default=lambda: CameraConfig(image_width=320, image_height=240),
    backends=("sim", "serial"), backend_key="camera.frame_source",
    segments=("daq",),  # the world's true pose, for the simulated frames only
    entry="pneurob.agents.camera.process",
)
