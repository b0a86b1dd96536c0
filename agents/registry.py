"""The one roster: every agent's manifest, in start order.

The supervisor starts what ``registry()`` lists, the configuration gets one table per
manifest, and ``pneurob keys``, the recorder, replay and the bus access rules read the keys
declared here. ``peers()`` are the bus users that are not supervised agents (the supervisor
itself and the operator's tools), declared the same way for the access rules.
"""

from __future__ import annotations

from pneurob.agents.camera.manifest import MANIFEST as CAMERA
from pneurob.agents.fusion.manifest import MANIFEST as FUSION
from pneurob.agents.motion.manifest import MANIFEST as MOTION
from pneurob.agents.planner.manifest import MANIFEST as PLANNER
from pneurob.agents.sonar.manifest import MANIFEST as SONAR
from pneurob.blackboard.manifest import HEARTBEAT_KEY, AgentManifest
from pneurob.sim.manifest import MANIFEST as WORLD

# Start order: the world stands in for hardware, motion owns the valves, then the sensors,
# then the agents that consume them.
_ROSTER: tuple[AgentManifest, ...] = (WORLD, MOTION, SONAR, CAMERA, FUSION, PLANNER)

_PEERS: tuple[AgentManifest, ...] = (
    AgentManifest(
        name="supervisor", summary="router, process table, e-stop latch, heartbeat",
        inputs=("supervisor/command", "operator/estop", *(f"{m.name}/health" for m in _ROSTER)),
        outputs=(HEARTBEAT_KEY, "supervisor/estop", "supervisor/cycle"),
        config="supervisor", config_type=None, backends=(),
        entry="pneurob.supervisor.cli", lifecycle_keys=False),
    AgentManifest(
        name="operator", summary="pneurob move and pneurob-supervisor release/down",
        inputs=("motion/result",),
        outputs=("operator/move", "operator/estop", "supervisor/command"),
        config=None, backends=(), entry="pneurob.cli.main", lifecycle_keys=False),
)


def registry() -> dict[str, AgentManifest]:
    """Every supervised agent's manifest by name, in start order."""
    return {m.name: m for m in _ROSTER}


def peers() -> dict[str, AgentManifest]:
    """The bus users that are not supervised agents: the supervisor and the operator tools."""
    return {m.name: m for m in _PEERS}


def published_keys() -> dict[str, str]:
    """Every key some agent or peer publishes, with the name of its publisher."""
    return {key: m.name for m in (*_ROSTER, *_PEERS) for key in m.outputs}
