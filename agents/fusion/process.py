"""The fusion agent process: four abstract sensors in, one target and one obstacle out.

The sonar sets the pace: every sonar reading (taken while the robot stands still) yields
one ``fusion/estimate`` from it, the newest camera reading and the two prediction sensors.
Without sonar readings for a while the agent still publishes at a low rate from the camera
and the predictions, so the planner is never left without the target.
"""

from __future__ import annotations

import sys
import threading
import time

import msgspec

from pneurob.agents.fusion.fusion import Fusion, FusionError
from pneurob.blackboard.agent import AgentRuntime, serve
from pneurob.blackboard.robot import equivalent_moves
from pneurob.blackboard.schemas import AbstractReading, MoveResult, SonarReading

FALLBACK_PERIOD_S = 1.0  # nominal seconds between estimates when the sonar is silent


class FusionAgent:
    def __init__(self, rt: AgentRuntime) -> None:
        self.rt = rt
        clock = rt.clock
        config = msgspec.structs.replace(
            rt.config.fusion, geometry=rt.config.robot,
            max_reading_age_s=clock.seconds(rt.config.fusion.max_reading_age_s))
        self.fusion = Fusion(config, now=time.time)
        self.lock = threading.Lock()
        self.last_sonar_at = 0.0
        self.sensed_at = 0.0
        self.rejected = 0

    def _guard(self, what: str, action) -> None:
        try:
            with self.lock:
                action()
        except FusionError as exc:
            self.rejected += 1
            self.rt.log.warning("fusion input rejected", input=what, reason=str(exc))

    def on_sonar(self, reading: SonarReading) -> None:
        self.last_sonar_at = time.monotonic()
        started = reading.stamp - self.rt.clock.seconds(reading.duration_s)

        def act() -> None:
            self.fusion.on_reading(reading, "sonar")
            self.sensed_at = started

        self._guard("sonar/reading", act)
        self.publish()

    def on_camera(self, reading: AbstractReading) -> None:
        self._guard("camera/reading", lambda: self.fusion.on_reading(reading, "camera"))

    def on_result(self, result: MoveResult) -> None:
        step = self.rt.config.robot.step_m
        for move in equivalent_moves(result.move, result.outcome, result.dx, step):
            done = msgspec.structs.replace(result, move=move, outcome="completed")
            self._guard("motion/result", lambda done=done: self.fusion.on_move_result(done))

    def publish(self) -> None:
        try:
            with self.lock:
                estimate = self.fusion.estimate()
                estimate = msgspec.structs.replace(estimate, sensed_at=self.sensed_at,
                                                   stamp=time.time())
        except FusionError as exc:
            self.rejected += 1
            self.rt.log.error("fusion step failed", reason=str(exc))
            return
        self.rt.publish("fusion/estimate", estimate)

    def run(self) -> None:
        rt = self.rt
        rt.subscribe("sonar/reading", self.on_sonar)
        rt.subscribe("camera/reading", self.on_camera)
        rt.subscribe("motion/result", self.on_result)
        rt.ready()
        fallback = rt.clock.seconds(FALLBACK_PERIOD_S, minimum=0.05)
        last = time.monotonic()
        while not rt.wait(0.02):
            rt.beat()
            now = time.monotonic()
            if now - self.last_sonar_at > 3 * fallback and now - last > fallback:
                last = now
                self.publish()


def main(argv: list[str] | None = None) -> int:
    return serve("fusion", argv, FusionAgent, (FusionError,))


if __name__ == "__main__":
    sys.exit(main())
