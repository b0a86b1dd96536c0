"""The simulated robot's true pose, as the simulated sensors see it.

The world process writes the pose into the simulated DAQ segment; the simulated sonar and
camera (the hardware stand-ins, not the agents' logic) read it here.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from pneurob.blackboard import shm
from pneurob.sim.scenario import Ball, Scenario, load_scenario

POSE_WAIT_S = 10.0  # real seconds a simulated sensor waits for the world's first pose


class TruePose:
    """Callable returning (x, y, theta) from the world's part of the simulated DAQ segment.

    Given the sensor's ``scenario``, it also puts the ball where the world moved it
    (scenario ``ball_moves``), so the simulated camera and sonar see the moved ball.
    """

    def __init__(self, robot_id: str, scenario: Scenario | None = None) -> None:
        self.segment = shm.attach_daq(robot_id)
        self.scenario = scenario

    def published(self) -> bool:
        return bool(self.segment.snapshot(("truth",))["truth"][shm.TRUTH_VALID] == 1.0)

    def wait_published(self, timeout: float = POSE_WAIT_S,
                       stopping: Callable[[], bool] = lambda: False) -> bool:
        """Wait (bounded) for the world's first pose: the agents start together, and a
        sensor that needs the pose must not crash because the world came up a little later.
        False if it did not come in time or the agent is stopping."""
        deadline = time.monotonic() + timeout
        while not self.published():
            if stopping() or time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def __call__(self) -> tuple[float, float, float]:
        truth = self.segment.snapshot(("truth",))["truth"]
        if truth[shm.TRUTH_VALID] != 1.0:  # the world has not written a pose yet
            raise RuntimeError("the world process has not published the robot pose yet")
        s = self.scenario
        bx, by = float(truth[shm.TRUTH_BALL_X]), float(truth[shm.TRUTH_BALL_Y])
        if s is not None and truth[shm.TRUTH_BALL_MOVES] >= 1.0 and (s.ball.x, s.ball.y) != (bx, by):
            s.ball = Ball(bx, by, s.ball.radius)
        return (float(truth[shm.TRUTH_X]), float(truth[shm.TRUTH_Y]),
                float(truth[shm.TRUTH_THETA]))


def simulated_world(scenario: str, robot_id: str) -> tuple[Scenario, TruePose]:
    """The room and the true pose a simulated sensor works from (ScenarioError, ShmLayoutError);
    the pose follows a ball the world moved (scenario ``ball_moves``)."""
    room = load_scenario(scenario)
    return room, TruePose(robot_id, room)
