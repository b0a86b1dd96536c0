"""The whole robot on the simulator: every agent in its own process, walking to the ball.

One module-scoped run in the thesis room (time scale 20) records every key; the tests then
check what each agent contributed against the world's ground truth, which no agent reads.
Half-way the planner is SIGKILLed: its restart must continue on the map in shared memory.
"""

from __future__ import annotations

import math
import os
import signal
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
from conftest import FULL_STACK, Robot, robot_running

from pneurob.agents.sonar.cli import VirtualClock
from pneurob.agents.sonar.config import SonarConfig
from pneurob.agents.sonar.daq import make_daq
from pneurob.agents.sonar.procedure import SonarProcedure
from pneurob.blackboard import shm
from pneurob.blackboard.robot import RobotGeometry
from pneurob.sim.scenario import load_scenario

pytestmark = pytest.mark.slow  # the full walk in the thesis room (minutes)

RUN_TIMEOUT_S = 150.0
TERMINAL = ("reached", "unreachable", "boxed_in", "flat")


@dataclass
class Run:
    robot: Robot
    final_state: str = ""
    map_before_kill: dict | None = None
    map_after_restart: dict | None = None
    planner_restarted: bool = False
    moves_before_kill: int = 0
    notes: list[str] = field(default_factory=list)


def _grid_map(robot_id: str) -> dict:
    """The planner's map as a restarted planner finds it: trail, obstacles, pose."""
    segment = shm.attach_grid(robot_id)
    try:
        return segment.snapshot(("occupancy", "visits", "state"))
    finally:
        segment.close()


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory):
    directory = tmp_path_factory.mktemp("system")
    keys = ("sim/truth", "camera/reading", "sonar/reading", "fusion/estimate", "planner/state",
            "motion/result")
    with robot_running(directory, {"world": {"scenario": "thesis-room"}}, agents=FULL_STACK,
                       feeds=keys) as r:
        record = Run(r)
        results = r.feed("motion/result").items
        states = r.feed("planner/state").items
        deadline = time.monotonic() + RUN_TIMEOUT_S
        killed = False
        while time.monotonic() < deadline:
            if states and states[-1][1].state in TERMINAL:
                record.final_state = states[-1][1].state
                break
            if not killed and len(results) >= 4:
                killed = True
                record.moves_before_kill = len(results)
                record.map_before_kill = _grid_map(r.robot_id)
                pid = r.wait_running()["agents"]["planner"]["pid"]
                os.kill(pid, signal.SIGKILL)
                status = r.wait_for(lambda s, p=pid: s["agents"]["planner"]["pid"] not in (None, p)
                                    and s["agents"]["planner"]["state"] == "running", 15,
                                    "planner back")
                record.planner_restarted = status["agents"]["planner"]["restarts"] >= 1
                record.map_after_restart = _grid_map(r.robot_id)
            time.sleep(0.05)
        yield record


def _truth_at(run: Run, at: float):
    items = run.robot.feed("sim/truth").items
    best = min(items, key=lambda item: abs(item[0] - at))
    return best[1]


def _true_target(truth) -> tuple[float, float]:
    dx, dy = truth.ball.x - truth.robot.x, truth.ball.y - truth.robot.y
    bearing = math.atan2(dy, dx) - truth.robot.theta
    return math.hypot(dx, dy), math.atan2(math.sin(bearing), math.cos(bearing))


def _still(truth) -> bool:
    return not any(truth.valves)


def test_robot_reaches_the_ball(run: Run) -> None:
    assert run.final_state == "reached", run.robot.feed("planner/state").items[-3:]
    truth = run.robot.truth()
    distance, _ = _true_target(truth)
    assert distance < 0.9, f"planner says reached but the ball is {distance:.2f} m away"
    outcomes = [m.outcome for _, m in run.robot.feed("motion/result").items]
    assert "aborted" not in outcomes and "refused" not in outcomes
    assert 5 <= len(outcomes) <= 60


def test_planner_restart_continues_on_the_shared_map(run: Run) -> None:
    assert run.planner_restarted
    before, after = run.map_before_kill, run.map_after_restart
    assert before is not None and after is not None
    assert before["visits"].any(), "the robot's trail was not on the map before the kill"
    # what the first planner wrote is still there for the second one, pose included. The map
    # may have been re-centred in between: compare cells at the same odometry coordinates.
    res = shm.attach_grid(run.robot.robot_id).resolution
    dj = round((after["origin"][0] - before["origin"][0]) / res)
    di = round((after["origin"][1] - before["origin"][1]) / res)
    for name in ("visits", "occupancy"):
        old, new = before[name], after[name]
        h, w = old.shape
        rows = slice(max(0, di), min(h, h + di))
        cols = slice(max(0, dj), min(w, w + dj))
        moved = old[rows, cols]
        here = new[max(0, -di):max(0, -di) + moved.shape[0], max(0, -dj):max(0, -dj) + moved.shape[1]]
        assert np.all(here >= moved), name
    assert abs(after["state"][0] - before["state"][0]) < 0.5  # at most a step or two later
    assert np.hypot(*before["state"][:2]) > 0.5, "dead reckoning had not moved the pose"
    moves_after = len(run.robot.feed("motion/result").items) - run.moves_before_kill
    assert moves_after >= 1


def test_camera_readings_follow_the_truth_while_standing(run: Run) -> None:
    errors_d, errors_a = [], []
    for at, reading in run.robot.feed("camera/reading").items:
        if not reading.valid:
            continue
        truth = _truth_at(run, at)
        if not _still(truth):
            continue
        distance, bearing = _true_target(truth)
        errors_d.append(reading.distance - distance)
        errors_a.append(math.degrees(reading.angle - bearing))
    assert len(errors_d) >= 20, "the camera hardly ever saw the ball"
    assert np.median(np.abs(errors_a)) < 3.0
    assert np.median(np.abs(errors_d)) < 0.25


def _standalone_reading(truth):
    """The sonar algorithm alone, off the bus, at the robot's true pose."""
    clock = VirtualClock()
    config, geometry = SonarConfig(), RobotGeometry()
    pose = (truth.robot.x, truth.robot.y, truth.robot.theta)
    daq = make_daq(config, pose=lambda: pose, scenario=load_scenario("thesis-room"),
                   geometry=geometry, now=clock.now, sleep=clock.sleep)
    return SonarProcedure.from_daq(config, daq, geometry, now=clock.now,
                                   sleep=clock.sleep).measure().reading


def test_sonar_agent_on_the_bus_reads_what_the_algorithm_reads_alone(run: Run) -> None:
    """Pose plumbing, frames and the drop-readings-during-moves rule, end to end.

    The simulated echoes are noisy near the detection threshold (a door jamb may or may
    not answer), so most, not all, readings must agree with a fresh stand-alone one. The
    sonar measures once per stand-still, and with edge and corner echoes the two sensors
    often hear different objects (Fig. 27): those readings count too, by their distance
    (the nearer object's), not their arbitrary ±4° angle."""
    agree, checked, bad = 0, 0, []
    for at, reading in run.robot.feed("sonar/reading").items[:60]:
        truth = _truth_at(run, at)
        if not reading.valid or not _still(truth):
            continue
        alone = _standalone_reading(truth)
        checked += 1
        ok = alone.valid and abs(reading.distance - alone.distance) < 0.05
        agree += ok
        if not ok:
            bad.append((round(reading.distance, 3), round(alone.distance or -1, 3),
                        round(truth.robot.x, 3), round(truth.robot.y, 3),
                        round(math.degrees(truth.robot.theta), 1), reading.different_objects))
    assert checked >= 1  # the robot walks off quickly: few stationary single-object readings
    assert agree >= 0.7 * checked, f"{agree} of {checked} readings agree: {bad}"


def test_fused_target_follows_the_truth(run: Run) -> None:
    errors = []
    for at, estimate in run.robot.feed("fusion/estimate").items:
        if not estimate.target.valid:
            continue
        truth = _truth_at(run, at)
        if not _still(truth):
            continue
        distance, bearing = _true_target(truth)
        errors.append((estimate.target.distance - distance,
                       math.degrees(estimate.target.angle - bearing)))
    assert len(errors) >= 5
    d_err = np.median([abs(e[0]) for e in errors])
    a_err = np.median([abs(e[1]) for e in errors])
    assert d_err < 0.3 and a_err < 5.0, (d_err, a_err)


def test_camera_keeps_the_ball_once_locked(run: Run) -> None:
    """After the search found the ball the tracker keeps it through the walk (thesis ch. 4:
    the camera tracks while the robot moves, senses or thinks)."""
    readings = [m for _, m in run.robot.feed("camera/reading").items]
    first = next(i for i, m in enumerate(readings) if m.valid)
    after = readings[first:]
    share = sum(m.valid for m in after) / len(after)
    assert share > 0.8, f"the ball was in view in only {share:.0%} of readings after the lock"


def test_sonar_measure_reads_the_running_robot(run: Run) -> None:
    import json
    import subprocess
    import sys

    r = run.robot
    # --config: the robot's file names the directory of this run's credentials (the tool
    # authenticates as the observer, docs/security.md)
    out = subprocess.run([sys.executable, "-m", "pneurob.cli.main", "sonar", "measure", "--json",
                          "--config", str(r.config_path),
                          "--robot-id", r.robot_id, "--port", str(r.port), "--wait", "20"],
                         capture_output=True, text=True, timeout=60)
    assert "no robot running" not in out.stderr, out.stderr
    reading = json.loads(out.stdout)
    assert reading["source"] == "sonar" and "valid" in reading
    assert out.returncode == (0 if reading["valid"] else 1)
