"""Bounds on every input (issue 10): integer ranges, string and list lengths, a payload
size cap on every subscriber, and rejection logs that count instead of flooding."""

from __future__ import annotations

import json
import time

import msgspec
import pytest
from conftest import robot_running

from pneurob.blackboard.rejects import RejectLog
from pneurob.blackboard.schemas import (
    MAX_SEQ,
    EStop,
    Health,
    MoveCommand,
    SupervisorCommand,
    max_payload,
)

HUGE_SEQS = [2**64, 2**53, -1, int("9" * 4001)]


@pytest.mark.parametrize("seq", HUGE_SEQS, ids=["2^64", "2^53", "-1", "4001 digits"])
def test_out_of_range_seq_does_not_decode(seq: int) -> None:
    payload = b'{"seq": %d, "move": "forward", "source": "operator"}' % seq
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(payload, type=MoveCommand)
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(b'{"engaged": true, "seq": %d}' % seq, type=EStop)
    ok = msgspec.json.decode(b'{"seq": %d, "move": "forward"}' % MAX_SEQ, type=MoveCommand)
    assert ok.seq == MAX_SEQ


def test_strings_lists_and_pids_are_bounded() -> None:
    big = "x" * 10_000_000
    with pytest.raises(msgspec.ValidationError, match="length"):
        msgspec.json.decode(json.dumps({"command": "estop", "reason": big}), type=SupervisorCommand)
    with pytest.raises(msgspec.ValidationError, match="length"):
        msgspec.json.decode(json.dumps({"engaged": True, "reason": "y" * 201}), type=EStop)
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(b'{"agent": "fusion", "pid": 99999999999, "seq": 1}', type=Health)
    with pytest.raises(msgspec.ValidationError, match="length"):
        msgspec.json.decode(json.dumps({"agent": "a" * 65, "pid": 5, "seq": 1}), type=Health)
    assert max_payload("supervisor/command") <= 64 * 1024


class ListLog:
    def __init__(self) -> None:
        self.lines: list[dict] = []

    def warning(self, event: str, **fields) -> None:
        self.lines.append({"event": event, **fields})


def test_reject_log_counts_a_burst_in_one_line_per_interval() -> None:
    log = ListLog()
    rejects = RejectLog(log, interval_s=0.2)
    for i in range(5000):
        rejects.reject("k", f"bad {i}" + "z" * 1000)
    assert len(log.lines) == 1 and log.lines[0]["count"] == 1
    assert len(log.lines[0]["reason"]) <= 200
    time.sleep(0.4)  # the interval's summary line
    assert len(log.lines) == 2 and log.lines[1]["count"] == 4999
    assert log.lines[1]["reason"].startswith("bad 4999")
    rejects.reject("k", "later")  # a new interval: logged at once with its reason
    assert log.lines[-1]["reason"] == "later" and log.lines[-1]["count"] == 1
    rejects.close()


# --- the attacks on a running robot -----------------------------------------------------


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    with robot_running(tmp_path_factory.mktemp("bounds"), {"world": {"scenario": "empty"}}) as r:
        yield r


def motion_rejected(robot) -> int:
    return robot.feed("motion/health").latest().rejected


def log_events(robot, agent: str) -> list[dict]:
    path = robot.dir / "logs" / f"{agent}.jsonl"
    return [e for e in map(json.loads, path.read_text().splitlines())
            if e.get("event") == "rejected payload"]


def wait_rejected(robot, at_least: int, timeout: float = 5.0) -> int:
    deadline = time.monotonic() + timeout
    while (n := motion_rejected(robot)) < at_least and time.monotonic() < deadline:
        time.sleep(0.05)
    return n


def test_huge_seq_moves_do_not_run(robot) -> None:
    results = robot.feed("motion/result")
    lines = robot.daq()["lines"]
    before = motion_rejected(robot)
    for seq in HUGE_SEQS:
        robot.bus.put_raw("operator/move", b'{"seq": %d, "move": "left", "source": "operator"}'
                          % seq)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        assert not lines[0:4].any(), "a move with an out-of-range seq ran"
        time.sleep(0.002)
    assert wait_rejected(robot, before + len(HUGE_SEQS)) == before + len(HUGE_SEQS)
    assert not any(m.seq >= 2**53 for _, m in results.items)
    assert robot.move("left").outcome == "completed"
    assert robot.move("right").outcome == "completed"


def test_ten_megabyte_reason_is_dropped_before_decoding(robot) -> None:
    reason = "A" * 10_000_000
    payload = json.dumps({"command": "estop", "reason": reason}).encode()
    log_before = (robot.dir / "logs" / "supervisor.jsonl").stat().st_size
    robot.bus.put_raw("supervisor/command", payload)
    time.sleep(1.5)
    status = robot.status()
    assert status["estop"] is False  # neither the supervisor nor motion took it
    assert robot.daq()["lines"][0:4].tolist() == [0, 0, 0, 0]
    grown = (robot.dir / "logs" / "supervisor.jsonl").stat().st_size - log_before
    assert grown < 20_000, f"supervisor log grew by {grown} bytes"
    events = [e for e in log_events(robot, "supervisor") if "exceeds" in e["reason"]]
    assert events and "cap" in events[-1]["reason"]
    assert robot.move("forward").outcome == "completed"
    assert robot.move("backward").outcome == "completed"


def test_a_burst_of_rejected_messages_is_counted_not_logged_line_by_line(robot) -> None:
    time.sleep(1.2)  # a fresh rate-limit interval
    lines_before = len(log_events(robot, "motion"))
    rejected_before = motion_rejected(robot)
    sent = 0
    end = time.monotonic() + 0.12
    while time.monotonic() < end:
        robot.bus.put_raw("operator/move", b'{"seq": 1, "move": "jump"}')
        sent += 1
    assert sent > 50
    # zenoh may drop part of a flood on the way (congestion control): count what arrived
    rejected = wait_stable(robot)
    assert rejected - rejected_before > 50
    time.sleep(1.5)  # the interval's count line
    new = log_events(robot, "motion")[lines_before:]
    assert 1 <= len(new) <= 4, f"{len(new)} log lines for {rejected - rejected_before} rejects"
    assert sum(e["count"] for e in new) == rejected - rejected_before
    assert "jump" in new[0]["reason"]  # the first of the interval is logged with its reason


def wait_stable(robot, timeout: float = 20.0) -> int:
    """Motion's reject count once it has stopped growing."""
    deadline = time.monotonic() + timeout
    last = -1
    while time.monotonic() < deadline:
        time.sleep(0.5)
        n = motion_rejected(robot)
        if n == last:
            return n
        last = n
    return last
