"""The fusion in the simulated room: raycast sonar, ideal-ish camera, the robot walking.

Not the world agent (the lead writes it): a minimal stand-in built on sim.scenario's
raycast, enough to close the loop predict → read → fuse → move and check that the fused
target follows the truth and that the sonar is recognised on the ball only when it is.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneurob.agents.fusion.fusion import Fusion
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import AbstractReading, MoveResult, SonarReading
from pneurob.sim.scenario import load_scenario, raycast

G = RobotGeometry()
DEG = math.radians(1)


class SimRobot:
    def __init__(self, scenario: str, seed: int = 0):
        self.sc = load_scenario(scenario)
        self.x, self.y, self.th = self.sc.start.x, self.sc.start.y, self.sc.start.theta
        b = self.sc.ball
        self.segments = self.sc.segments(min_height=G.sonar_height_m)
        self.circles = np.vstack([self.sc.circle_array(G.sonar_height_m),
                                  [[b.x, b.y, b.radius, 0.24]]])
        self.rng = np.random.default_rng(seed)

    def ball_polar(self):
        b = self.sc.ball
        dx, dy = b.x - self.x, b.y - self.y
        a = math.atan2(dy, dx) - self.th
        return math.hypot(dx, dy) - b.radius, math.atan2(math.sin(a), math.cos(a))

    def sonar(self, t):
        ox = self.x + G.sonar_offset_m * math.cos(self.th)
        oy = self.y + G.sonar_offset_m * math.sin(self.th)
        best = (math.inf, 0.0)
        for a in np.radians(np.arange(-7, 7.5, 0.5)):
            d, _ = raycast(self.segments, self.circles, ox, oy, self.th + a)
            best = min(best, (d, a))
        d, a = best
        if not math.isfinite(d) or d > 4.5:
            return SonarReading(stamp=t, source="sonar", valid=False, status="no_echo")
        hx, hy = ox + d * math.cos(self.th + a) - self.x, oy + d * math.sin(self.th + a) - self.y
        rel = math.atan2(hy, hx) - self.th
        return SonarReading(stamp=t, source="sonar", valid=True,
                            distance=math.hypot(hx, hy) + self.rng.normal(0, 0.01),
                            sigma_distance=0.02, angle=rel + self.rng.normal(0, 1) * DEG,
                            sigma_angle=0.7 * DEG)

    def camera(self, t):
        d, a = self.ball_polar()
        if abs(a) > math.radians(100) or d > 4.5:
            return AbstractReading(stamp=t, source="camera", valid=False, status="lost")
        return AbstractReading(stamp=t, source="camera", valid=True,
                               distance=d + self.rng.normal(0, 0.05), sigma_distance=0.08,
                               angle=a + self.rng.normal(0, 0.3) * DEG, sigma_angle=0.5 * DEG)

    def move(self, move):
        f, left, dth = G.move_delta(move)
        self.x += f * math.cos(self.th) - left * math.sin(self.th)
        self.y += f * math.sin(self.th) + left * math.cos(self.th)
        self.th += dth


@pytest.mark.parametrize("scenario,offset_deg", [("empty", 40.0), ("empty", -30.0)])
def test_walk_to_the_ball_in_the_simulated_room(scenario, offset_deg):
    robot = SimRobot(scenario)
    robot.th += math.radians(offset_deg)  # start looking away from the ball
    fusion = Fusion()
    t, straight = 0.0, 0
    for seq in range(30):
        t += 2.0
        fusion.on_reading(robot.sonar(t))
        fusion.on_reading(robot.camera(t))
        est = fusion.estimate(t)
        truth = robot.ball_polar()
        assert est.target.valid
        assert est.target.distance == pytest.approx(truth[0], abs=0.15)
        assert est.target.angle == pytest.approx(truth[1], abs=2 * DEG)
        if est.behaviour == "straight_ahead":
            straight += 1
            assert abs(truth[1]) < 10 * DEG  # the sonar really looks at the ball
        if truth[0] < 0.6:
            break
        # a simple pilot on the fused estimate: face the ball, then walk
        a = est.target.angle
        move = "left" if a > 8 * DEG else "right" if a < -8 * DEG else "forward"
        robot.move(move)
        fusion.on_move_result(MoveResult(seq=seq, move=move, outcome="completed"))
    assert robot.ball_polar()[0] < 0.6
    assert straight >= 3
