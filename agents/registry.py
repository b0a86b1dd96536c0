"""The agents' declared keys, for the bus access rules (stand-in until the manifests land:
the architecture branch's ``pneurob.agents.registry`` replaces this file)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AgentManifest:
    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


_LIFE_IN = ("supervisor/heartbeat",)

_ROSTER = (
    AgentManifest("world", _LIFE_IN, ("sim/truth", "world/health")),
    AgentManifest("motion", (*_LIFE_IN, "planner/move", "operator/move", "supervisor/estop",
                             "operator/estop"), ("motion/state", "motion/result", "motion/health")),
    AgentManifest("sonar", (*_LIFE_IN, "motion/state", "motion/result", "supervisor/cycle"),
                  ("sonar/raw", "sonar/reading", "sonar/health")),
    AgentManifest("camera", (*_LIFE_IN, "motion/result"),
                  ("camera/reading", "camera/state", "camera/frame", "camera/health")),
    AgentManifest("fusion", (*_LIFE_IN, "sonar/reading", "camera/reading", "motion/result",
                             "motion/state"), ("fusion/estimate", "fusion/health")),
    AgentManifest("planner", (*_LIFE_IN, "fusion/estimate", "motion/result"),
                  ("planner/state", "planner/move", "planner/map", "planner/health")),
)


def registry() -> dict[str, AgentManifest]:
    return {m.name: m for m in _ROSTER}
