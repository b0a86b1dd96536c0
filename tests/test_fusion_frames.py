"""Live-run findings: a sonar echo the gate cannot give to the target is an obstacle, and a
reading belongs to the frame it was taken in (dropped once the robot moves)."""

from __future__ import annotations

import math

import pytest
from test_fusion_gate import World

from pneurob.agents.fusion.config import FusionConfig
from pneurob.agents.fusion.fusion import Fusion, FusionError
from pneurob.blackboard.schemas import AbstractReading, MoveResult, SonarReading

DEG = math.radians(1)


def _sonar(stamp, d, a=0.0, sd=0.02):
    return SonarReading(stamp=stamp, source="sonar", valid=True, distance=d, sigma_distance=sd,
                        angle=a, sigma_angle=0.6 * DEG)


def _lost(stamp):
    return AbstractReading(stamp=stamp, source="camera", valid=False, status="lost")


def test_camera_searching_at_start_up_the_echo_is_an_obstacle():
    """The start-up case seen live: camera searching, sonar on the wall 1.76 m ahead."""
    f = Fusion()
    f.on_reading(_sonar(1.0, 1.76))
    f.on_reading(_lost(1.0))
    e = f.estimate(1.0)
    assert e.gate["sonar_on_obstacle"] and not e.gate["sonar_on_target"]
    assert not e.target.valid
    assert e.obstacle.valid and e.obstacle.distance == pytest.approx(1.76)
    assert e.weights["obstacle_distance"]["sonar"] > 0.5
    assert e.obstacle.sigma_distance == pytest.approx(0.02)  # the sonar's own σ, honestly


def test_camera_lost_echo_beyond_the_remembered_target_is_an_obstacle_too():
    """Camera lost, the target remembered 3 m ahead: a nearer echo is an obstacle in the way
    (the memory is kept); a farther one means the target is not where remembered."""
    w = World(ball=(3.0, 0.0))
    f = Fusion()
    w.feed(f, 1.0)  # both see the ball: the prediction now remembers it
    f.on_reading(_lost(2.0))
    f.on_reading(_sonar(2.0, 1.5))
    e = f.estimate(2.0)
    assert e.gate["sonar_on_obstacle"] and e.gate["predicted_target_kept"]
    assert e.obstacle.valid and e.obstacle.distance == pytest.approx(1.5, abs=0.01)
    assert e.target.valid and e.target.distance == pytest.approx(3.0, abs=0.15)
    f.on_reading(_sonar(3.0, 4.2))
    e = f.estimate(3.0)
    assert e.gate["sonar_on_obstacle"] and not e.gate["predicted_target_kept"]
    assert e.obstacle.valid and not e.target.valid


def test_sonar_held_while_still_beyond_the_camera_age():
    """Estimates between two sonar series (seconds apart) still carry the echo."""
    f = Fusion(FusionConfig(max_reading_age_s=3.0, sonar_hold_s=30.0))
    f.on_reading(_sonar(1.0, 1.76))
    f.on_reading(_lost(1.0))
    f.estimate(1.0)
    f.on_reading(_lost(9.0))
    e = f.estimate(9.0)
    assert e.gate["sonar_on_obstacle"] and e.weights["obstacle_distance"]["sonar"] > 0
    assert e.obstacle.distance == pytest.approx(1.76)
    assert not f.estimate(40.0).gate["sonar_on_obstacle"]  # beyond the hold


def test_a_move_drops_the_readings_of_the_old_frame():
    """After a step the 1.76 m echo is 1.53 m away: only the prediction may say so, and the
    old reading must not be gated against the moved prediction (it would look like a
    second object 23 cm behind the first)."""
    f = Fusion()
    f.on_reading(_sonar(1.0, 1.76))
    f.on_reading(_lost(1.0))
    f.estimate(1.0)
    f.on_move_result(MoveResult(seq=1, move="forward", outcome="completed", stamp=2.0))
    e = f.estimate(2.1)
    assert not e.gate["sonar_on_obstacle"] and e.gate["predicted_obstacle_kept"]
    assert e.obstacle.distance == pytest.approx(1.53, abs=1e-6)
    assert e.obstacle.sigma_distance > 0.02  # σ grew with the move
    # a reading taken before the move but delivered after it is dropped
    assert not f.on_reading(_sonar(1.9, 1.76))
    assert f.dropped == 1
    assert f.on_reading(_sonar(2.5, 1.54))
    e = f.estimate(2.5)
    assert e.gate["sonar_on_obstacle"] and e.gate["predicted_obstacle_kept"]
    assert e.obstacle.distance == pytest.approx(1.535, abs=0.01)


def test_readings_during_a_move_are_dropped_and_a_result_of_any_outcome_ends_it():
    f = Fusion()
    f.on_reading(_sonar(1.0, 1.76))
    f.on_motion(True, 1.5)
    assert f.readings["sonar"] is None
    assert not f.on_reading(_sonar(1.6, 1.7))
    f.on_motion(False, 2.0)  # e.g. an aborted move: no displacement known, frame ended
    assert not f.on_reading(_sonar(1.9, 1.7))
    assert f.on_reading(_sonar(2.1, 1.7))
    with pytest.raises(FusionError, match="finite"):
        f.on_motion(False, math.nan)
    with pytest.raises(FusionError, match="taken_at"):
        f.on_reading(_sonar(3.0, 1.7), taken_at=math.inf)
    assert f.estimate(3.0).obstacle.valid


def test_prediction_with_a_wrong_bearing_is_dropped_when_the_camera_sees():
    """Seen live: two turns reported complete, the robot stuck; the prediction's distance
    still agrees with the camera, its bearing is 32° off: not the same object."""
    w = World(ball=(0.5, 37 * DEG))
    f = Fusion()
    w.feed(f, 1.0)
    for seq in (1, 2):
        f.on_move_result(MoveResult(seq=seq, move="left", outcome="completed", stamp=2.0))
    e = w.feed(f, 3.0)  # the world did not turn
    assert not e.gate["predicted_target_kept"]
    assert e.target.angle == pytest.approx(37 * DEG, abs=2 * DEG)
