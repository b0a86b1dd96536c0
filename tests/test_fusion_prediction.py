"""The prediction sensors (thesis Figs. 33-36): the four moves, signs, σ growth."""

from __future__ import annotations

import math

import pytest

from pneurob.agents.fusion.prediction import (
    SOURCE_TARGET,
    ObjectPrediction,
    PredictionError,
    predict_move,
    wrap_angle,
)
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import AbstractReading

STEP, TURN = 0.23, math.radians(16)


def test_turn_left_decreases_bearing_and_keeps_distance():
    d, a = predict_move(2.0, math.radians(10), "left")
    assert d == pytest.approx(2.0)
    assert a == pytest.approx(math.radians(10) - TURN)  # now 6 deg to the RIGHT: negative
    assert a < 0


def test_turn_right_increases_bearing():
    d, a = predict_move(2.0, math.radians(-10), "right")
    assert d == pytest.approx(2.0) and a == pytest.approx(math.radians(6))


@pytest.mark.parametrize("alpha_deg", [-60, -20, -3, 0, 3, 20, 60, 170])
def test_forward_matches_cosine_rule_and_keeps_sign(alpha_deg):
    d0, a0 = 1.5, math.radians(alpha_deg)
    d, a = predict_move(d0, a0, "forward")
    # the thesis's cosine rule (Fig. 35) for the distance
    assert d == pytest.approx(math.sqrt(d0**2 + STEP**2 - 2 * d0 * STEP * math.cos(a0)))
    # its acos formula gives |alpha|; ours keeps the sign
    cos_term = (d**2 + STEP**2 - d0**2) / (2 * d * STEP)
    assert abs(a) == pytest.approx(math.pi - math.acos(max(-1, min(1, cos_term))), abs=1e-9)
    assert math.copysign(1, a) == math.copysign(1, a0) or alpha_deg == 0
    # stepping towards an object off-axis makes its bearing larger
    if alpha_deg:
        assert abs(a) > abs(a0)


@pytest.mark.parametrize("alpha_deg", [-30, -5, 5, 30])
def test_backward_matches_cosine_rule_and_keeps_sign(alpha_deg):
    d0, a0 = 1.5, math.radians(alpha_deg)
    d, a = predict_move(d0, a0, "backward")
    assert d == pytest.approx(math.sqrt(d0**2 + STEP**2 - 2 * d0 * STEP * math.cos(math.pi - a0)))
    cos_term = (d**2 + STEP**2 - d0**2) / (2 * d * STEP)
    assert abs(a) == pytest.approx(math.acos(cos_term), abs=1e-9)
    assert math.copysign(1, a) == math.copysign(1, a0) and abs(a) < abs(a0)


def test_forward_then_backward_is_identity():
    d, a = predict_move(*predict_move(3.0, 0.4, "forward"), "backward")
    assert (d, a) == pytest.approx((3.0, 0.4))


def test_turns_wrap_behind_the_robot():
    d, a = predict_move(1.0, math.radians(175), "right")
    assert a == pytest.approx(math.radians(-169))
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)  # [-π, π): behind is -π


def test_unknown_move():
    with pytest.raises(PredictionError, match="unknown move"):
        predict_move(1.0, 0.0, "jump")


def _est(d=2.0, a=0.1, sd=0.03, sa=0.01):
    return AbstractReading(source="target", valid=True, distance=d, sigma_distance=sd, angle=a,
                           sigma_angle=sa)


def test_prediction_sigma_grows_from_2cm_base():
    p = ObjectPrediction(SOURCE_TARGET, geometry=RobotGeometry(), sigma_m=0.02,
                         sigma_growth_m=0.01, max_sigma_m=1.0)
    p.update(_est(sd=0.03), seen=True)
    p.apply_move("forward")
    r1 = p.reading(1.0)
    assert r1.valid and r1.source == SOURCE_TARGET
    assert r1.sigma_distance == pytest.approx(math.hypot(0.03, 0.02))
    p.apply_move("left")
    r2 = p.reading(2.0)
    assert r2.sigma_distance == pytest.approx(math.hypot(0.03, 0.02, 0.03))
    assert r2.sigma_angle > r1.sigma_angle
    # a fresh sighting resets the growth
    p.update(_est(sd=0.03), seen=True)
    p.apply_move("forward")
    assert p.reading().sigma_distance == pytest.approx(r1.sigma_distance)


def test_prediction_expires_when_too_uncertain():
    p = ObjectPrediction(SOURCE_TARGET, sigma_m=0.02, sigma_growth_m=0.05, max_sigma_m=0.2)
    p.update(_est(), seen=True)
    for _ in range(5):
        p.apply_move("forward")
    r = p.reading()
    assert not r.valid and r.distance is None


def test_invalid_estimate_forgets():
    p = ObjectPrediction(SOURCE_TARGET)
    p.update(_est(), seen=True)
    p.update(AbstractReading(source="target", valid=False, status="lost"))
    assert not p.reading().valid
    p.apply_move("forward")  # nothing to carry: still fine
    assert not p.reading().valid
