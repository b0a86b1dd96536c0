"""Record/replay: round trip, filtering, and salvage of a recording cut short."""

from __future__ import annotations

import msgspec
import pytest

from pneurob.blackboard.bus import encode
from pneurob.blackboard.recording import Recorder, RecordingError, read_messages
from pneurob.blackboard.schemas import Heartbeat, MoveCommand


def _write(path, n, finish=True):
    rec = Recorder(path)
    for i in range(n):
        rec.add("supervisor/heartbeat", encode(Heartbeat(seq=i)), 1_000 + i)
        rec.add("planner/move", encode(MoveCommand(seq=i, move="forward")), 1_000 + i)
    if finish:
        rec.finish()
    else:  # the writer is abandoned without finish(): only closed chunks reach the file
        rec._handle.flush()
    return rec


def test_round_trip_in_order_and_filtered(tmp_path):
    path = tmp_path / "r.mcap"
    _write(path, 50)
    everything = list(read_messages(path))
    assert len(everything) == 100
    assert [m.log_time_ns for m in everything] == sorted(m.log_time_ns for m in everything)
    moves = list(read_messages(path, keys=["planner/*"]))
    assert len(moves) == 50 and {m.key for m in moves} == {"planner/move"}
    decoded = msgspec.json.decode(moves[7].data, type=MoveCommand)
    assert decoded.seq == 7
    no_moves = list(read_messages(path, exclude=["planner/*"]))
    assert {m.key for m in no_moves} == {"supervisor/heartbeat"}


def test_truncated_recording_is_salvaged_up_to_last_chunk(tmp_path):
    path = tmp_path / "cut.mcap"
    # enough messages for several 64 KiB chunks, then the writer "dies" before finish()
    rec = _write(path, 3000, finish=False)
    rec._handle.close()
    salvaged = list(read_messages(path))
    assert 0 < len(salvaged) < 6000
    assert all(m.key in ("supervisor/heartbeat", "planner/move") for m in salvaged)


def test_not_a_recording_is_a_clear_error(tmp_path):
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"this is not mcap at all" * 10)
    with pytest.raises(RecordingError, match="not an MCAP recording"):
        list(read_messages(path))
    with pytest.raises(RecordingError, match="cannot read"):
        list(read_messages(tmp_path / "missing.mcap"))
