"""Bad input on every subscribed key, bad configuration, bad scenarios: a clear error, no death."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from conftest import Robot, robot_running, shm_segments

from pneurob.blackboard.bus import encode
from pneurob.blackboard.schemas import Health, MoveCommand, SupervisorCommand

BAD_PAYLOADS = [
    b"",
    b"garbage",
    b"{",
    b"[]",
    b"\xff\xfe\x00",
    b'{"seq": 1, "move": "jump", "source": "operator"}',  # unknown move name
    b'{"seq": 1, "move": "forward", "stamp": 1e999}',  # infinite number
    b'{"seq": 1, "move": "forward", "stamp": NaN}',  # NaN is not JSON at all
    b'{"seq": "one", "move": "forward"}',
    b'{"seq": 1, "move": "forward", "surprise": true}',
    b'{"seq": 5, "estop": "yes"}',
    b'{"engaged": 1.5e999}',
    b'{"command": "self-destruct"}',
    encode(Health(agent="motion", pid=1, seq=1)),  # a valid message of the wrong schema
    encode(MoveCommand(seq=1, move="forward")),
    encode(SupervisorCommand(command="down"))[:-3],  # truncated
]
MOTION_KEYS = ["supervisor/heartbeat", "supervisor/estop", "operator/estop", "planner/move",
               "operator/move"]  # motion hears e-stop requests directly (its fast path)
SUPERVISOR_KEYS = ["supervisor/command", "world/health", "motion/health"]


def is_valid_for(key: str, payload: bytes) -> bool:
    from pneurob.blackboard.bus import decode

    try:
        decode(key, payload)
        return True
    except Exception:
        return False


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    # bus.auth off: the test plays a compromised agent that publishes garbage on any key (with
    # access control on, most of these keys would not even reach the agents)
    with robot_running(tmp_path_factory.mktemp("badinput"),
                       {"world": {"scenario": "empty"}, "bus": {"auth": False}}) as r:
        yield r


def log_events(robot: Robot, agent: str, event: str) -> list[dict]:
    lines = (robot.dir / "logs" / f"{agent}.jsonl").read_text().splitlines()
    return [e for e in map(json.loads, lines) if e.get("event") == event]


def test_bad_payloads_on_every_subscribed_key_are_counted_and_logged(robot: Robot) -> None:
    before = robot.wait_running()
    health = robot.feed("motion/health")
    rejected_before = health.latest().rejected
    expected = {}
    for key in dict.fromkeys(MOTION_KEYS + SUPERVISOR_KEYS):  # each key once
        bad = [p for p in BAD_PAYLOADS if not is_valid_for(key, p)]
        assert len(bad) >= len(BAD_PAYLOADS) - 1
        expected[key] = len(bad)
        for payload in bad:
            robot.bus.put_raw(key, payload)
    motion_expected = sum(expected[k] for k in MOTION_KEYS)
    deadline = time.monotonic() + 5
    while True:
        rejected = health.latest().rejected - rejected_before
        if rejected >= motion_expected or time.monotonic() > deadline:
            break
    assert rejected == motion_expected
    # every key's rejects are in the right agent's log, with the key and a reason; the log
    # is rate-limited (a line with a count per interval), so add the counts up
    def counted(agent: str, keys: list[str]) -> tuple[dict[str, int], list[dict]]:
        events = log_events(robot, agent, "rejected payload")
        counts = {k: sum(e.get("count", 1) for e in events
                         if e["key"] == f"pneurob/{robot.robot_id}/{k}") for k in keys}
        return counts, events

    deadline = time.monotonic() + 5
    while True:
        motion_counts, motion_log = counted("motion", MOTION_KEYS)
        supervisor_counts, supervisor_log = counted("supervisor", SUPERVISOR_KEYS)
        done = all(motion_counts[k] >= expected[k] for k in MOTION_KEYS) and \
            all(supervisor_counts[k] >= expected[k] for k in SUPERVISOR_KEYS)
        if done or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    for key in MOTION_KEYS:
        assert motion_counts[key] == expected[key], key
    assert all(e["reason"] and e["agent"] == "motion" for e in motion_log)
    for key in SUPERVISOR_KEYS:
        assert supervisor_counts[key] == expected[key], key
    # nobody died, nobody was restarted, and the robot still walks
    after = robot.wait_running()
    assert after["pid"] == before["pid"] and robot.proc.poll() is None
    for name in ("world", "motion"):
        assert after["agents"][name]["pid"] == before["agents"][name]["pid"]
        assert after["agents"][name]["restarts"] == before["agents"][name]["restarts"]
    assert after["estop"] is False
    assert robot.move("forward").outcome == "completed"
    assert robot.move("backward").outcome == "completed"


def test_spoofed_health_does_not_hide_a_dead_agent(robot: Robot) -> None:
    """A well-formed Health with a foreign pid is ignored (only the child's own pid counts)."""
    before = robot.wait_running()
    for _ in range(5):
        robot.bus.publish("motion/health", Health(agent="motion", pid=1, seq=0))
    assert robot.wait_running()["agents"]["motion"]["pid"] == before["agents"]["motion"]["pid"]


def test_unknown_key_and_raw_echo_of_invalid_payloads(robot: Robot) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "pneurob.cli.main", "echo", "operator/move", "--count", "1",
         "--json", "--timeout", "10", *robot.args()],
        cwd=robot.dir, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # keep publishing until echo, however slow to start, has subscribed and printed
        deadline = time.monotonic() + 15
        while proc.poll() is None and time.monotonic() < deadline:
            robot.bus.put_raw("operator/move", b'{"seq": 1, "move": "jump"}')
            time.sleep(0.2)
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    line = json.loads(out.strip().splitlines()[0])
    assert line["key"] == "operator/move" and "error" in line


# --- configuration and scenario errors at start ---------------------------------------------


def up(tmp_path, overlay: dict | None = None, text: str | None = None):
    """Run ``up`` expecting it to fail at once; cleans up if it did not."""
    r = Robot(tmp_path, overlay)
    if text is not None:
        r.config_path.write_text(text)
    try:
        out = r.supervisor_cli("up", timeout=30)
    finally:
        for name in shm_segments(r.robot_id):  # only if up wrongly got that far
            from pneurob.blackboard import shm

            shm.unlink_segment(name)
    return r, out


def message_lines(stderr: str) -> list[str]:
    """The stderr lines that are not structured log records (JSON)."""
    lines = []
    for line in stderr.strip().splitlines():
        try:
            json.loads(line)
        except ValueError:
            lines.append(line)
    return lines


@pytest.mark.parametrize("text, key", [
    ('[motion]\npoll_hz = "fast"\n', "motion.poll_hz"),
    ("[motion]\nturbo = true\n", "unknown key 'motion.turbo'"),
    ('[supervisor.agents.motion]\nrestart = "sometimes"\n', "supervisor.agents.motion.restart"),
    ("[supervisor]\nrestart_period_s = -1.0\n", "supervisor.restart_period_s"),
])
def test_up_with_a_bad_config_is_one_line(tmp_path, text, key) -> None:
    r, out = up(tmp_path, text=text)
    assert out.returncode == 2
    assert key in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert shm_segments(r.robot_id) == []


def test_pneurob_and_agents_report_bad_config_in_one_line(workdir, config_writer, robot_id,
                                                          port) -> None:
    path = config_writer({"motion": {"poll_hz": 10.0}})
    ids = ["--robot-id", robot_id, "--port", str(port)]
    move = subprocess.run([sys.executable, "-m", "pneurob.cli.main", "move", "forward",
                           "--config", str(path), *ids], capture_output=True, text=True,
                          timeout=30)
    assert move.returncode == 2 and "motion.poll_hz: must be >= 100" in move.stderr
    assert "Traceback" not in move.stderr
    agent = subprocess.run([sys.executable, "-m", "pneurob.agents.motion.process",
                            "--config", str(path), *ids], capture_output=True, text=True,
                           timeout=30)
    assert agent.returncode == 2 and "motion.poll_hz" in agent.stderr
    assert len(agent.stderr.strip().splitlines()) == 1


def test_up_with_robot_inside_an_obstacle_is_a_clear_error(tmp_path) -> None:
    scenario = tmp_path / "stuck.toml"
    scenario.write_text(
        "[room]\nwidth = 4.0\nheight = 4.0\n[robot]\nx = 1.0\ny = 1.0\n"
        "[ball]\nx = 3.0\ny = 3.0\n[[circles]]\nx = 1.2\ny = 1.0\nradius = 0.4\n")
    r, out = up(tmp_path, {"world": {"scenario": str(scenario)}})
    assert out.returncode == 2
    lines = message_lines(out.stderr)
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    assert "world.scenario" in lines[0] and "inside or touching an obstacle" in lines[0]
    assert shm_segments(r.robot_id) == []


def test_up_with_unknown_scenario_is_a_clear_error(tmp_path) -> None:
    r, out = up(tmp_path, {"world": {"scenario": "atlantis"}})
    assert out.returncode == 2 and "unknown scenario 'atlantis'" in out.stderr
    assert len(message_lines(out.stderr)) == 1
    assert shm_segments(r.robot_id) == []


def test_up_on_a_busy_port_is_a_clear_error(tmp_path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        r = Robot(tmp_path)
        r.port = s.getsockname()[1]
        out = r.supervisor_cli("up", timeout=60)
    assert out.returncode == 2 and "cannot open a zenoh router" in out.stderr
    assert "Traceback" not in out.stderr
    assert shm_segments(r.robot_id) == []
