"""Where in the control cycle a fault lands (thesis Fig. 8: sense, fuse, plan, move).

A kill at a random moment mostly finds the robot walking or pinging: fusing and solving
take milliseconds of a cycle of seconds. So the campaign can *aim* a kill or stop of the
agent that owns a phase at that phase: it listens to the cycle's messages and signals the
agent as soon as the message that starts the phase is heard (a move begun: motion
mid-move; a ping: sonar mid-series; a sonar reading: fusion with it in hand; an estimate:
the planner solving on it). Every fault is also labelled with the phase the campaign saw
when it was applied, so docs/reliability.md can say how the faults fell over the cycle.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

PHASES = ("move", "ping", "fusion", "solve", "idle")
# the phase each agent owns, and the message that starts it
AIMS = {"motion": "move", "sonar": "ping", "fusion": "fusion", "planner": "solve"}
STARTS = {"move": "motion/state", "ping": "sonar/raw", "fusion": "sonar/reading",
          "solve": "fusion/estimate"}
MOVING = ("moving", "reflex", "recovering")
AIM_WAIT_S = 8.0  # real seconds an aimed fault waits for its phase before it is applied anyway


class CycleWatch:
    """The cycle as the campaign hears it on the bus, and the faults waiting for a phase."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.lock = threading.Lock()
        self.last: tuple[float, str] = (float("-inf"), "idle")  # the newest phase-changing event
        self.moving = False
        self.result_stamp = 0.0  # the newest move result's stamp (wall clock of the source)
        self.armed: dict[str, list[Callable[[], None]]] = {}

    def attach(self, bus: Any) -> None:
        bus.subscribe("motion/state", self.on_motion_state)
        bus.subscribe("sonar/raw", lambda _m: self.heard("ping"))
        bus.subscribe("sonar/reading", lambda _m: self.heard("fusion"))
        bus.subscribe("fusion/estimate", self.on_estimate)
        bus.subscribe("planner/state", lambda _m: self.heard("idle"))
        bus.subscribe("motion/result", self.on_result)

    def on_result(self, result: Any) -> None:
        self.result_stamp = max(self.result_stamp, getattr(result, "stamp", 0.0))
        self.heard("idle")

    def on_estimate(self, estimate: Any) -> None:
        # the planner solves only on evidence sensed since the last move's result
        if getattr(estimate, "sensed_at", 0.0) > self.result_stamp:
            self.heard("solve")

    def on_motion_state(self, state: Any) -> None:
        moving = getattr(state, "state", "") in MOVING
        started = moving and not self.moving
        self.moving = moving
        if started:
            self.heard("move")
        elif not moving:
            with self.lock:
                if self.last[1] == "move":
                    self.last = (self.clock(), "idle")

    def heard(self, phase: str) -> None:
        """A message that starts ``phase`` came in: note it, fire what waits for it."""
        with self.lock:
            if phase != "move" and self.moving:
                return  # readings while walking start nothing (fusion drops them)
            self.last = (self.clock(), phase)
            waiting = self.armed.pop(phase, [])
        for fire in waiting:
            fire()

    def now(self) -> str:
        """The phase the robot is in, as far as the campaign has heard."""
        with self.lock:
            return "move" if self.moving else self.last[1]

    def arm(self, phase: str, fire: Callable[[], None]) -> None:
        """Call ``fire`` (on the bus's thread) when ``phase`` next begins."""
        with self.lock:
            self.armed.setdefault(phase, []).append(fire)

    def disarm(self, fire: Callable[[], None]) -> bool:
        """Take ``fire`` back if it has not fired (True: it had not)."""
        with self.lock:
            for waiting in self.armed.values():
                if fire in waiting:
                    waiting.remove(fire)
                    return True
        return False
