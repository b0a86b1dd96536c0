"""Typed messages for every blackboard key, registered in one place.

Each key under ``pneurob/<robot-id>/`` has exactly one schema (``SCHEMAS``). Payloads are
JSON encoded with msgspec: strict (unknown fields rejected), fast, and readable by
``pneurob echo`` and in recordings. Every float a message carries must be finite; a
``__post_init__`` check turns NaN or infinity into a validation error at decode time, so a
bad number never reaches an agent's algorithm.

Angles are radians, positive to the left of the robot's axis (thesis Fig. 28 convention,
ARCHITECTURE.md, "Frames"). Distances are metres from the robot's reference point (its rotation centre).

Every input is bounded (docs/security.md): integers to ranges (a sequence number is below
2**53, so it survives a float and a JSON reader of any language), strings and lists to
lengths, and each subscriber caps the payload size before decoding (``max_payload``).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, get_args

import msgspec
from msgspec import Meta

# The four discrete moves (thesis ch. 2), written here only; everything else reads these.
Move = Literal["forward", "backward", "left", "right"]
MOVES: tuple[str, ...] = get_args(Move)
STEPS: tuple[str, ...] = MOVES[:2]  # 23 cm along the robot's axis, ahead and back
TURNS: tuple[str, ...] = MOVES[2:]  # 16 degrees on the spot, to the left and right
INVERSE: dict[str, str] = {a: b for pair in (STEPS, TURNS) for a, b in (pair, pair[::-1])}

MAX_SEQ = 2**53 - 1  # the largest integer a float64 (and every JSON reader) holds exactly
Seq = Annotated[int, Meta(ge=0, le=MAX_SEQ)]
SeqOrNone = Annotated[int, Meta(ge=-1, le=MAX_SEQ)]  # -1: none yet / not from a cycle
Count = Annotated[int, Meta(ge=0, le=MAX_SEQ)]
Pid = Annotated[int, Meta(ge=1, le=2**22)]  # Linux pid_max is at most 2**22
Name = Annotated[str, Meta(max_length=64)]
Reason = Annotated[str, Meta(max_length=200)]
Text = Annotated[str, Meta(max_length=2000)]
Pixels = Annotated[int, Meta(ge=1, le=10_000)]
MAX_JPEG = 2 * 1024 * 1024
MAX_PIXELS = 1280 * 960 * 3  # a raw BGR frame of the largest capture size
MAX_MAP_BYTES = 1_000_000


def _check_finite(struct: msgspec.Struct) -> None:
    """Reject NaN/inf in any float field (msgspec alone only rejects JSON overflow).

    Nested plain structs, lists and dicts are searched too: msgspec encodes NaN as
    ``null``, so a NaN inside ``Truth.robot`` would otherwise be published.
    """
    for name in struct.__struct_fields__:
        bad = _non_finite(getattr(struct, name))
        if bad is not None:
            raise ValueError(f"field {name!r} must be a finite number, got {bad!r}")


def _non_finite(value: object) -> float | None:
    if isinstance(value, float):
        return None if math.isfinite(value) else value
    if isinstance(value, Message):
        return None  # checked by its own __post_init__
    if isinstance(value, msgspec.Struct):
        values = [getattr(value, f) for f in value.__struct_fields__]
    elif isinstance(value, list | tuple):
        values = value
    elif isinstance(value, dict):
        values = list(value.values())
    else:
        return None
    for item in values:
        bad = _non_finite(item)
        if bad is not None:
            return bad
    return None


class Message(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Base of every bus message: strict fields and finite floats.

    Clocks, one per field: ``stamp`` is WALL-CLOCK seconds since the epoch, read from the
    source's runtime clock (``Clock.stamp()``; a replay's ``VirtualClock``). It is set
    once, at the source, to the time the content was true (``STAMPS`` below says which
    moment, key by key: a ping's echo, a frame's capture, the evidence a plan came from),
    and carried unchanged: no process re-stamps a message when it publishes it. Fields
    ending in ``_at`` are wall-clock too. Durations ending in ``_s`` are ROBOT (nominal)
    seconds, the clock that ``clock.time_scale`` divides; they never mix with stamps
    without ``Clock.seconds``.
    """

    stamp: float = 0.0

    def __post_init__(self) -> None:
        _check_finite(self)


# --- supervisor ----------------------------------------------------------------------------


class Heartbeat(Message, kw_only=True):
    """Supervisor heartbeat; agents echo ``seq`` in their Health so hangs are visible."""

    seq: Seq
    estop: bool = False


class EStop(Message, kw_only=True):
    """Latched emergency stop state, republished on every change and periodically."""

    engaged: bool
    reason: Reason = ""
    seq: Seq = 0


class Cycle(Message, kw_only=True):
    """The supervisor's control cycle (thesis Fig. 8) on ``supervisor/cycle``.

    ``phase`` "measure": a request to sense now (the sonar in cycle mode measures once);
    "report": the stage times of the cycle that just ended, real milliseconds from the
    move's result to the sonar reading (sense), to the fused estimate (fuse), to the
    planner's move (plan), and the move itself (move); ``cycle_s`` is the robot time from
    the result to the next move command (the thesis's "thinking time", ch. 8). "missed":
    ``stage`` missed its deadline; ``detail`` says what the supervisor did about it.
    """

    seq: Seq
    phase: Name = "measure"
    mode: Name = ""
    stage: Name = ""
    sense_ms: float = 0.0
    fuse_ms: float = 0.0
    plan_ms: float = 0.0
    move_ms: float = 0.0
    cycle_s: float = 0.0
    waits: Count = 0  # planner answers without a move inside this cycle (search, reached)
    detail: Text = ""


class SupervisorCommand(Message, kw_only=True):
    """Operator command to the supervisor (estop, release, down)."""

    command: Literal["estop", "release", "down"]
    reason: Reason = ""


class EStopRequest(Message, kw_only=True):
    """A request to engage the e-stop (operator and observer tools): its own key, so that the
    access rules can let more identities stop the robot than release it."""

    reason: Reason = ""


class Health(Message, kw_only=True):
    """An agent's answer to the heartbeat: its pid, state and the last heartbeat seq seen."""

    agent: Name
    pid: Pid
    seq: SeqOrNone
    state: Name = "running"
    detail: Text = ""
    rejected: Count = 0


# --- abstract sensors (thesis ch. 4) --------------------------------------------------------

ReadingStatus = Literal["ok", "no_echo", "lost", "out_of_range", "invalid", "fault"]


class AbstractReading(Message, kw_only=True):
    """The thesis's abstract sensor: distance and angle, each with its σ, and validity.

    When ``valid`` is false the numbers are ``None``: an invalid reading never carries a
    stale or invented value.
    """

    source: Name
    valid: bool
    status: ReadingStatus = "ok"
    distance: float | None = None
    sigma_distance: float | None = None
    angle: float | None = None
    sigma_angle: float | None = None

    def __post_init__(self) -> None:
        _check_finite(self)
        problem = reading_problem(self)
        if problem:
            raise ValueError(problem)


def reading_problem(r: AbstractReading) -> str | None:
    """What is wrong with an abstract reading, or None: the one statement of its rules.

    The schema applies it at decode time; fusion and the planner apply it again only to
    readings handed to them directly in code (fields can be assigned after construction).
    """
    values = {"distance": r.distance, "sigma_distance": r.sigma_distance, "angle": r.angle,
              "sigma_angle": r.sigma_angle}
    if not r.valid:
        if any(v is not None for v in values.values()):
            return "an invalid reading carries no distance, angle or sigma"
        return None
    for key, value in values.items():
        if not isinstance(value, int | float) or not math.isfinite(value):
            return f"{key} must be a finite number, got {value!r}"
    if r.distance < 0:  # type: ignore[operator]
        return f"distance must be >= 0, got {r.distance}"
    if r.sigma_distance <= 0 or r.sigma_angle <= 0:  # type: ignore[operator]
        return (f"sigma must be > 0, got sigma_distance={r.sigma_distance}, "
                f"sigma_angle={r.sigma_angle}")
    if abs(r.angle) > math.pi:  # type: ignore[arg-type]
        return f"angle {r.angle} rad is outside [-pi, pi]"
    return None


class SonarReading(AbstractReading, kw_only=True):
    """The sonar pair as one abstract sensor (thesis Fig. 26), with its bookkeeping."""

    pings_used: Annotated[int, Meta(ge=0, le=100_000)] = 0
    duration_s: float = 0.0  # robot seconds the series took
    started_at: float = 0.0  # wall clock: when its first ping fired (stamp: its last ping's)
    different_objects: bool = False
    cycle_seq: SeqOrNone = -1


class CameraReading(AbstractReading, kw_only=True):
    """The camera as an abstract sensor, with how sure the segmentation is (docs/camera.md).

    ``quality`` is the chosen candidate's score (0..1); ``reason`` says why a reading is
    invalid (or what widened its σ); ``zoom`` is the VISCA zoom position it was taken at.
    """

    quality: float = 0.0
    reason: str = ""
    candidates: int = 0
    radius_px: float | None = None
    zoom: int = 0


class SonarPing(Message, kw_only=True):
    """One raw ping of one Polaroid channel (0 = left, 1 = right)."""

    sensor: Annotated[int, Meta(ge=0, le=1)]
    echo_s: float | None = None
    distance: float | None = None
    status: ReadingStatus = "ok"


class CameraState(Message, kw_only=True):
    """What the camera agent is doing and whether its VISCA link is healthy."""

    state: Literal["tracking", "lost", "searching", "link_down", "starting"]
    pan: float | None = None
    tilt: float | None = None
    link_ok: bool = True
    detail: Text = ""


class FrameCapture(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """What the tracker was given with one frame, beside the frame itself (docs/replay.md).

    ``status`` says what the loop step got: "ok" (a frame), "no_frame" (the capture gave
    none), "timeout" (the position inquiry went unanswered), "link_down". ``pan``/``tilt``
    (rad) and ``zoom`` (VISCA position) are the head's read-back, ``moving`` whether a head
    command was still running, ``robot_turn`` the robot's turn the tracker had not seen yet
    (rad), ``loop_time_s`` the loop's robot clock at the step (nominal seconds).
    """

    seq: Count
    loop_time_s: float
    status: Literal["ok", "no_frame", "timeout", "link_down"] = "ok"
    pan: float = 0.0
    tilt: float = 0.0
    zoom: Annotated[int, Meta(ge=0, le=0xFFFF)] = 0
    moving: bool = False
    robot_turn: float = 0.0


class CameraFrame(Message, kw_only=True):
    """A camera image: a low-rate annotated JPEG for viewers, or, recorded on request
    (``camera.record_frames_hz``), the tracker's own frame losslessly (``pixels``: BGR,
    8 bits, row-major, ``width`` x ``height`` x 3) with what the tracker was given with it
    (``capture``), so that the tracker can be replayed on it (docs/replay.md)."""

    width: Pixels
    height: Pixels
    jpeg: Annotated[bytes, Meta(max_length=MAX_JPEG)] = b""
    pixels: Annotated[bytes, Meta(max_length=MAX_PIXELS)] = b""
    capture: FrameCapture | None = None

    def __post_init__(self) -> None:
        _check_finite(self)
        if self.pixels and len(self.pixels) != self.width * self.height * 3:
            raise ValueError(f"pixels hold {len(self.pixels)} bytes, not width x height x 3 "
                             f"= {self.width * self.height * 3}")


# --- fusion (thesis ch. 5) -------------------------------------------------------------------


class FusionEstimate(Message, kw_only=True):
    """Fused target and obstacle, the weights behind them and the behaviour hint.

    ``stamp`` is the source time of the newest input it fuses (agents/fusion/process.py).
    """

    target: AbstractReading
    obstacle: AbstractReading
    # raw fuzzy weights K per quantity and source (COG outputs in [0, 1], NOT normalised;
    # value = Σ K·x / Σ K, a gated-out or missing source has K = 0), see docs/fusion.md
    weights: Annotated[dict[Name, Annotated[dict[Name, float], Meta(max_length=16)]],
                       Meta(max_length=16)] = {}
    firing: Annotated[dict[Name, Annotated[list[float], Meta(max_length=1024)]],
                      Meta(max_length=16)] = {}
    behaviour: Literal["plan", "straight_ahead"] = "plan"
    gate: Annotated[dict[Name, bool], Meta(max_length=32)] = {}
    sensed_at: float = 0.0  # wall clock: SonarReading.started_at of the newest sonar behind it


# --- planner (thesis ch. 6) ------------------------------------------------------------------


class MoveCommand(Message, kw_only=True):
    """A request for one discrete move (thesis ch. 2: 23 cm step, 16° turn).

    From the planner, ``stamp`` is the stamp of the estimate the move was planned from (its
    evidence's age); an operator's move is stamped when it is sent.
    """

    seq: Seq
    move: Move
    source: Literal["planner", "operator", "test"] = "planner"


PlannerStatus = Literal[
    "idle", "planning", "straight_ahead", "reached", "unreachable", "boxed_in", "no_target", "flat",
    "searching", "not_found",
]


class PlannerState(Message, kw_only=True):
    state: PlannerStatus
    iterations: Count = 0
    residual: float = 0.0
    solve_ms: float = 0.0
    behaviour: Name = "plan"
    detail: Text = ""
    best_sequence: Annotated[list[Name], Meta(max_length=64)] = []
    move_seq: SeqOrNone = -1  # seq of the planner/move published with this state; -1: no move


class PlannerMap(Message, kw_only=True):
    """A downsampled snapshot of the shared grid for viewers (uint8, row-major)."""

    width: Pixels
    height: Pixels
    resolution: float
    origin_x: float
    origin_y: float
    potential: Annotated[bytes, Meta(max_length=MAX_MAP_BYTES)]
    occupancy: Annotated[bytes, Meta(max_length=MAX_MAP_BYTES)]
    robot_x: float = 0.0
    robot_y: float = 0.0
    robot_theta: float = 0.0


# --- motion (thesis ch. 3) -------------------------------------------------------------------

Outcome = Literal["completed", "reversed", "recovered", "aborted", "refused"]


class MoveResult(Message, kw_only=True):
    """What became of one move: odometry (intended displacement) and bumper history.

    dx, dy, dtheta are the nominal displacement motion applied (robot frame); consumers
    read a result through ``robot.completed_moves``/``robot.result_delta``, one way.
    """

    seq: SeqOrNone  # -1: a recovery step of dead reckoning (robot.completed_moves), never sent
    move: Name
    source: Name = "planner"
    outcome: Outcome
    duration_s: float = 0.0
    bumper_events: Annotated[int, Meta(ge=0, le=1000)] = 0
    recovery: Name = ""
    detail: Text = ""
    dx: float = 0.0
    dy: float = 0.0
    dtheta: float = 0.0


class MotionState(Message, kw_only=True):
    state: Literal["idle", "moving", "reflex", "recovering", "estop", "deadman", "fault"]
    move: Name | None = None
    valves: Annotated[list[bool], Meta(max_length=8)] = []
    bumper: bool = False
    detail: Text = ""


# --- simulation ------------------------------------------------------------------------------


class Pose(msgspec.Struct, forbid_unknown_fields=True):
    x: float
    y: float
    theta: float


class BallTruth(msgspec.Struct, forbid_unknown_fields=True):
    x: float
    y: float
    radius: float


class Truth(Message, kw_only=True):
    """Ground truth of the simulated world: for tests and the console only."""

    robot: Pose
    ball: BallTruth
    contacts: Annotated[list[Name], Meta(max_length=64)] = []  # kinds pushed into so far
    valves: Annotated[list[bool], Meta(max_length=8)] = []
    phase: Name = ""
    pushes: Count = 0  # drives that began pushing into a solid since this world started


# --- registry --------------------------------------------------------------------------------

SCHEMAS: dict[str, type[msgspec.Struct]] = {
    "supervisor/heartbeat": Heartbeat,
    "supervisor/estop": EStop,
    "supervisor/cycle": Cycle,
    "supervisor/command": SupervisorCommand,
    "operator/estop": EStopRequest,
    "camera/reading": CameraReading,
    "camera/state": CameraState,
    "camera/frame": CameraFrame,
    "sonar/reading": SonarReading,
    "sonar/raw": SonarPing,
    "fusion/estimate": FusionEstimate,
    "planner/move": MoveCommand,
    "planner/state": PlannerState,
    "planner/map": PlannerMap,
    "operator/move": MoveCommand,
    "motion/result": MoveResult,
    "motion/state": MotionState,
    "sim/truth": Truth,
}
HEALTH_SUFFIX = "/health"  # every agent answers the heartbeat on "<agent>/health" (Health)


# Payload size caps, checked by every subscriber before it decodes (blackboard/bus.py).
DEFAULT_MAX_PAYLOAD = 64 * 1024
MAX_PAYLOAD: dict[str, int] = {
    "camera/frame": 2 * MAX_PIXELS,  # JSON carries bytes as base64
    "planner/map": 4 * MAX_MAP_BYTES,
}
MAX_ANY_PAYLOAD = max(MAX_PAYLOAD.values())  # raw subscribers (echo, record)


def max_payload(key: str) -> int:
    return MAX_PAYLOAD.get(key, DEFAULT_MAX_PAYLOAD)


def schema_for(key: str) -> type[msgspec.Struct]:
    """The schema of a relative key, or KeyError naming it."""
    schema = SCHEMAS.get(key)
    if schema is not None:
        return schema
    agent, _, rest = key.partition("/")
    if agent and rest == HEALTH_SUFFIX[1:]:
        return Health
    raise KeyError(f"no schema registered for key {key!r}")


def has_schema(key: str) -> bool:
    try:
        schema_for(key)
    except KeyError:
        return False
    return True


# --- the clock of each key's stamp -----------------------------------------------------------
#
# What ``stamp`` means on each key: the moment its source set it, on the source's runtime
# clock (wall-clock epoch seconds, see Message). ARCHITECTURE.md's key table shows this
# column (agents/registry.py); tests/test_stamps.py checks the sources keep to it.

STAMPS: dict[str, str] = {
    "supervisor/heartbeat": "when the supervisor sent the beat",
    "supervisor/estop": "when the supervisor (re)published the latch",
    "supervisor/cycle": "when the supervisor sent the request or the report",
    "supervisor/command": "when the operator's tool sent the command",
    "operator/estop": "when the operator's tool sent the request",
    "operator/move": "when the operator's tool sent the move",
    "camera/reading": "the capture time of the frame it was measured in",
    "camera/state": "the capture time of the frame of the same loop step",
    "camera/frame": "the capture time of the frame it shows",
    "sonar/raw": "when the ping's echo came in (or its wait ended)",
    "sonar/reading": "when the last ping of its series came in (started_at: the first's firing)",
    "fusion/estimate": "the stamp of the input that made it due: a sonar reading, or a camera "
                       "reading while the sonar is silent (sensed_at: the sonar's start)",
    "planner/move": "the stamp of the estimate it was planned from",
    "planner/state": "the stamp of the estimate it answers",
    "planner/map": "the stamp of the estimate of the plan it shows",
    "motion/result": "when the move ended (or was refused)",
    "motion/state": "when motion took the state (valves, bumper)",
    "sim/truth": "when the world read the pose it shows",
}
HEALTH_STAMP = "when the agent answered the heartbeat"


def stamp_meaning(key: str) -> str:
    """What ``stamp`` means on a relative key (KeyError naming a key without a schema)."""
    schema = schema_for(key)
    return HEALTH_STAMP if schema is Health and key not in SCHEMAS else STAMPS[key]


# --- replay comparison (docs/replay.md) ------------------------------------------------------
#
# When ``pneurob replay --check`` compares a replayed message with the recorded one, a float
# field agrees within an absolute tolerance: FLOAT_TOLERANCE unless declared below. Times
# are on the recording's clock in both, so they agree within the live agent's own latency
# (TIME_TOLERANCE_S). A measured compute time is not behaviour: ``None`` means not compared.

FLOAT_TOLERANCE = 1e-9
TIME_TOLERANCE_S = 0.25

# A move's duration (robot seconds) holds each valve phase's overshoot past its end: up to
# a poll and a late wake-up per phase, times the time scale, on a loaded machine.
MOVE_DURATION_TOLERANCE_S = 0.5

TOLERANCES: dict[type, dict[str, float | None]] = {
    Message: {"stamp": TIME_TOLERANCE_S},
    PlannerState: {"solve_ms": None},
    MoveResult: {"duration_s": MOVE_DURATION_TOLERANCE_S},
}


def tolerance_for(schema: type, field_name: str) -> float | None:
    """The declared tolerance of ``schema.field_name`` (inherited along the class tree)."""
    for cls in schema.__mro__:
        declared = TOLERANCES.get(cls)
        if declared is not None and field_name in declared:
            return declared[field_name]
    return FLOAT_TOLERANCE
