"""Each operation mode (thesis ch. 8) end to end: ``pneurob-supervisor run`` on the simulator.

Short runs at scaled time in the empty room (the ball 3 m ahead) and, for the continuous
mode, a room whose ball is moved once the robot has come to it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w
from conftest import free_port, shm_segments, unique_robot_id

from pneurob.blackboard.recording import read_messages

TIME_SCALE = 8.0


def run(tmp_path: Path, *extra: str, timeout: float = 420) -> tuple[dict, list[str]]:
    robot_id, port = unique_robot_id(), free_port()
    command = [sys.executable, "-m", "pneurob.supervisor.cli", "run", "--robot-id", robot_id,
               "--port", str(port), "--time-scale", str(TIME_SCALE), "--json", *extra]
    try:
        done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True,
                              timeout=timeout)
    finally:  # whatever happened, nothing of this robot may be left behind
        subprocess.run([sys.executable, "-m", "pneurob.supervisor.cli", "down", "--robot-id",
                        robot_id, "--port", str(port)], cwd=tmp_path, capture_output=True,
                       timeout=60)
        assert shm_segments(robot_id) == []
    lines = done.stdout.strip().splitlines()
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(lines[-1]), lines[:-1]


def check_report(summary: dict, lines: list[str], scenario: str, mode: str) -> None:
    for key in ("scenario", "mode", "reached", "state", "moves", "contacts", "final_distance_m",
                "path_length_m", "cycle_s_p50", "compute_ms_p99", "wall_s"):
        assert key in summary, key
    assert summary["scenario"] == scenario and summary["mode"] == mode
    assert not any(line.lstrip().startswith("{") for line in lines), "a JSON line on the terminal"
    assert sum(1 for line in lines if line.lstrip().startswith("move ")) == summary["moves"]


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("mode", ["automatic", "blackboard"])
def test_a_mode_walks_to_the_ball_without_touching_it(tmp_path, mode):
    summary, lines = run(tmp_path, "--scenario", "empty", "--mode", mode, "--max-moves", "20",
                         "--out", str(tmp_path / "out"))
    check_report(summary, lines, "empty", mode)
    assert summary["reached"] and summary["state"] == "reached", summary
    assert summary["contacts"] == 0
    assert 0.48 < summary["final_distance_m"] <= 0.95  # short of the ball, not on it
    assert summary["cycles"] >= 1 and summary["cycle_s_p50"] > 0 and summary["compute_ms_p99"] > 0
    assert (tmp_path / "out" / "run.png").stat().st_size > 1000
    keys = {m.key for m in read_messages(tmp_path / "out" / "run.mcap")}
    assert {"motion/result", "supervisor/cycle", "planner/state", "sim/truth"} <= keys


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_continuous_mode_walks_again_when_the_ball_moves(tmp_path):
    room = {"name": "moved-ball", "room": {"width": 5.0, "height": 5.0},
            "robot": {"x": 1.0, "y": 2.5, "theta_deg": 0.0}, "ball": {"x": 2.6, "y": 2.5},
            "ball_moves": [{"x": 3.9, "y": 2.5, "within_m": 1.0, "delay_s": 6.0}]}
    path = tmp_path / "moved-ball.toml"
    path.write_text(tomli_w.dumps(room))
    summary, lines = run(tmp_path, "--scenario", str(path), "--mode", "continuous",
                         "--max-moves", "24", "--out", str(tmp_path / "out"), timeout=840)
    check_report(summary, lines, "moved-ball", "continuous")
    assert summary["reached"], summary
    moved_at = None
    after = 0
    for m in read_messages(tmp_path / "out" / "run.mcap", keys=["sim/truth", "motion/result"]):
        d = json.loads(m.data)
        if m.key == "sim/truth" and moved_at is None and math.isclose(d["ball"]["x"], 3.9):
            moved_at = m.log_time_ns
        elif m.key == "motion/result" and moved_at is not None:
            after += 1
    assert moved_at is not None, "the ball never moved"
    assert after >= 3, f"the robot walked only {after} moves after the ball moved"
