"""The supervisor's view of the control cycle (thesis Fig. 8), without a bus."""

from __future__ import annotations

import pytest

from pneurob.supervisor.cycle import CycleTracker, Deadlines

DEADLINES = Deadlines(sense=1.0, fuse=0.5, plan=0.5, move=2.0)


def test_stages_in_order_and_the_report_of_a_cycle():
    c = CycleTracker(time_scale=5.0)
    c.begin(now=0.0, wall=100.0)
    assert c.stage == "sense"
    c.on_sonar(now=0.4, started_wall=99.0)  # taken before the cycle began: not this cycle's
    assert c.stage == "sense"
    c.on_sonar(now=0.5, started_wall=100.1)
    c.on_estimate(now=0.52, sensed_at_wall=100.1)
    assert c.stage == "plan"
    c.on_move(now=0.6)
    assert c.stage == "move"
    report = c.on_result(now=1.0, wall=101.0)
    assert report is not None and c.stage == "sense"
    assert report.sense_ms == pytest.approx(500.0)
    assert report.fuse_ms == pytest.approx(20.0)
    assert report.plan_ms == pytest.approx(80.0)
    assert report.move_ms == pytest.approx(400.0)
    assert report.cycle_s == pytest.approx(0.6 * 5.0)  # robot seconds, result to next move


def test_a_stale_estimate_does_not_end_the_fuse_stage():
    c = CycleTracker(time_scale=1.0)
    c.begin(now=0.0, wall=10.0)
    c.on_sonar(now=0.1, started_wall=10.0)
    c.on_estimate(now=0.2, sensed_at_wall=9.0)  # built on a reading from before the move
    assert c.stage == "fuse"


def test_an_answer_without_a_move_needs_another_look_and_reached_ends_the_cycle():
    c = CycleTracker(time_scale=1.0)
    c.begin(now=0.0, wall=10.0)
    c.on_sonar(now=0.1, started_wall=10.0)
    c.on_estimate(now=0.2, sensed_at_wall=10.0)
    assert c.on_state(now=0.3, state="searching") is True
    assert c.stage == "sense" and c.waits == 1
    c.on_sonar(now=0.4, started_wall=10.35)
    c.on_estimate(now=0.5, sensed_at_wall=10.35)
    assert c.on_state(now=0.6, state="reached") is True
    assert c.stage == "done"


def test_a_state_that_names_its_move_counts_as_the_move_whatever_the_order():
    c = CycleTracker(time_scale=1.0)
    c.begin(now=0.0, wall=10.0)
    c.on_sonar(now=0.1, started_wall=10.0)
    c.on_estimate(now=0.2, sensed_at_wall=10.0)
    assert c.on_state(now=0.3, state="planning", moved=True) is False
    assert c.stage == "move"
    c.on_move(now=0.31)  # the move's own message, arriving after the state
    assert c.stage == "move"


def test_overdue_names_the_stage_past_its_deadline():
    c = CycleTracker(time_scale=1.0)
    c.begin(now=0.0, wall=10.0)
    assert c.overdue(0.9, DEADLINES) is None
    assert c.overdue(1.1, DEADLINES) == "sense"
    c.on_sonar(now=1.2, started_wall=10.0)
    assert c.overdue(1.6, DEADLINES) is None
    assert c.overdue(1.8, DEADLINES) == "fuse"
    c.restart_sense(now=2.0)  # the supervisor measures again: the robot waits
    assert c.stage == "sense" and c.overdue(2.5, DEADLINES) is None
