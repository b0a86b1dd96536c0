"""The fusion agent's declaration (blackboard/manifest.py)."""

from pneurob.agents.fusion.config import FusionConfig
from pneurob.blackboard.manifest import AgentManifest

MANIFEST = AgentManifest(
    name="fusion",
    summary="fuzzy fusion of sonar, camera and two prediction sensors (thesis ch. 5)",
    inputs=("sonar/reading", "camera/reading", "motion/result", "motion/state"),
    outputs=("fusion/estimate",),
    config="fusion", config_type=FusionConfig,
    backends=(),
    entry="pneurob.agents.fusion.process",
)
