"""The planner agent's declaration (blackboard/manifest.py)."""

from pneurob.agents.planner.config import PlannerConfig
from pneurob.blackboard.manifest import AgentManifest

MANIFEST = AgentManifest(
    name="planner",
    summary="harmonic potential field on the shared grid, one move at a time (thesis ch. 6)",
    inputs=("fusion/estimate", "motion/result"),
    outputs=("planner/state", "planner/move", "planner/map"),
    config="planner", config_type=PlannerConfig,
    backends=(),
    segments=("grid",),
    entry="pneurob.agents.planner.process",
)
