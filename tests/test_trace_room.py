"""bench.trace_room: the per-cycle trace of a lock-step run, and its command line."""

from __future__ import annotations

import json
import math

import pytest

from bench.scenarios import _task
from bench.trace_room import main, trace


def test_trace_keeps_every_cycle_with_poses_state_and_move():
    run, result = trace(scenario="empty", max_moves=4)
    moves = [c for c in run.cycles if c.move is not None]
    assert len(moves) == result.moves == 4
    first = run.cycles[0]
    assert first.true[:2] == (1.0, 2.5) and first.error_m == 0.0  # the start pose of empty.toml
    assert all(c.state for c in run.cycles)
    assert all(c.outcome == "completed" and c.bumper == 0 for c in moves)
    last = moves[-1]
    # four moves toward a ball 3 m ahead: the robot went right (+x) and knows it
    assert last.true[0] > 1.0 and last.error_m < 0.1
    assert math.isclose(last.believed[0], last.true[0], abs_tol=0.1)


def test_trace_of_a_generated_room_is_the_benchmarks_run():
    run, result = trace(room=0, size=5.0, max_moves=6)
    bench = _task(("room", "5 m rooms", 5.0, "automatic", "harmonic", 0, 1, ()))
    assert run.scenario.name == bench["scenario"]
    # the benchmark's run is the same run: its first moves are the traced ones
    # (to a micrometre: the computation's real time enters the robot clock, so the last
    # digits of a pose may differ between two plays of the same run; CI saw one ulp)
    traced = [p[:2] for p in result.true_path]
    benched = [p[:2] for p in bench["_trace"].true_path[:7]]
    assert len(traced) == len(benched)
    for a, b in zip(traced, benched, strict=True):
        assert a == pytest.approx(b, abs=1e-6)


def test_command_line_prints_json_cycles_and_the_result(capsys, tmp_path):
    picture = tmp_path / "run.png"
    assert main(["--scenario", "empty", "--max-moves", "2", "--json", "--picture", str(picture)]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert lines[-1]["scenario"] == "empty" and lines[-1]["moves"] == 2
    assert {"t", "true", "believed", "state", "detail", "move", "bumper"} <= set(lines[0])
    assert picture.stat().st_size > 1000


def test_a_missing_scenario_is_one_line_and_exit_2(capsys):
    assert main(["--scenario", "no-such-room"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("trace_room:") and "\n" not in err


def test_settings_reach_the_planner_of_the_run_and_a_bad_one_is_named():
    from bench.scenarios import build_run, overrides_config
    from pneurob.blackboard.config import ConfigError

    run, _ = build_run("thesis", "empty", 5.0, "automatic", "harmonic", 0, 1,
                       settings=("planner.sight_line=false", "planner.ball_margin_m=0.2"))
    assert run.planner.config.sight_line is False
    assert run.planner.config.ball_margin_m == 0.2
    plain, _ = build_run("thesis", "empty", 5.0, "automatic", "harmonic", 0, 1)
    assert plain.planner.config.sight_line is True
    with pytest.raises(ConfigError, match="nope"):
        overrides_config(["planner.nope=1"])
    with pytest.raises(ConfigError, match="table.key=value"):
        overrides_config(["sight_line"])


def test_trace_command_line_refuses_a_bad_setting(capsys):
    assert main(["--scenario", "empty", "--set", "planner.growth_m=wide"]) == 2
    assert "growth_m" in capsys.readouterr().err
