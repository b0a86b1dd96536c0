"""Configuration of the fusion agent (the [fusion] table of pneurob.toml)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import msgspec

from pneurob.blackboard.config import NonNegative, Positive, Table, int_between
from pneurob.blackboard.robot import RobotGeometry

RULES_DIR = Path(__file__).with_name("rules")


class FusionConfig(Table):
    """Every field has a default; cite the thesis section a constant comes from."""

    enabled: bool = True
    # Rule bases, one per fused quantity (ch. 5 "The rulebase": ~4x16 rules). Empty string =
    # the shipped default in agents/fusion/rules/<name>.toml. Relative paths are taken as is.
    target_distance_rules: str = ""
    target_angle_rules: str = ""
    obstacle_distance_rules: str = ""
    obstacle_angle_rules: str = ""
    # "sum" is the thesis's deliberate deviation (ch. 5 "Implementation", Fig. 52); "max" is
    # classical Max-Min. Overrides the rule files' own setting; any other value is refused
    # when the configuration loads.
    aggregation: Literal["sum", "max"] = "sum"
    # Points on each output (weight) universe for aggregation and COG; the thesis has a
    # K_Precision parameter (ch. 5 "Programming issues") without a value. 201 → 0.005 steps.
    resolution: int_between(3, 100001) = 201
    # A reading older than this at estimate time is treated as missing (not in the thesis:
    # its loop is synchronous; here the camera publishes on its own clock).
    max_reading_age_s: Positive = 3.0
    # A sonar reading taken since the last move describes the present frame as long as the
    # robot stands still; it is held this long (nominal s) so the estimates between two sonar
    # series (several seconds of pings, ch. 4 "Sensor control") still carry the echo.
    # Readings taken before or during a move are always dropped.
    sonar_hold_s: Positive = 30.0
    # Real seconds an input is held so that inputs are handled in source-stamp order
    # (agents/fusion/process.py): longer than from an input's source stamp to its arrival
    # (the source's own work after the measurement, a few ms of tracking for the camera,
    # then the bus), short beside the thesis's ~10 s think time (ch. 8).
    reorder_window_s: Positive = 0.1
    # The sonar's echo comes from the ball's near surface, the camera measures to its
    # centre: the sonar is moved this far on before it is compared with or fused into the
    # target (the red basketball, thesis ch. 1: 24 cm across).
    target_radius_m: NonNegative = 0.12
    # Explicit accuracy bounds [x - kσ, x + kσ] (ch. 5 "The benefit of using explicit
    # accuracy bounds": k = 3).
    gate_sigma_factor: Positive = 3.0
    # Prediction σ per move (ch. 4 "Mathematical sensors": an overall 2 cm after stifling
    # the turning valves), growing by this much for each further move without a sighting
    # (our choice; the thesis keeps it fixed).
    prediction_sigma_m: Positive = 0.02
    prediction_sigma_growth_m: NonNegative = 0.01
    # Smallest angular σ a prediction carries (deg): turning slip (our choice, not printed).
    prediction_sigma_angle_min_deg: Positive = 0.5
    # A prediction whose distance σ exceeds this is dropped: the memory is worthless.
    max_prediction_sigma_m: Positive = 0.5
    # The sonar can only see objects within about this bearing (ch. 4 Fig. 31/Fig. 25:
    # readings above 7° must be mistrusted); used to tell whether the sonar could be on the
    # target the camera reports, and whether it should have seen a predicted obstacle.
    sonar_max_angle_deg: Positive = 7.0
    # A sonar series whose distance σ exceeds this measured no one object: its fixes fell
    # on two (one sensor's echo came and went, thesis Fig. 27), and its mean lies between
    # them. It is no target distance, only an obstacle reading with its σ. Ours: such a
    # series (0.43 m and 1.05 m fixes, mean 0.88 m, σ 0.29 m) outweighed the camera's 0.63 m
    # and the robot stepped into the ball (fault campaign, docs/reliability.md).
    sonar_target_max_sigma_m: Positive = 0.10
    # The pair reads anything nearer than its 40 cm blanking as about that far (thesis
    # Table 1: close objects, the sonar fails); a reading within this of the sonar board
    # (``geometry.sonar_offset_m`` ahead of the reference point; 0.40 m + 5 cm, measured on
    # the simulated pair, as planner.sonar_near_m) may come from anything nearer: no target
    # distance, only an obstacle reading. Ours: such a reading put the ball 9 cm too far
    # while the camera was starved, and the robot stepped into it (docs/reliability.md).
    sonar_blanking_edge_m: Positive = 0.45
    # Robot moves (step 23 cm, turn 16°, ch. 2) used by the prediction sensors.
    geometry: RobotGeometry = msgspec.field(default_factory=RobotGeometry)

    def rule_path(self, name: str) -> Path:
        """The rule file for one quantity: the configured path or the shipped default."""
        value = getattr(self, f"{name}_rules")
        return Path(value) if value else RULES_DIR / f"{name}.toml"
