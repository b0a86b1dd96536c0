"""pneurob's own viewer channels: the thesis display's tables and plot series (ch. 8, Fig. 63).

Foxglove's Table, Plot and State Transitions panels read any JSON channel; these flat shapes
make the shipped layout's paths short (``/viz/fused.target_distance``) and put angles in
degrees for people. They are derived from project keys and never published on the bus.
"""

from __future__ import annotations

import msgspec


class ReadingRow(msgspec.Struct, kw_only=True):
    """One abstract sensor or fused output: the thesis's four numbers (d, σd, a, σa)."""

    sensor: str
    valid: bool
    status: str = ""
    distance_m: float | None = None
    sigma_distance_m: float | None = None
    angle_deg: float | None = None
    sigma_angle_deg: float | None = None
    age_s: float | None = None


class WeightRow(msgspec.Struct, kw_only=True):
    """The fuzzy weights K behind one fused quantity, per source (docs/fusion.md)."""

    quantity: str
    sonar: float = 0.0
    camera: float = 0.0
    predicted_target: float = 0.0
    predicted_obstacle: float = 0.0


class ReadingsTable(msgspec.Struct, kw_only=True):
    stamp: float
    rows: list[ReadingRow]
    weights: list[WeightRow] = []
    gate: dict[str, bool] = {}


class FusedSeries(msgspec.Struct, kw_only=True):
    """One point per fusion estimate for the distance and σ plots (None when invalid)."""

    stamp: float
    target_distance: float | None = None
    target_sigma_distance: float | None = None
    target_angle_deg: float | None = None
    target_sigma_angle_deg: float | None = None
    obstacle_distance: float | None = None
    obstacle_sigma_distance: float | None = None
    obstacle_angle_deg: float | None = None
    obstacle_sigma_angle_deg: float | None = None


class Behaviour(msgspec.Struct, kw_only=True):
    """What the robot decided and does (thesis Fig. 63: behaviour and control action)."""

    stamp: float
    planner: str = ""
    behaviour: str = ""
    best_sequence: str = ""
    motion: str = ""
    move: str = ""
    camera: str = ""
    estop: bool = False
    pose_x: float = 0.0
    pose_y: float = 0.0
    pose_theta_deg: float = 0.0


class AgentRow(msgspec.Struct, kw_only=True):
    agent: str
    pid: int | None = None
    state: str = ""
    restarts: int = 0
    health: str = ""
    last_error: str = ""


class AgentTable(msgspec.Struct, kw_only=True):
    """The supervisor's process table, as ``pneurob-supervisor status`` prints it."""

    stamp: float
    supervisor: str = ""
    estop: bool = False
    estop_reason: str = ""
    agents: list[AgentRow] = []


TABLE_SCHEMAS: dict[str, type[msgspec.Struct]] = {
    "pneurob.ReadingsTable": ReadingsTable,
    "pneurob.FusedSeries": FusedSeries,
    "pneurob.Behaviour": Behaviour,
    "pneurob.AgentTable": AgentTable,
}
