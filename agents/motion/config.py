"""Configuration of the motion agent (the [motion] table and its [motion.daq] lines).

Each constraint is written on its field and checked once when the file loads.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from pneurob.blackboard.config import AtLeastOne, Count, Positive, Table, between
from pneurob.blackboard.schemas import MOVES

Valve = Literal[1, 2, 3, 4]  # V1 lifts the feet, V2/V3 drive the slider, V4 selects rotation


class DaqConfig(Table):
    """The digital lines of the NI board (thesis ch. 2: PCI-6025E) or the simulated board."""

    backend: Literal["sim", "nidaqmx"] = "sim"
    device: str = "Dev1"  # NI PCI-6025E (thesis ch. 2)
    valve_lines: Annotated[list[str], msgspec.Meta(min_length=4, max_length=4)] = msgspec.field(
        default_factory=lambda: [f"Dev1/port0/line{i}" for i in range(4)]
    )  # V1-V4, cable lines 21-24 (thesis Fig. 3)
    bumper_line: str = "Dev1/port0/line4"  # BS, cable line 25 (thesis Fig. 3)
    bumper_active_high: bool = True
    # Hardware watchdog on the valve lines: if the motion agent's loop stops feeding it for
    # this long (a stopped or stuck process), the board drives the valves low (safe) by
    # itself, long before the supervisor's hang verdict (docs/security.md).
    watchdog_timeout_s: between(0.005, 10.0) = 0.1


class ValvePhase(Table):
    name: str
    valves: list[Valve]  # valve numbers open during this phase
    duration_s: Positive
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


# V2/V3 drive the slider one way or the other, V4 switches it from translation to rotation.
# A backward step cannot touch the front bumper.
_DRIVE = {"forward": ([2], True), "backward": ([3], False), "left": ([2, 4], True),
          "right": ([3, 4], True)}


def _default_moves() -> dict[str, list[ValvePhase]]:
    return {move: _phases(*_DRIVE[move]) for move in MOVES}


Sequence = Annotated[list[ValvePhase], msgspec.Meta(min_length=1)]


class MotionConfig(Table):
    # bumper and e-stop poll rate during every phase (at least 1 kHz asked; 100 Hz the floor)
    poll_hz: between(100.0, 1e6) = 1000.0
    # no supervisor heartbeat this long -> stop (ros2 cmd_vel_timeout); finite: inf = no dead-man
    deadman_s: between(0.0, 60.0, open_low=True) = 0.5
    recovery_steps: Count = 3  # steps back after a real collision (thesis ch. 3)
    max_queue: AtLeastOne = 8  # 0 would make the queue unbounded
    # A move whose evidence (its stamp: the estimate it was planned from) is older than this
    # many nominal robot seconds when its turn comes is refused, not walked: about one of the
    # thesis's think cycles (ch. 8, ~10 s). The planner then plans again from fresh data.
    max_move_age_s: between(0.0, 3600.0, open_low=True) = 10.0
    reverse_pairs: list[Annotated[list[Valve], msgspec.Meta(min_length=2, max_length=2)]] = \
        msgspec.field(default_factory=lambda: [[2, 3]])  # undo = swap
    moves: dict[str, Sequence] = msgspec.field(default_factory=_default_moves)
    daq: DaqConfig = msgspec.field(default_factory=DaqConfig)

    def __post_init__(self) -> None:
        missing = [m for m in MOVES if m not in self.moves]
        if missing:
            raise ValueError(f"moves: missing the {missing[0]!r} sequence")
        unknown = [m for m in self.moves if m not in MOVES]
        if unknown:
            raise ValueError(f"moves: unknown move {unknown[0]!r}; moves are {', '.join(MOVES)}")
