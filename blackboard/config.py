"""One configuration file, ``pneurob.toml``, validated at start.

The complete default ships in the package (``blackboard/pneurob.toml``); a user file only
needs the keys it changes. Unknown keys and wrong types fail with one line naming the key
(``ConfigError``), never a traceback. Each agent owns its own table's schema in
``agents/<agent>/config.py``; this module composes them.
"""

from __future__ import annotations

import copy
import ipaddress
import math
import re
import tomllib
from pathlib import Path
from typing import Literal

import msgspec

from pneurob.agents.camera.config import CameraConfig
from pneurob.agents.fusion.config import FusionConfig
from pneurob.agents.planner.config import PlannerConfig
from pneurob.agents.sonar.config import SonarConfig
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.session import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_ROBOT_ID


class ConfigError(ValueError):
    """A configuration problem, phrased as one line naming the key."""


class _Table(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    pass


class TlsConfig(_Table):
    """Mutual TLS for every link (docs/security.md): all five PEM files, or none."""

    ca: str = ""  # the CA that signs both certificates below; each end verifies the other
    router_certificate: str = ""  # the supervisor's router (its name/IP in subjectAltName)
    router_key: str = ""
    client_certificate: str = ""  # agents and tools
    client_key: str = ""

    @property
    def enabled(self) -> bool:
        return bool(self.ca)

    def files(self) -> dict[str, str]:
        return {name: getattr(self, name) for name in self.__struct_fields__}


class BusConfig(_Table):
    robot_id: str = DEFAULT_ROBOT_ID
    # The supervisor's router listens here. Loopback unless [bus.tls] is configured: a
    # listener another machine can reach must authenticate both ends (docs/security.md).
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    connect_timeout_s: float = 5.0
    # Every session authenticates to the router with per-run credentials that `up` writes
    # under this directory (owner-only files), and the router allows each identity only
    # what its manifest declares (docs/security.md). Off only for tests that play a
    # compromised agent publishing on any key.
    auth: bool = True
    credentials_dir: str = "run/credentials"
    tls: TlsConfig = msgspec.field(default_factory=TlsConfig)


class ClockConfig(_Table):
    time_scale: float = 1.0  # >1 runs the simulated robot faster than real time


class AgentSpec(_Table):
    enabled: bool = True
    # OTP restart types: permanent always, transient after an abnormal exit, temporary never
    restart: Literal["permanent", "transient", "temporary"] = "permanent"
    # Scheduling priority (nice, -20..19) the supervisor gives the process, best effort: a
    # negative value needs root or CAP_SYS_NICE and is skipped with a warning otherwise.
    nice: int = 0


# The bumper reflex and the e-stop must not wait behind the camera's image processing on a
# loaded PC; the simulated world stands in for hardware, so it comes next.
_NICE = {"motion": -10, "world": -5}


def _default_agents() -> dict[str, AgentSpec]:
    return {name: AgentSpec(nice=_NICE.get(name, 0))
            for name in ("world", "motion", "sonar", "camera", "fusion", "planner")}


class SupervisorConfig(_Table):
    heartbeat_period_s: float = 0.1
    hang_timeout_s: float = 0.6  # a stopped agent silent this long is hung (issue: <= 1 s)
    unresponsive_s: float = 5.0  # a running but silent agent (stuck, or starved) gets this long
    start_timeout_s: float = 30.0  # per agent, real seconds (numba caches compile on first run)
    restart_intensity: int = 5  # more than this many restarts ...
    restart_period_s: float = 10.0  # ... within this many seconds escalates (OTP MaxR / MaxT)
    backoff_s: float = 0.05  # first restart delay, doubled per quick repeat
    backoff_max_s: float = 0.4
    grace_s: float = 3.0  # SIGTERM grace before SIGKILL on shutdown
    cycle_period_s: float = 0.0  # >0: publish supervisor/cycle ticks at this nominal period
    nice: int = -5  # the supervisor's own priority: it carries the router (best effort)
    agents: dict[str, AgentSpec] = msgspec.field(default_factory=_default_agents)


class DaqConfig(_Table):
    backend: Literal["sim", "nidaqmx"] = "sim"
    device: str = "Dev1"  # NI PCI-6025E (thesis ch. 2)
    valve_lines: list[str] = msgspec.field(
        default_factory=lambda: [f"Dev1/port0/line{i}" for i in range(4)]
    )  # V1-V4, cable lines 21-24 (thesis Fig. 3)
    bumper_line: str = "Dev1/port0/line4"  # BS, cable line 25 (thesis Fig. 3)
    bumper_active_high: bool = True
    # Hardware watchdog on the valve lines: if the motion agent's loop stops feeding it for
    # this long (a stopped or stuck process), the board drives the valves low (safe) by
    # itself, long before the supervisor's hang verdict (docs/security.md).
    watchdog_timeout_s: float = 0.1


class ValvePhase(_Table):
    name: str
    valves: list[int]  # valve numbers (1-4) open during this phase
    duration_s: float
    collision_possible: bool = False  # can the front bumper meet something in this phase?
    drive: bool = False  # the phase that displaces the robot (the reflex undoes it)


def _phases(drive_valves: list[int], collision: bool) -> list[ValvePhase]:
    # About 2 s of valve time per move (thesis ch. 6): lift, drive the slider, lower, settle.
    return [
        ValvePhase(name="lift", valves=[1], duration_s=0.3),
        ValvePhase(name="drive", valves=[1, *drive_valves], duration_s=1.2,
                   collision_possible=collision, drive=True),
        ValvePhase(name="lower", valves=[], duration_s=0.3),
        ValvePhase(name="settle", valves=[], duration_s=0.2),
    ]


def _default_moves() -> dict[str, list[ValvePhase]]:
    # V1 lifts the feet, V2/V3 drive the slider one way or the other, V4 switches the slider
    # from translation to rotation. A backward step cannot touch the front bumper.
    return {
        "forward": _phases([2], True),
        "backward": _phases([3], False),
        "left": _phases([2, 4], True),
        "right": _phases([3, 4], True),
    }


class MotionConfig(_Table):
    poll_hz: float = 1000.0  # bumper and e-stop poll rate during every phase (issue: >= 1 kHz)
    deadman_s: float = 0.5  # no supervisor heartbeat this long -> stop (ros2 cmd_vel_timeout)
    recovery_steps: int = 3  # steps back after a real collision (thesis ch. 3)
    max_queue: int = 8
    reverse_pairs: list[list[int]] = msgspec.field(default_factory=lambda: [[2, 3]])  # undo = swap
    moves: dict[str, list[ValvePhase]] = msgspec.field(default_factory=_default_moves)


class WorldConfig(_Table):
    scenario: str = "thesis-room"
    seed: int = 1
    slip_sigma_m: float = 0.02  # dead-reckoning slip, about 2 cm sigma (thesis ch. 4)
    slip_sigma_deg: float = 0.5
    physics_hz: float = 500.0  # real-time integration rate of the mechanics
    truth_hz: float = 20.0


class LogConfig(_Table):
    level: str = "info"
    dir: str = "run/logs"


class Config(_Table):
    bus: BusConfig = msgspec.field(default_factory=BusConfig)
    clock: ClockConfig = msgspec.field(default_factory=ClockConfig)
    supervisor: SupervisorConfig = msgspec.field(default_factory=SupervisorConfig)
    robot: RobotGeometry = msgspec.field(default_factory=RobotGeometry)
    daq: DaqConfig = msgspec.field(default_factory=DaqConfig)
    motion: MotionConfig = msgspec.field(default_factory=MotionConfig)
    world: WorldConfig = msgspec.field(default_factory=WorldConfig)
    log: LogConfig = msgspec.field(default_factory=LogConfig)
    sonar: SonarConfig = msgspec.field(default_factory=SonarConfig)
    # 320x240 keeps the simulated renderer affordable on 2 cores; a real capture card can
    # take the camera module's own default of 640x480.
    camera: CameraConfig = msgspec.field(
        default_factory=lambda: CameraConfig(image_width=320, image_height=240))
    fusion: FusionConfig = msgspec.field(default_factory=FusionConfig)
    planner: PlannerConfig = msgspec.field(default_factory=PlannerConfig)


_ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def merge_tables(base: dict, override: dict) -> dict:
    """Overlay one TOML table on another: sub-tables merge, everything else replaces."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_tables(merged[key], value)
        else:
            merged[key] = value
    return merged


def _phrase(exc: msgspec.ValidationError, source: str) -> str:
    """Turn msgspec's message into 'source: key.path: problem'."""
    text = str(exc)
    match = re.match(r"(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", text)
    msg, path = (match.group("msg"), match.group("path") or "") if match else (text, "")
    unknown = re.match(r"Object contains unknown field `(?P<f>[^`]+)`", msg)
    path = path.lstrip(".")
    path = re.sub(r"\[(\d+)\]", r"[\1]", path)
    if unknown:
        key = f"{path}.{unknown.group('f')}" if path else unknown.group("f")
        return f"{source}: unknown key {key!r}"
    return f"{source}: {path or '(top level)'}: {msg}"


def _name_dict_keys(merged: dict, exc: msgspec.ValidationError) -> msgspec.ValidationError:
    """msgspec writes a dict key in an error path as ``[...]``: find the key and put it in.

    Each entry of the dict is converted alone; the one that fails names the key. Only runs
    on the error path, so the cost does not matter.
    """
    text = str(exc)
    match = re.search(r" - at `\$(?P<path>[^`]*)`$", text)
    if not match or "[...]" not in match.group("path"):
        return exc
    path = match.group("path")
    head = path.partition("[...]")[0]
    parent: object = merged
    for part in re.findall(r"\.(\w+)|\[(\d+)\]", head):
        parent = parent[part[0]] if part[0] else parent[int(part[1])]  # type: ignore[index]
    if not isinstance(parent, dict):
        return exc
    for key in list(parent):
        trial = copy.deepcopy(merged)
        target: object = trial
        for part in re.findall(r"\.(\w+)|\[(\d+)\]", head):
            target = target[part[0]] if part[0] else target[int(part[1])]  # type: ignore[index]
        for other in list(target):  # type: ignore[union-attr]
            if other != key:
                del target[other]  # type: ignore[union-attr]
        try:
            msgspec.convert(trial, Config)
        except msgspec.ValidationError as narrowed:
            named = str(narrowed).replace(f"{head}[...]", f"{head}.{key}", 1)
            return _name_dict_keys(trial, msgspec.ValidationError(named))
    return exc


def config_from_dict(data: dict, source: str = "pneurob.toml") -> Config:
    defaults = msgspec.to_builtins(Config())
    merged = merge_tables(defaults, data)
    try:
        config = msgspec.convert(merged, Config)
    except msgspec.ValidationError as exc:
        raise ConfigError(_phrase(_name_dict_keys(merged, exc), source)) from None
    validate(config, source)
    return config


def load_config(
    path: str | Path | None = None,
    *,
    robot_id: str | None = None,
    port: int | None = None,
    time_scale: float | None = None,
) -> Config:
    """Load the default configuration, overlay a user file, then command-line overrides."""
    data: dict = {}
    source = "pneurob.toml (default)"
    if path is not None:
        source = str(path)
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as exc:
            raise ConfigError(f"{source}: cannot read: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    bus = data.setdefault("bus", {}) if isinstance(data.get("bus", {}), dict) else None
    if bus is None:
        raise ConfigError(f"{source}: bus: expected a table")
    if robot_id is not None:
        bus["robot_id"] = robot_id
    if port is not None:
        bus["port"] = port
    if time_scale is not None:
        data.setdefault("clock", {})["time_scale"] = time_scale
    return config_from_dict(data, source)


def validate(config: Config, source: str) -> None:
    """Range checks msgspec's types cannot express."""
    def bad(key: str, why: str) -> ConfigError:
        return ConfigError(f"{source}: {key}: {why}")

    if not _ROBOT_ID.match(config.bus.robot_id):
        raise bad("bus.robot_id", "use 1-64 letters, digits, '-' or '_'")
    if not 0 <= config.bus.port <= 65535:
        raise bad("bus.port", f"must be 0..65535, got {config.bus.port}")
    _validate_listener(config.bus, bad)
    ts = config.clock.time_scale
    if not math.isfinite(ts) or ts <= 0:
        raise bad("clock.time_scale", f"must be a finite number > 0, got {ts}")
    sup = config.supervisor
    for key in ("heartbeat_period_s", "hang_timeout_s", "start_timeout_s", "restart_period_s",
                "grace_s"):
        value = getattr(sup, key)
        if not math.isfinite(value) or value <= 0:
            raise bad(f"supervisor.{key}", f"must be > 0, got {value}")
    if sup.hang_timeout_s <= 2 * sup.heartbeat_period_s:
        raise bad("supervisor.hang_timeout_s", "must exceed two heartbeat periods")
    for name, spec in sup.agents.items():
        if name not in ("world", "motion", "sonar", "camera", "fusion", "planner"):
            raise bad(f"supervisor.agents.{name}", "unknown agent")
        if not -20 <= spec.nice <= 19:
            raise bad(f"supervisor.agents.{name}.nice", f"must be -20..19, got {spec.nice}")
    if not -20 <= sup.nice <= 19:
        raise bad("supervisor.nice", f"must be -20..19, got {sup.nice}")
    if len(config.daq.valve_lines) != 4:
        raise bad("daq.valve_lines", "expected four lines, V1-V4")
    wd = config.daq.watchdog_timeout_s
    if not math.isfinite(wd) or not 0.005 <= wd <= 10.0:
        raise bad("daq.watchdog_timeout_s", f"must be 0.005..10 s, got {wd}")
    if config.motion.poll_hz < 100:
        raise bad("motion.poll_hz", "must be >= 100")
    if config.motion.deadman_s <= 0:
        raise bad("motion.deadman_s", "must be > 0")
    for move in ("forward", "backward", "left", "right"):
        if move not in config.motion.moves:
            raise bad("motion.moves", f"missing the {move!r} sequence")
    for move, phases in config.motion.moves.items():
        if not phases:
            raise bad(f"motion.moves.{move}", "needs at least one phase")
        for i, phase in enumerate(phases):
            if any(v not in (1, 2, 3, 4) for v in phase.valves):
                raise bad(f"motion.moves.{move}[{i}].valves", "valve numbers are 1-4")
            if not math.isfinite(phase.duration_s) or phase.duration_s <= 0:
                raise bad(f"motion.moves.{move}[{i}].duration_s", "must be > 0")
    for table in (config.sonar, config.camera):  # the agents' own range checks
        try:
            table.validate()
        except Exception as exc:  # SonarConfigError, CameraConfigError: one line each
            raise ConfigError(f"{source}: {exc}") from None
    robot = config.robot
    for key in robot.__struct_fields__:
        value = getattr(robot, key)
        if not math.isfinite(value) or value <= 0:
            raise bad(f"robot.{key}", f"must be a finite number > 0, got {value}")


def _validate_listener(bus: BusConfig, bad) -> None:
    """Loopback, or mutual TLS with every file present."""
    files = bus.tls.files()
    given = [name for name, path in files.items() if path]
    if given and len(given) != len(files):
        missing = ", ".join(f"bus.tls.{n}" for n in files if not files[n])
        raise bad("bus.tls", f"mutual TLS needs all five files; missing {missing}")
    for name, path in files.items():
        if path and not Path(path).is_file():
            raise bad(f"bus.tls.{name}", f"no such file: {path}")
    if not is_loopback(bus.host) and not bus.tls.enabled:
        raise bad("bus.host", f"{bus.host!r} is not a loopback address: a listener beyond this "
                  "machine needs mutual TLS ([bus.tls], see docs/security.md)")


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or the name localhost (no name is resolved)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def to_toml(config: Config) -> str:
    return msgspec.toml.encode(config).decode()
