"""The simulated robot's true pose, as the simulated sensors see it.

The world process writes the pose into the simulated DAQ segment; the simulated sonar and
camera (the hardware stand-ins, not the agents' logic) read it here.
"""

from __future__ import annotations

from pneurob.blackboard import shm
from pneurob.sim.scenario import Ball, Scenario

# truth layout (written by the world): x, y, theta, sim time, ball x, ball y, ball moves
# made, valid


class TruePose:
    """Callable returning (x, y, theta) from the world's part of the simulated DAQ segment.

    Given the sensor's ``scenario``, it also puts the ball where the world moved it
    (scenario ``ball_moves``), so the simulated camera and sonar see the moved ball.
    """

    def __init__(self, robot_id: str, scenario: Scenario | None = None) -> None:
        self.segment = shm.attach_daq(robot_id)
        self.scenario = scenario

    def __call__(self) -> tuple[float, float, float]:
        truth = self.segment.snapshot(("truth",))["truth"]
        if truth[7] != 1.0:  # the world has not written a pose yet
            raise RuntimeError("the world process has not published the robot pose yet")
        s = self.scenario
        if s is not None and truth[6] >= 1.0 and (s.ball.x, s.ball.y) != (truth[4], truth[5]):
            s.ball = Ball(float(truth[4]), float(truth[5]), s.ball.radius)
        return float(truth[0]), float(truth[1]), float(truth[2])
