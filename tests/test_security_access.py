"""Identities and least privilege (issue 10): the attacks as tests. Every session
authenticates with per-run credentials; the router allows each identity only what its
manifest declares; an unauthenticated client cannot even connect."""

from __future__ import annotations

import os
import signal
import stat
import threading
import time

import msgspec
import pytest
from conftest import Robot, robot_running

from pneurob.agents.registry import registry
from pneurob.blackboard.bus import Bus
from pneurob.blackboard.schemas import EStopRequest, Health, MoveCommand, SupervisorCommand
from pneurob.blackboard.session import read_identity
from pneurob.supervisor.access import OBSERVER, OPERATOR, access_control, grants


def as_identity(robot: Robot, name: str | None, password: str | None = None) -> Bus:
    """A client session of ``name`` with the run's credentials (or a given password)."""
    config = msgspec.structs.replace(robot.config.bus, connect_timeout_s=2.0)
    identity = None
    if name is not None:
        path = robot.dir / "credentials" / robot.robot_id / f"{name}.secret"
        identity = read_identity(path) if password is None else (name, password)
    return Bus(config, mode="client", identity=identity)


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    overlay = {"world": {"scenario": "empty"}, "supervisor": {"restart_intensity": 50}}
    with robot_running(tmp_path_factory.mktemp("access"), overlay) as r:
        yield r


def test_grants_follow_the_manifests() -> None:
    table = grants(registry().values())
    assert "motion/health" in table["motion"].puts and "world/health" not in table["motion"].puts
    assert "planner/move" in table["planner"].puts and "operator/move" not in table["planner"].puts
    assert table[OBSERVER].puts == ("operator/estop",)
    assert "supervisor/command" in table[OPERATOR].puts
    acl = access_control("pneurob/r1", table)
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    assert {s["id"] for s in acl["subjects"]} == set(table)
    put_rules = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["id"].endswith("-put")}
    assert put_rules["fusion-put"] == ["pneurob/r1/fusion/estimate", "pneurob/r1/fusion/health"]


def test_credentials_are_the_owners_only_and_per_run(robot: Robot) -> None:
    directory = robot.dir / "credentials" / robot.robot_id
    assert stat.S_IMODE(directory.stat().st_mode) == 0o700
    names = {p.stem for p in directory.glob("*.secret")}
    assert names == {"world", "motion", OPERATOR, OBSERVER}
    for path in directory.iterdir():
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path


def test_unauthenticated_or_wrong_password_cannot_even_read(robot: Robot) -> None:
    with pytest.raises(ConnectionError):
        as_identity(robot, None)
    with pytest.raises(ConnectionError):
        as_identity(robot, OPERATOR, password="guessed")
    with pytest.raises(ConnectionError):
        as_identity(robot, "intruder", password="x")


def test_forged_release_is_ignored(robot: Robot) -> None:
    robot.bus.publish("operator/estop", EStopRequest(reason="test"))
    robot.wait_for(lambda s: s["estop"], 5, "estop")
    try:
        for name in (OBSERVER, "world", "motion"):
            forger = as_identity(robot, name)
            try:
                time.sleep(0.2)
                for _ in range(3):
                    forger.publish("supervisor/command", SupervisorCommand(command="release"))
                    forger.publish("supervisor/command", SupervisorCommand(command="down"))
                time.sleep(0.5)
            finally:
                forger.close()
            status = robot.status()
            assert status["estop"] is True and status["state"] == "running", name
        assert robot.move("forward").outcome == "refused"
    finally:
        robot.bus.publish("supervisor/command", SupervisorCommand(command="release"))
    robot.wait_for(lambda s: not s["estop"], 5, "release by the operator")
    time.sleep(0.1)
    assert robot.move("forward").outcome == "completed"
    assert robot.move("backward").outcome == "completed"


def test_forged_moves_do_not_move_the_robot(robot: Robot) -> None:
    lines = robot.daq()["lines"]
    results = robot.feed("motion/result")
    for name in (OBSERVER, "world"):
        forger = as_identity(robot, name)
        try:
            time.sleep(0.2)
            for seq, key in enumerate(("operator/move", "planner/move", "operator/move")):
                forger.publish(key, MoveCommand(seq=900 + seq, move="left", source="operator"))
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                assert not lines[0:4].any(), f"a move forged by {name} ran"
                time.sleep(0.002)
        finally:
            forger.close()
    assert not any(900 <= m.seq < 903 for _, m in results.items)


def test_forged_health_does_not_keep_a_stopped_agent_alive(robot: Robot) -> None:
    """The attack: SIGSTOP motion, then answer the heartbeat for it with its pid."""
    status = robot.wait_running()
    pid = status["agents"]["motion"]["pid"]
    forger = as_identity(robot, "world")  # a real agent's identity, not motion's
    beats: list[int] = []
    forger.subscribe("supervisor/heartbeat", lambda beat: beats.append(beat.seq))
    stop = threading.Event()

    def forge() -> None:
        while not stop.is_set():
            if beats:
                forger.publish("motion/health", Health(agent="motion", pid=pid, seq=beats[-1]))
            time.sleep(0.02)

    thread = threading.Thread(target=forge)
    os.kill(pid, signal.SIGSTOP)
    thread.start()
    try:
        after = robot.wait_for(lambda s: s["agents"]["motion"]["pid"] not in (None, pid)
                               and s["agents"]["motion"]["state"] == "running", 10,
                               "motion replaced despite the forged health")
        assert "hung" in after["agents"]["motion"]["last_error"]
        assert beats, "the forger never saw a heartbeat"
    finally:
        stop.set()
        thread.join()
        forger.close()
        try:
            os.kill(pid, signal.SIGCONT)
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    robot.wait_running()
    assert robot.move("left").outcome == "completed"
    assert robot.move("right").outcome == "completed"


def test_observer_reads_and_stops_but_cannot_release(robot: Robot) -> None:
    observer = as_identity(robot, OBSERVER)
    try:
        payload = observer.query("supervisor/status", timeout=2.0)
        assert payload is not None and b'"robot_id"' in payload
        assert "motion" in observer.alive_agents(timeout=1.0)
        seen = threading.Event()
        observer.subscribe("sim/truth", lambda truth: seen.set())
        assert seen.wait(5.0)
        observer.publish("operator/estop", EStopRequest(reason="observer"))
        robot.wait_for(lambda s: s["estop"] and s["estop_reason"] == "observer", 5, "estop")
    finally:
        observer.close()
    out = robot.supervisor_cli("release")  # the operator's tool
    assert out.returncode == 0, out.stderr


def test_credentials_are_removed_by_down(robot_factory) -> None:
    r = robot_factory()
    directory = r.dir / "credentials" / r.robot_id
    assert (directory / "router.dictionary").exists()
    out = r.supervisor_cli("down")
    assert out.returncode == 0, out.stderr
    r.proc.wait(timeout=15)
    assert not directory.exists()
