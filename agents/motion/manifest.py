"""The motion agent's declaration (blackboard/manifest.py)."""

from pneurob.agents.motion.config import MotionConfig
from pneurob.blackboard.manifest import AgentManifest

MANIFEST = AgentManifest(
    name="motion",
    summary="valve phases of one move at a time, the bumper reflex inside (thesis ch. 3)",
    # operator/estop: e-stop requests, obeyed at once (the supervisor's latch follows)
    inputs=("planner/move", "operator/move", "supervisor/estop", "operator/estop"),
    outputs=("motion/state", "motion/result"),
    config="motion", config_type=MotionConfig,
    backends=("sim", "nidaqmx"), backend_key="motion.daq.backend",
    segments=("daq",),  # the simulated board, when motion.daq.backend = "sim"
    entry="pneurob.agents.motion.process",
    nice=-10,  # the reflex and the e-stop must not wait behind the image work
)
