"""What a move really displaced, phase by phase, however it ended.

A drive phase moves the robot at a constant rate (one full move's displacement over the
move's drive time, thesis ch. 2: 23 cm or 16° per drive stroke); lift, lower and settle
phases move nothing. So the displacement of a move cut short (e-stop, bumper, dead-man,
a crash of the motion process) is the sum of the drive phases it completed plus the
fraction of the drive phase it was in. The same arithmetic runs in the executor (a move
that returns) and on the journal a restarted motion agent reads (a move whose process
died, ``journal.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Delta = tuple[float, float, float]  # forward, left, dtheta in the frame where the move began
ZERO: Delta = (0.0, 0.0, 0.0)


def compose(pose: Delta, step: Delta) -> Delta:
    """``step`` (robot frame at ``pose``) applied after ``pose`` (the move's start frame)."""
    x, y, th = pose
    fwd, left, dth = step
    c, s = math.cos(th), math.sin(th)
    return (x + fwd * c - left * s, y + fwd * s + left * c, th + dth)


def scaled(delta: Delta, fraction: float) -> Delta:
    return (delta[0] * fraction, delta[1] * fraction, delta[2] * fraction)


@dataclass
class PhaseInProgress:
    """The phase the executor is in: when it began and what it displaces per real second."""

    started_at: float  # monotonic
    planned_s: float  # real seconds it runs if nothing interrupts it
    rate: Delta  # displacement per real second (zero for a non-drive phase)

    def displacement(self, until: float) -> Delta:
        elapsed = min(max(until - self.started_at, 0.0), self.planned_s)
        return scaled(self.rate, elapsed)


class MoveOdometry:
    """Accumulates the displacement of one ``execute()``: the finished phases and the open one."""

    def __init__(self) -> None:
        self.done: Delta = ZERO
        self.phase: PhaseInProgress | None = None

    def begin(self, started_at: float, planned_s: float, rate: Delta) -> None:
        self.phase = PhaseInProgress(started_at, planned_s, rate)

    def end(self, elapsed: float) -> None:
        """Close the open phase after ``elapsed`` real seconds of it ran."""
        if self.phase is not None:
            phase = self.phase
            self.done = compose(self.done, phase.displacement(phase.started_at + elapsed))
            self.phase = None

    def estimate(self, until: float) -> Delta:
        """Displacement so far, counting the open phase up to ``until`` (monotonic)."""
        if self.phase is None:
            return self.done
        return compose(self.done, self.phase.displacement(until))
