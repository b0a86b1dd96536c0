"""Scenario files: the optional ball_moves key (continuous mode), old files unchanged."""

from __future__ import annotations

import pytest

from pneurob.sim.scenario import (
    Ball,
    BallScript,
    ScenarioError,
    load_scenario,
    parse_scenario,
    scenario_names,
)

BASE = {"room": {"width": 5.0, "height": 5.0}, "robot": {"x": 1.0, "y": 2.5},
        "ball": {"x": 4.0, "y": 2.5}}


def test_every_shipped_scenario_loads_and_old_files_need_no_new_key():
    for name in scenario_names():
        load_scenario(name)
    assert parse_scenario(dict(BASE)).ball_moves == []


def test_ball_moves_parse_in_order():
    s = parse_scenario({**BASE, "ball_moves": [{"x": 2.0, "y": 4.0, "within_m": 0.9, "delay_s": 5},
                                               {"x": 3.0, "y": 1.0, "at_s": 200}]})
    assert [(m.x, m.y, m.at_s, m.within_m, m.delay_s) for m in s.ball_moves] == [
        (2.0, 4.0, None, 0.9, 5.0), (3.0, 1.0, 200.0, None, 0.0)]


@pytest.mark.parametrize("move, words", [
    ({"x": 2.0, "y": 4.0}, "needs at_s or within_m"),
    ({"x": 2.0, "y": 4.0, "at_s": 1, "speed": 2}, "unknown key 'speed'"),
    ({"x": 9.0, "y": 4.0, "at_s": 1}, "outside the room"),
    ({"x": 2.0, "y": 4.0, "within_m": 0}, "within_m > 0"),
])
def test_bad_ball_moves_are_named(move, words):
    with pytest.raises(ScenarioError, match=words):
        parse_scenario({**BASE, "ball_moves": [move]})


def test_the_script_moves_the_ball_when_the_robot_comes_close_then_waits_the_delay():
    s = parse_scenario({**BASE, "ball_moves": [{"x": 2.0, "y": 4.0, "within_m": 1.0, "delay_s": 3},
                                               {"x": 3.0, "y": 1.0, "at_s": 50}]})
    script = BallScript(s.ball_moves)
    ball = s.ball
    assert script.step(0.0, (1.0, 2.5), ball) is None  # 3 m away
    assert script.step(10.0, (3.2, 2.5), ball) is None  # close: armed, the delay runs
    moved = script.step(13.0, (3.2, 2.5), ball)
    assert moved is not None and (moved.x, moved.y) == (2.0, 4.0) and script.done == 1
    ball = Ball(moved.x, moved.y)
    assert script.step(49.0, (3.2, 2.5), ball) is None
    assert script.step(50.0, (3.2, 2.5), ball).x == 3.0
    assert script.step(60.0, (3.2, 2.5), ball) is None and script.done == 2
    assert BallScript(s.ball_moves, done=2).step(99.0, (0, 0), ball) is None  # a restart
