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

import msgspec

from pneurob.agents.fusion.fusion import Fusion, FusionError
from pneurob.blackboard.agent import AgentRuntime, serve
from pneurob.blackboard.robot import completed_moves
from pneurob.blackboard.schemas import AbstractReading, MotionState, MoveResult, SonarReading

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
        self.fusion = Fusion(config, now=clock.stamp)
        self.lock = threading.Lock()
        self.last_sonar_at = 0.0
        self.last_fallback_at = clock.now()
        self.fallback_s = clock.seconds(FALLBACK_PERIOD_S, minimum=0.05)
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
        self.last_sonar_at = self.rt.clock.now()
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
        stamp = result.stamp if result.stamp > 0 else self.rt.clock.stamp()
        self._guard("motion/result", lambda: self.fusion.on_motion(False, stamp))

    def publish(self) -> None:
        try:
            with self.lock:
                estimate = self.fusion.estimate()
                estimate = msgspec.structs.replace(estimate, sensed_at=self.sensed_at,
                                                   stamp=self.rt.clock.stamp())
        except FusionError as exc:
            self.rejected += 1
            self.rt.log.error("fusion step failed", reason=str(exc))
            return
        self.rt.publish("fusion/estimate", estimate)

    def start(self) -> None:
        rt = self.rt
        rt.subscribe("sonar/reading", self.on_sonar)
        rt.subscribe("camera/reading", self.on_camera)
        rt.subscribe("motion/result", self.on_result)
        rt.subscribe("motion/state", self.on_motion_state)
        rt.ready()

    def tick(self) -> None:
        """One turn of the main loop: the low-rate estimate while the sonar is silent."""
        if self.fusion.moving:
            return
        now = self.rt.clock.now()
        if now - self.last_sonar_at > 3 * self.fallback_s and \
                now - self.last_fallback_at > self.fallback_s:
            self.last_fallback_at = now
            self.publish()

    def run(self) -> None:
        self.start()
        while not self.rt.wait(0.02):
            self.rt.beat()
            self.tick()


def replay_agent(rt: AgentRuntime) -> FusionAgent:
    """The agent as ``pneurob replay --agent fusion`` builds it (cli/replay_agent.py)."""
    return FusionAgent(rt)


def main(argv: list[str] | None = None) -> int:
    return serve("fusion", argv, FusionAgent, (FusionError,))


if __name__ == "__main__":
    sys.exit(main())
