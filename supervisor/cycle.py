"""The control cycle of thesis Fig. 8 as the supervisor sees it: sense, fuse, plan, move.

``CycleTracker`` is fed the events of the blackboard (a move's result, a sonar reading, a
fused estimate, the planner's answer) with the supervisor's own arrival times and keeps the
stage the cycle is in. It reads no clock and no bus, so it is tested on its own and the
supervisor decides, from ``stage`` and ``overdue``, when to ask for a measurement.

A cycle starts with a move's result (or the first measurement request) and ends with the
next move's result; its report carries the real milliseconds each stage took and the robot
seconds from the result to the next move command (the thesis's ~10 s of "thinking", ch. 8).
A planner answer without a move (the search's head scan, reached) sends the cycle back to
``sense``: another measurement is needed before anything can move.
"""

from __future__ import annotations

from dataclasses import dataclass

STAGES = ("idle", "sense", "fuse", "plan", "move", "done")
TOLERANCE_S = 0.05  # wall-clock slack between processes' stamps


@dataclass(frozen=True)
class CycleReport:
    """Stage times of one finished cycle (real ms) and its thinking time (robot s)."""

    sense_ms: float
    fuse_ms: float
    plan_ms: float
    move_ms: float
    cycle_s: float
    waits: int


@dataclass(frozen=True)
class Deadlines:
    """Per stage, in real seconds (the supervisor converts robot seconds first)."""

    sense: float
    fuse: float
    plan: float
    move: float

    def of(self, stage: str) -> float | None:
        return getattr(self, stage, None) if stage in ("sense", "fuse", "plan", "move") else None


class CycleTracker:
    def __init__(self, time_scale: float) -> None:
        self.time_scale = time_scale
        self.stage = "idle"
        self.since = 0.0  # arrival time the present stage began
        self.seq = 0
        self._t0 = self._t1 = self._t2 = self._t3 = 0.0
        self._t0_wall = 0.0
        self.waits = 0
        self.reports: list[CycleReport] = []

    def _enter(self, stage: str, now: float) -> None:
        self.stage, self.since = stage, now

    def begin(self, now: float, wall: float) -> None:
        """Start a cycle without a result (the first measurement of a run)."""
        self.seq += 1
        self._t0 = self._t1 = self._t2 = self._t3 = now
        self._t0_wall = wall
        self.waits = 0
        self._enter("sense", now)

    def restart_sense(self, now: float) -> None:
        """Measure again inside the same cycle (a missed deadline, a planner wait)."""
        self._enter("sense", now)

    def on_result(self, now: float, wall: float) -> CycleReport | None:
        """A move finished: report the cycle it ended (if a move of it was commanded)."""
        report = None
        if self.stage == "move":
            report = CycleReport(
                sense_ms=1000.0 * (self._t1 - self._t0), fuse_ms=1000.0 * (self._t2 - self._t1),
                plan_ms=1000.0 * (self._t3 - self._t2), move_ms=1000.0 * (now - self._t3),
                cycle_s=(self._t3 - self._t0) * self.time_scale, waits=self.waits)
            self.reports.append(report)
        self.begin(now, wall)
        return report

    def on_sonar(self, now: float, started_wall: float) -> None:
        if self.stage == "sense" and started_wall >= self._t0_wall - TOLERANCE_S:
            self._t1 = now
            self._enter("fuse", now)

    def on_estimate(self, now: float, sensed_at_wall: float) -> None:
        if self.stage == "fuse" and sensed_at_wall >= self._t0_wall - TOLERANCE_S:
            self._t2 = now
            self._enter("plan", now)

    def on_move(self, now: float) -> None:
        """The planner commanded a move (published before its state)."""
        if self.stage in ("sense", "fuse", "plan"):
            # events not seen (a reading that arrived before the stage): fill them in
            self._t1 = self._t1 if self.stage != "sense" else now
            self._t2 = self._t2 if self.stage == "plan" else now
            self._t3 = now
            self._enter("move", now)

    def on_state(self, now: float, state: str, moved: bool = False) -> bool:
        """The planner's state; True when it came without a move (another look needed).
        ``moved``: the state says a move went with it (its move may arrive after it)."""
        if moved:
            self.on_move(now)
            return False
        if self.stage != "plan":
            return False
        self.waits += 1
        self._t2 = self._t1 = self._t0  # the next reading's stages count from the cycle start
        self._enter("done" if state == "reached" else "sense", now)
        return True

    def overdue(self, now: float, deadlines: Deadlines) -> str | None:
        """The stage that has run past its deadline, if any."""
        limit = deadlines.of(self.stage)
        if limit is not None and now - self.since > limit:
            return self.stage
        return None
