"""Configuration of the sonar agent (the [sonar] table of pneurob.toml).

Sensor index convention (blackboard.schemas.SonarPing): 0 = left, 1 = right.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Literal

import msgspec

from .errors import SonarConfigError


class SonarConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Every field has a default; the comment cites the thesis section it comes from."""

    enabled: bool = True
    backend: Literal["sim", "nidaqmx"] = "sim"  # DESIGN.md §4: simulated is the default
    # When the agent measures: "stationary" = back to back while the robot stands still
    # (readings that overlap a move are dropped; thesis Fig. 8 measures between moves),
    # "cycle" = once per supervisor/cycle tick, "continuous" = back to back always.
    mode: Literal["stationary", "cycle", "continuous"] = "stationary"
    # "stationary": one measurement per stand-still (the thesis measured between moves,
    # Fig. 8), repeated after this many nominal seconds standing still (0 = never), and
    # again at once when a reading failed (a DAQ fault, or the robot moved during it)
    still_repeat_s: float = 10.0

    # --- statistical procedure (thesis Fig. 26, ch. 4 "Programming issues") ---------------
    # The thesis gives no counts, only that they were lowered from the test stage for speed.
    pings_per_series: int = 3  # pings per sensor whose mean enters one triangulation
    initial_rounds: int = 4  # triangulations before mean and sigma are first computed
    further_rounds: int = 4  # triangulations filtered by the [x - 3 sigma, x + 3 sigma] gate
    gate_sigmas: float = 3.0  # width of the acceptance gate (Fig. 26)
    # "first the right sensor ..., then the left" (Fig. 26)
    fire_order: list[int] = msgspec.field(default_factory=lambda: [1, 0])

    # --- ranging module timing (thesis ch. 4 "Sensor control", appendix B) ------------------
    recycle_s: float = 0.050  # 50 ms between pings (63 ms estimate, 50 ms implemented)
    timeout_s: float = 0.065  # 2 * 10.7 m / c = 63 ms: no echo after this is "no echo"
    min_range_m: float = 0.40  # accepted readings 40 cm ... 10 m (Fig. 26 bullet 1)
    max_range_m: float = 10.0

    # --- speed of sound (ch. 4 "Influencing factors"; DESIGN.md §6: gamma = 1.4) ------------
    temperature_k: float = 293.0  # air temperature used for c
    reference_temperature_k: float = 293.0  # calibration reference (ch. 4)
    gamma: float = 1.4  # ratio of specific heats of air
    gas_constant: float = 287.0  # J/(kg K), specific gas constant of air
    speed_factor: float = 1.0  # "small adaptations to the speed of sound", calibrated at 3 m

    # --- linear correction of each range (Fig. 29): d = slope * d_measured + offset -------
    calib_slope: float = 1.0
    calib_offset_m: float = 0.0

    # --- triangulation and fusion of the pair (ch. 4 "Medium level sensor fusion") ---------
    # The arcs only intersect when |r1 - r2| <= baseline; a smaller value also treats
    # geometrically possible but implausibly large angles as "different objects".
    different_objects_diff_m: float = 0.16
    different_objects_angle_deg: float = 4.0  # +-4 deg towards the sensor that saw it (Fig. 27)
    # no angle information when the sensors see different objects: sigma of at least the
    # +-4 deg rule's own bound, so fusion does not trust the arbitrary angle (Fig. 27)
    different_objects_sigma_angle_deg: float = 4.0
    max_trusted_angle_deg: float = 7.0  # |angle| above this is not physically possible (Fig. 31)
    min_sigma_distance_m: float = 0.001  # floor so that a valid reading always has sigma > 0
    min_sigma_angle_deg: float = 0.05

    # --- nidaqmx backend (ch. 4 "Realisation": DAQ counter at 20 MHz, digital lines) --------
    # INIT of left, right
    init_lines: list[str] = msgspec.field(
        default_factory=lambda: ["Dev1/port0/line0", "Dev1/port0/line1"]
    )
    # two-edge separation counter per sensor
    counters: list[str] = msgspec.field(default_factory=lambda: ["Dev1/ctr0", "Dev1/ctr1"])
    # INIT wired back to a PFI input
    init_terminals: list[str] = msgspec.field(default_factory=lambda: ["/Dev1/PFI0", "/Dev1/PFI1"])
    # ECHO outputs
    echo_terminals: list[str] = msgspec.field(default_factory=lambda: ["/Dev1/PFI2", "/Dev1/PFI3"])
    echo_di_lines: list[str] = []  # optional: ECHO also on DI lines to detect a stuck line
    min_echo_s: float = 0.0001  # counter range lower bound

    # --- simulated backend -------------------------------------------------------------------
    sim_seed: int = 0

    def validate(self) -> SonarConfig:
        """Check the values msgspec cannot (finite, ranges, list lengths); return self."""
        if not math.isfinite(self.still_repeat_s) or self.still_repeat_s < 0:
            raise SonarConfigError(f"[sonar].still_repeat_s: must be >= 0, got {self.still_repeat_s}")
        for name in ("recycle_s", "timeout_s", "min_range_m", "max_range_m", "temperature_k",
                     "reference_temperature_k", "gamma", "gas_constant", "speed_factor",
                     "calib_slope", "calib_offset_m", "different_objects_diff_m",
                     "different_objects_angle_deg", "different_objects_sigma_angle_deg",
                     "gate_sigmas", "min_sigma_distance_m", "min_sigma_angle_deg"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise SonarConfigError(f"[sonar].{name}: must be a finite number, got {value!r}")
        for name in ("recycle_s", "timeout_s", "temperature_k", "reference_temperature_k",
                     "gamma", "gas_constant", "speed_factor", "calib_slope", "gate_sigmas",
                     "min_sigma_distance_m", "min_sigma_angle_deg"):
            if getattr(self, name) <= 0:
                raise SonarConfigError(f"[sonar].{name}: must be > 0, got {getattr(self, name)}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise SonarConfigError("[sonar]: need 0 <= min_range_m < max_range_m")
        for name in ("pings_per_series", "initial_rounds"):
            if getattr(self, name) < 1:
                raise SonarConfigError(f"[sonar].{name}: must be >= 1")
        if self.further_rounds < 0:
            raise SonarConfigError("[sonar].further_rounds: must be >= 0")
        if sorted(self.fire_order) != [0, 1]:
            raise SonarConfigError("[sonar].fire_order: must list sensors 0 and 1 once each")
        for name in ("init_lines", "counters", "init_terminals", "echo_terminals"):
            if len(getattr(self, name)) != 2:
                raise SonarConfigError(f"[sonar].{name}: need one entry per sensor (2)")
        if self.echo_di_lines and len(self.echo_di_lines) != 2:
            raise SonarConfigError("[sonar].echo_di_lines: empty or one line per sensor (2)")
        return self


def config_from_table(table: dict) -> SonarConfig:
    """Build and validate a SonarConfig from a parsed ``[sonar]`` table."""
    try:
        config = msgspec.convert(table, SonarConfig)
    except msgspec.ValidationError as exc:
        raise SonarConfigError(f"[sonar]: {exc}") from None
    return config.validate()


def load_config(path: str | Path) -> SonarConfig:
    """Read the ``[sonar]`` table of a TOML file (missing table: all defaults)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise SonarConfigError(f"cannot read {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SonarConfigError(f"{path}: not valid TOML: {exc}") from None
    table = data.get("sonar", {})
    if not isinstance(table, dict):
        raise SonarConfigError(f"{path}: [sonar] must be a table")
    return config_from_table(table)
