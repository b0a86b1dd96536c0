"""Fusion driven by synthetic sonar/camera readings: estimates follow the truth, gate cases."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from pneurob.agents.fusion.config import FusionConfig
from pneurob.agents.fusion.fusion import Fusion
from pneurob.agents.fusion.prediction import displace
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult, SonarReading

DEG = math.radians(1)
SONAR_FOV = 7 * DEG
BALL_RADIUS = FusionConfig().target_radius_m


class World:
    """Ball and an optional obstacle in polar robot coordinates, with the thesis's sensors."""

    def __init__(self, ball, obstacle=None, seed=0, camera_ok=True):
        self.ball, self.obstacle = ball, obstacle
        self.rng = np.random.default_rng(seed)
        self.camera_ok = camera_ok
        self.g = RobotGeometry()

    def move(self, move):
        fwd, left, turn = self.g.move_delta(move)
        self.ball = displace(*self.ball, fwd, left, turn)
        if self.obstacle:
            self.obstacle = displace(*self.obstacle, fwd, left, turn)

    def sonar(self, stamp):
        # the echo comes from the ball's near surface, a radius before its centre
        ball = (self.ball[0] - BALL_RADIUS, self.ball[1])
        seen = [o for o in (ball, self.obstacle) if o and abs(o[1]) <= SONAR_FOV]
        if not seen:
            return SonarReading(stamp=stamp, source="sonar", valid=False, status="no_echo")
        d, a = min(seen)
        return SonarReading(stamp=stamp, source="sonar", valid=True,
                            distance=d + self.rng.normal(0, 0.01), sigma_distance=0.02,
                            angle=a + self.rng.normal(0, 1.0) * DEG, sigma_angle=0.6 * DEG)

    def camera(self, stamp):
        if not self.camera_ok or abs(self.ball[1]) > math.radians(100):
            return AbstractReading(stamp=stamp, source="camera", valid=False, status="lost")
        d, a = self.ball
        return AbstractReading(stamp=stamp, source="camera", valid=True,
                               distance=d + self.rng.normal(0, 0.05), sigma_distance=0.08,
                               angle=a + self.rng.normal(0, 0.3) * DEG, sigma_angle=0.5 * DEG)

    def feed(self, fusion, stamp):
        fusion.on_reading(self.sonar(stamp))
        fusion.on_reading(self.camera(stamp))
        return fusion.estimate(stamp)


def _near(r: AbstractReading, truth, dtol=0.1, atol=3 * DEG):
    assert r.valid
    assert r.distance == pytest.approx(truth[0], abs=dtol)
    assert r.angle == pytest.approx(truth[1], abs=atol)


def test_sonar_on_target():
    w = World(ball=(2.0, 2 * DEG))
    e = w.feed(Fusion(), 1.0)
    assert e.gate["sonar_on_target"] and e.behaviour == "straight_ahead"
    _near(e.target, w.ball, dtol=0.04)
    assert e.weights["target_distance"]["sonar"] > e.weights["target_distance"]["camera"] > 0
    assert not e.obstacle.valid and e.obstacle.distance is None
    assert len(e.firing["target_distance"]) == 16


def test_sonar_on_obstacle():
    w = World(ball=(3.0, 1 * DEG), obstacle=(1.2, 0.0))
    e = w.feed(Fusion(), 1.0)
    g = e.gate
    assert not g["sonar_on_target"] and g["sonar_on_obstacle"] and e.behaviour == "plan"
    assert e.weights["target_distance"]["sonar"] == 0.0
    _near(e.target, w.ball, dtol=0.2)
    _near(e.obstacle, w.obstacle, dtol=0.04, atol=4 * DEG)


def test_camera_lost_without_memory_only_obstacle():
    w = World(ball=(2.0, 0.0), camera_ok=False)
    e = w.feed(Fusion(), 1.0)
    assert not e.target.valid and e.target.distance is None and e.target.angle is None
    assert e.obstacle.valid  # the sonar sees *something*; without the camera it is an obstacle


def test_camera_lost_with_prediction_sonar_is_on_target():
    w = World(ball=(2.5, 1 * DEG))
    f = Fusion()
    w.feed(f, 1.0)
    w.move("forward")
    f.on_move_result(MoveResult(seq=1, move="forward", outcome="completed"))
    w.camera_ok = False
    e = w.feed(f, 2.0)
    assert not e.gate["camera_sees_target"] and e.gate["sonar_on_target"]
    assert e.weights["target_distance"]["predicted_target"] > 0
    _near(e.target, w.ball, dtol=0.05)


def test_sonar_no_echo_camera_alone():
    w = World(ball=(2.0, 30 * DEG))
    e = w.feed(Fusion(), 1.0)
    assert not e.gate["sonar_on_target"] and not e.gate["sonar_on_obstacle"]
    assert e.weights["target_distance"]["sonar"] == 0.0
    _near(e.target, w.ball, dtol=0.2, atol=1.5 * DEG)
    assert not e.obstacle.valid


def test_nothing_sees_the_target():
    f = Fusion()
    f.on_reading(SonarReading(stamp=1, source="sonar", valid=False, status="no_echo"))
    f.on_reading(AbstractReading(stamp=1, source="camera", valid=False, status="lost"))
    e = f.estimate(1.0)
    assert not e.target.valid and not e.obstacle.valid
    assert e.target.distance is None and e.behaviour == "plan"


def test_prediction_missing_new_reading_is_dropped():
    f = Fusion()
    w = World(ball=(2.0, 20 * DEG))
    w.feed(f, 1.0)
    f.on_move_result(MoveResult(seq=1, move="forward", outcome="completed"))
    w.ball = (3.5, 20 * DEG)  # the ball was moved away: the prediction is another object now
    e = w.feed(f, 2.0)
    assert not e.gate["predicted_target_kept"]
    assert e.weights["target_distance"]["predicted_target"] == 0.0
    _near(e.target, w.ball, dtol=0.2)


def test_obstacle_memory_survives_a_turn_out_of_sonar_view():
    w = World(ball=(3.0, 30 * DEG), obstacle=(1.0, 0.0))
    f = Fusion()
    e = w.feed(f, 1.0)
    assert e.obstacle.valid
    w.move("left")
    f.on_move_result(MoveResult(seq=1, move="left", outcome="completed"))
    e = w.feed(f, 2.0)
    assert e.gate["predicted_obstacle_kept"] and not e.gate["sonar_on_obstacle"]
    _near(e.obstacle, w.obstacle, dtol=0.05, atol=4 * DEG)
    assert e.obstacle.angle < 0  # turned left: the obstacle is now on the right


def test_obstacle_gone_from_sonar_view_is_forgotten():
    w = World(ball=(3.0, 30 * DEG), obstacle=(1.0, 0.0))
    f = Fusion()
    w.feed(f, 1.0)
    w.obstacle = None  # removed while the robot stands still: the sonar hears no echo
    e = w.feed(f, 2.0)
    assert not e.gate["predicted_obstacle_kept"] and not e.obstacle.valid


@pytest.mark.parametrize("outcome,moves", [("completed", True), ("recovered", True),
                                           ("reversed", False), ("aborted", False),
                                           ("refused", False)])
def test_only_displacing_outcomes_move_predictions(outcome, moves):
    f = Fusion()
    World(ball=(2.0, 0.0)).feed(f, 1.0)
    before = f.target_prediction.reading().distance
    f.on_move_result(MoveResult(seq=1, move="forward", outcome=outcome))
    after = f.target_prediction.reading().distance
    assert (after == pytest.approx(before - 0.23, abs=0.02)) if moves else after == before


@pytest.mark.parametrize("aggregation", ["sum", "max"])
def test_walk_to_the_ball_estimates_follow_truth(aggregation):
    w = World(ball=(3.5, 25 * DEG), obstacle=(1.5, -40 * DEG), seed=3)
    f = Fusion(FusionConfig(aggregation=aggregation))
    plan = ["left", "forward", "forward", "left", "forward", "forward", "forward", "right",
            "forward"]
    t = 0.0
    behaviours = []
    for seq, move in enumerate(plan):
        t += 2.0
        e = w.feed(f, t)
        behaviours.append(e.behaviour)
        _near(e.target, w.ball, dtol=0.15, atol=2 * DEG)
        msgspec.json.decode(msgspec.json.encode(e), type=FusionEstimate)  # publishable
        w.move(move)
        f.on_move_result(MoveResult(seq=seq, move=move, outcome="completed"))
    assert w.ball[0] < 2.5
    assert "straight_ahead" in behaviours and "plan" in behaviours


def test_stale_reading_is_ignored():
    f = Fusion(FusionConfig(max_reading_age_s=1.0))
    w = World(ball=(2.0, 0.0))
    f.on_reading(w.sonar(0.0))
    f.on_reading(w.camera(0.0))
    assert f.estimate(0.5).target.valid
    f2 = Fusion(FusionConfig(max_reading_age_s=1.0, sonar_hold_s=1.0))
    f2.on_reading(w.sonar(0.0))
    f2.on_reading(w.camera(0.0))
    e = f2.estimate(5.0)
    assert not e.target.valid and not e.obstacle.valid


def test_worked_example_sum_gives_sonar_more_weight_than_max():
    """Thesis Figs. 50-52 in spirit: agreeing K_VeryLarge rules add up with sum aggregation."""
    from pneurob.agents.fusion.config import RULES_DIR
    from pneurob.agents.fusion.rulefile import load_system

    inputs = {"us_distance": (1.8, 0.02), "us_distance_sigma": 0.02, "us_angle": (6.0, 2.0)}
    k = {agg: load_system(RULES_DIR / "target_distance.toml", aggregation=agg)
         .evaluate(inputs, outputs=["k_us"]).outputs["k_us"] for agg in ("sum", "max")}
    assert k["sum"] > k["max"] + 0.08


def _fused(sonar: SonarReading, camera: AbstractReading) -> FusionEstimate:
    """One estimate from a fresh fusion that has heard ``sonar`` and then ``camera``."""
    fusion = Fusion()
    fusion.on_reading(sonar)
    fusion.on_reading(camera)
    return fusion.estimate(1.0)


def test_a_sonar_series_between_two_objects_is_no_target_distance():
    """Regression (kill campaign run016, thesis room): the ball 0.63 m ahead per the camera,
    inside the pair's blanking; one sensor's echo came and went, so the series mixed 0.73 m
    and 1.35 m fixes: mean 0.88 m, σ 0.29 m. The gate let it onto the target (3σ covers
    everything), the fuzzy weights favoured it, the target came out at 0.82 m and the robot
    stepped into the ball. Such a series is only an obstacle reading."""
    camera = AbstractReading(stamp=1.0, source="camera", valid=True, distance=0.632,
                             sigma_distance=0.106, angle=0.189, sigma_angle=0.093)
    mixed = SonarReading(stamp=1.0, source="sonar", valid=True, distance=0.881,
                         sigma_distance=0.288, angle=0.023, sigma_angle=0.046,
                         different_objects=True)
    e = _fused(mixed, camera)
    assert not e.gate["sonar_on_target"] and e.gate["sonar_on_obstacle"]
    assert e.behaviour == "plan" and e.weights["target_distance"]["sonar"] == 0.0
    assert e.target.distance == pytest.approx(0.632, abs=0.01)
    assert e.obstacle.valid and e.obstacle.distance == pytest.approx(0.881, abs=0.01)
    # the same series with a single object's spread is the target, as before
    tight = msgspec.structs.replace(mixed, distance=0.78, sigma_distance=0.02)
    e = _fused(tight, camera)
    assert e.gate["sonar_on_target"] and e.weights["target_distance"]["sonar"] > 0


def test_a_sonar_reading_at_its_blanking_edge_is_no_target_distance():
    """Regression (long fault campaign run012, thesis room): the camera starved (CPU hogs),
    the sonar read the ball 0.73 m from the reference point, at the pair's blanking edge
    (0.30 m board + 0.45 m), where it reads anything nearer about that far (Table 1: close
    objects, the sonar fails). Fused as the target it put the ball 9 cm too far and the
    robot stepped into it. Such a reading is only an obstacle reading; beyond the edge the
    sonar is the target as before."""
    camera = AbstractReading(stamp=1.0, source="camera", valid=True, distance=0.80,
                             sigma_distance=0.05, angle=0.05, sigma_angle=0.02)
    edge = SonarReading(stamp=1.0, source="sonar", valid=True, distance=0.728,
                        sigma_distance=0.0013, angle=0.04, sigma_angle=0.01)

    e = _fused(edge, camera)
    assert not e.gate["sonar_on_target"] and e.gate["sonar_on_obstacle"]
    assert e.weights["target_distance"]["sonar"] == 0.0
    assert e.target.distance == pytest.approx(0.80, abs=0.01)
    beyond = msgspec.structs.replace(edge, distance=0.80)
    e = _fused(beyond, camera)
    assert e.gate["sonar_on_target"] and e.weights["target_distance"]["sonar"] > 0
