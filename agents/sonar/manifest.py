"""The sonar agent's declaration (blackboard/manifest.py)."""

from pneurob.agents.sonar.config import SonarConfig
from pneurob.blackboard.manifest import AgentManifest

MANIFEST = AgentManifest(
    name="sonar",
    summary="two Polaroid 6500 pings as one abstract sensor (thesis Fig. 26)",
    inputs=("motion/state", "motion/result", "supervisor/cycle"),
    outputs=("sonar/raw", "sonar/reading"),
    config="sonar", config_type=SonarConfig,
    backends=("sim", "nidaqmx"), backend_key="sonar.backend",
    segments=("daq",),  # the world's true pose, for the simulated echoes only
    entry="pneurob.agents.sonar.process",
)
