"""The fusion agent process: four abstract sensors in, one target and one obstacle out.

The sonar sets the pace: every sonar reading (taken while the robot stands still) yields
one ``fusion/estimate`` from it, the newest camera reading and the two prediction sensors.
Without sonar readings for a while the agent still publishes at a low rate from the camera
and the predictions, so the planner is never left without the target.

While the robot moves (``motion/state`` moving, reflex or recovering) nothing is published
and sonar and camera readings are dropped: they belong to no fixed frame. A motion result
of any outcome ends the move; readings taken before it stay out, so the first estimate
after a move is built from the predictions and fresh readings only.
"""

from __future__ import annotations

import sys
import threading
import time

import msgspec

from pneurob.agents.fusion.fusion import Fusion, FusionError
from pneurob.agents.fusion.manifest import MANIFEST
from pneurob.blackboard.agent import AgentRuntime, serve
from pneurob.blackboard.robot import completed_moves, partial_displacement
from pneurob.blackboard.schemas import AbstractReading, MotionState, MoveResult, SonarReading
from pneurob.system.config import config_from_args

FALLBACK_PERIOD_S = 1.0  # nominal seconds between estimates when the sonar is silent
MOVING_STATES = ("moving", "reflex", "recovering")


class FusionAgent:
    def __init__(self, rt: AgentRuntime) -> None:
        self.rt = rt
        clock = rt.clock
        config = msgspec.structs.replace(
            rt.config.fusion, geometry=rt.config.robot,
            max_reading_age_s=clock.seconds(rt.config.fusion.max_reading_age_s),
            sonar_hold_s=clock.seconds(rt.config.fusion.sonar_hold_s))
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
            if self.fusion.on_reading(reading, "sonar", taken_at=started):
                self.sensed_at = started

        self._guard("sonar/reading", act)
        if not self.fusion.moving:
            self.publish()

    def on_camera(self, reading: AbstractReading) -> None:
        self._guard("camera/reading", lambda: self.fusion.on_reading(reading, "camera"))

    def on_motion_state(self, state: MotionState) -> None:
        # idle (or stopped) without a result yet: accept readings again; the result, when
        # it comes, still drops those taken before it
        moving = state.state in MOVING_STATES
        if moving != self.fusion.moving:
            self._guard("motion/state", lambda: self.fusion.on_motion(moving, None))

    def on_result(self, result: MoveResult) -> None:
        step = self.rt.config.robot.step_m
        for done in completed_moves(result, step):
            self._guard("motion/result", lambda done=done: self.fusion.on_move_result(done))
        stamp = result.stamp if result.stamp > 0 else time.time()
        rest = partial_displacement(result, step)
        if rest is not None:  # a move cut short: what it really moved
            self._guard("motion/result", lambda: self.fusion.on_partial_move(rest, stamp))
        self._guard("motion/result", lambda: self.fusion.on_motion(False, stamp))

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
        rt.subscribe("motion/state", self.on_motion_state)
        rt.ready()
        fallback = rt.clock.seconds(FALLBACK_PERIOD_S, minimum=0.05)
        last = time.monotonic()
        while not rt.wait(0.02):
            rt.beat()
            now = time.monotonic()
            if self.fusion.moving:
                continue
            if now - self.last_sonar_at > 3 * fallback and now - last > fallback:
                last = now
                self.publish()


def main(argv: list[str] | None = None) -> int:
    return serve(MANIFEST, argv, FusionAgent, (FusionError,), load=config_from_args)


if __name__ == "__main__":
    sys.exit(main())
