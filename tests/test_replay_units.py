"""Replay without a robot: comparison, tolerances, the virtual clock, lives, salvage."""

from __future__ import annotations

import msgspec
import pytest

from pneurob.blackboard.bus import encode
from pneurob.blackboard.clock import VirtualClock
from pneurob.blackboard.compare import compare, field_diffs
from pneurob.blackboard.recording import Recorded, Recorder, read_recording
from pneurob.blackboard.replay import Instance, instances, replay
from pneurob.blackboard.schemas import (
    FLOAT_TOLERANCE,
    TIME_TOLERANCE_S,
    AbstractReading,
    Health,
    Heartbeat,
    MoveCommand,
    PlannerState,
    tolerance_for,
)


def _reading(distance: float, stamp: float = 100.0) -> AbstractReading:
    return AbstractReading(stamp=stamp, source="sonar", valid=True, distance=distance,
                           sigma_distance=0.01, angle=0.1, sigma_angle=0.01)


def test_tolerances_are_declared_with_the_schema():
    assert tolerance_for(AbstractReading, "distance") == FLOAT_TOLERANCE
    assert tolerance_for(AbstractReading, "stamp") == TIME_TOLERANCE_S  # inherited from Message
    assert tolerance_for(PlannerState, "solve_ms") is None  # measured time: not behaviour


def test_field_diffs_respect_tolerance_and_name_the_field():
    assert field_diffs(_reading(1.0), _reading(1.0 + FLOAT_TOLERANCE / 2)) == []
    diffs = field_diffs(_reading(1.0), _reading(1.01))
    assert [d.path for d in diffs] == ["distance"]
    assert diffs[0].recorded == 1.0 and diffs[0].replayed == 1.01
    # stamps agree within the time tolerance, not beyond it
    assert field_diffs(_reading(1.0, 100.0), _reading(1.0, 100.1)) == []
    assert [d.path for d in field_diffs(_reading(1.0, 100.0), _reading(1.0, 101.0))] == ["stamp"]
    a = PlannerState(state="planning", solve_ms=3.0, best_sequence=["forward"])
    b = PlannerState(state="planning", solve_ms=300.0, best_sequence=["left"])
    assert [d.path for d in field_diffs(a, b)] == ["best_sequence[0]"]


def test_compare_pairs_per_key_and_counts_missing_and_extra():
    rec = [("planner/move", 1.0, MoveCommand(seq=0, move="forward")),
           ("planner/move", 2.0, MoveCommand(seq=1, move="left")),
           ("planner/move", 3.0, MoveCommand(seq=2, move="left"))]
    rep = [("planner/move", 1.0, MoveCommand(seq=0, move="forward")),
           ("planner/move", 2.0, MoveCommand(seq=1, move="right"))]
    result = compare(rec, rep)
    assert (result.compared, result.differ, result.missing, result.extra) == (2, 1, 1, 0)
    assert result.diffs[0].key == "planner/move" and result.diffs[0].index == 1
    assert result.diffs[0].fields[0].path == "move"
    assert not result.identical
    assert compare(rec, rec).identical


def test_compare_flags_a_late_message_on_the_virtual_clock():
    rec = [("planner/move", 1.0, MoveCommand(seq=0, move="forward"))]
    rep = [("planner/move", 1.0 + 2 * TIME_TOLERANCE_S, MoveCommand(seq=0, move="forward"))]
    result = compare(rec, rep)
    assert result.differ == 1 and result.diffs[0].fields[0].path == "(time)"


def test_virtual_clock_only_moves_forward_when_told():
    clock = VirtualClock(time_scale=5.0, start=10.0)
    assert clock.now() == clock.stamp() == 10.0
    clock.set(9.0)
    assert clock.now() == 10.0  # never backwards
    clock.sleep(1.0)  # one nominal second at scale 5
    assert clock.now() == pytest.approx(10.2)


def test_instances_follow_pids_and_first_heartbeat():
    answers = [(1, Health(agent="fusion", pid=7, seq=-1)), (2, Health(agent="fusion", pid=7, seq=4)),
               (3, Health(agent="fusion", pid=7, seq=5)), (9, Health(agent="fusion", pid=8, seq=-1)),
               (10, Health(agent="fusion", pid=8, seq=30))]
    lives = instances(answers)
    assert lives == [Instance(7, 4, 1, 9), Instance(8, 30, 9, None)]


class _Counter:
    """A minimal agent: counts inputs, publishes one move per input seen while listening."""

    def __init__(self, rt, previous=None) -> None:
        self.rt = rt
        self.generation = 0 if previous is None else previous.generation + 1
        self.ticks = 0

    def start(self) -> None:
        self.rt.subscribe("planner/move", self.on_move)

    def on_move(self, move: MoveCommand) -> None:
        self.rt.publish("operator/move", MoveCommand(stamp=self.rt.clock.stamp(), seq=move.seq,
                                                     move=move.move, source="operator"))

    def tick(self) -> None:
        self.ticks += 1


class _Config:
    class clock:  # noqa: N801 - stands in for the config's [clock] table
        time_scale = 1.0


def _msg(key: str, t: float, message: msgspec.Struct) -> Recorded:
    return Recorded(key, int(t * 1e9), encode(message))


def test_replay_gates_inputs_on_the_first_heartbeat_and_restarts_lives():
    inputs = [
        _msg("planner/move", 1.0, MoveCommand(stamp=1.0, seq=1, move="forward")),  # before life
        _msg("supervisor/heartbeat", 2.0, Heartbeat(stamp=2.0, seq=3)),
        _msg("planner/move", 2.1, MoveCommand(stamp=2.1, seq=2, move="forward")),  # not listening
        _msg("supervisor/heartbeat", 2.2, Heartbeat(stamp=2.2, seq=4)),
        _msg("planner/move", 2.3, MoveCommand(stamp=2.3, seq=3, move="left")),  # heard
        _msg("supervisor/heartbeat", 5.0, Heartbeat(stamp=5.0, seq=5)),  # second life starts
        _msg("planner/move", 5.1, MoveCommand(stamp=5.1, seq=4, move="right")),  # heard at once
        Recorded("planner/move", int(5.2e9), b"{not json"),  # rejected, counted
    ]
    lives = [Instance(pid=1, first_seq=4, started_ns=int(1.5e9), ended_ns=int(5e9)),
             Instance(pid=2, first_seq=-1, started_ns=int(5e9), ended_ns=None)]
    run = replay(_Counter, "test", _Config, inputs, lives=lives)
    assert [p.message.seq for p in run.outputs] == [3, 4]
    assert [p.time_s for p in run.outputs] == pytest.approx([2.3, 5.1])
    assert run.rejected == 1 and run.inputs == 2


def test_a_life_whose_first_answer_reports_a_beat_listens_from_that_beat():
    """The live runtime listens from its first heartbeat and answers health only after it:
    an input that came between that beat and the answer was heard live, so it is heard in
    the replay too (a fusion replay differed on its first estimate without this)."""
    inputs = [
        _msg("supervisor/heartbeat", 1.0, Heartbeat(stamp=1.0, seq=26)),  # before the process
        _msg("supervisor/heartbeat", 2.0, Heartbeat(stamp=2.0, seq=27)),  # its first beat
        _msg("planner/move", 2.01, MoveCommand(stamp=2.01, seq=1, move="forward")),  # heard live
        _msg("supervisor/heartbeat", 2.1, Heartbeat(stamp=2.1, seq=28)),
        _msg("planner/move", 2.2, MoveCommand(stamp=2.2, seq=2, move="left")),
    ]
    answers = [(int(2.02e9), Health(agent="test", pid=7, seq=27))]  # its first answer: beat 27
    lives = instances(answers)
    assert lives[0].heard_before_answer and lives[0].first_seq == 27
    run = replay(_Counter, "test", _Config, inputs, lives=lives)
    assert [p.message.seq for p in run.outputs] == [1, 2]
    assert run.inputs == 2


def test_salvage_reports_how_much_was_lost(tmp_path):
    path = tmp_path / "cut.mcap"
    rec = Recorder(path)
    rec.add_metadata("pneurob.config", {"toml": "[clock]\ntime_scale = 2.0\n"})
    for i in range(3000):
        rec.add("supervisor/heartbeat", encode(Heartbeat(seq=i)), 1_000 + i)
    rec.finish()
    whole = read_recording(path)
    assert whole.complete and whole.warning is None and len(whole.messages) == 3000
    assert whole.metadata["pneurob.config"]["toml"].startswith("[clock]")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])  # cut a third off
    cut = read_recording(path)
    assert not cut.complete
    assert 0 < len(cut.messages) < 3000
    assert cut.lost_bytes > 0 and "lost the last" in (cut.warning or "")
    assert cut.metadata["pneurob.config"]["toml"].startswith("[clock]")  # found by salvage


def test_compare_realigns_around_a_message_the_recording_lost():
    def moves(times):
        return [("planner/move", t, MoveCommand(stamp=t, seq=0, move="forward")) for t in times]

    replayed = moves([1.0, 2.0, 3.0, 4.0])
    result = compare(moves([1.0, 3.0, 4.0]), replayed)  # the transport dropped the one at 2.0
    assert (result.compared, result.differ, result.missing, result.extra) == (3, 0, 0, 1)
    result = compare(replayed, moves([1.0, 2.0, 4.0]))
    assert (result.compared, result.differ, result.missing, result.extra) == (3, 0, 1, 0)
