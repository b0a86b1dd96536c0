"""``pneurob view`` on a running simulated robot, seen through a Foxglove WebSocket client.

The client speaks the protocol foxglove-sdk serves (subprotocol ``foxglove.sdk.v1``): it
checks the advertised channels and their schemas, subscribes, and validates a message of
every viewer kind against Foxglove's published JSON schemas (tests/data/foxglove-jsonschema).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from conftest import FULL_STACK, free_port, pid_alive, robot_running
from foxglove_client import SUBPROTOCOL, FoxgloveClient

from pneurob.cli import view as view_cli
from pneurob.viz.messages import schema_bytes
from pneurob.viz.translate import INPUT_KEYS, VIZ_TOPICS

DATA = Path(__file__).parent / "data" / "foxglove-jsonschema"


def foxglove_validator(name: str) -> jsonschema.Draft202012Validator:
    schema = json.loads((DATA / f"{name}.json").read_text())
    return jsonschema.Draft202012Validator(schema)


def validate(schema_name: str, payload: bytes) -> dict:
    message = json.loads(payload)
    if schema_name.startswith("foxglove."):
        foxglove_validator(schema_name).validate(message)
    else:
        jsonschema.Draft202012Validator(json.loads(schema_bytes(schema_name))).validate(message)
    return message


@contextlib.contextmanager
def view_running(robot, listen: int):
    proc = subprocess.Popen(
        [sys.executable, "-m", "pneurob.cli.main", "view", "--listen", str(listen), *robot.args()],
        cwd=robot.dir, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # the first line says where it listens
        assert f"ws://127.0.0.1:{listen}" in line, line + proc.stderr.read()[-2000:]
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        assert not pid_alive(proc.pid)


@pytest.fixture(scope="module")
def full_robot(tmp_path_factory):
    """One simulated robot with every agent, shared by this module's tests."""
    with robot_running(tmp_path_factory.mktemp("viewrobot"), agents=FULL_STACK) as robot:
        yield robot


@pytest.mark.slow  # a full-stack robot; waits for the planner's map
@pytest.mark.timeout(300)
def test_view_serves_every_kind_of_channel(full_robot):
    robot = full_robot
    listen = free_port()
    with view_running(robot, listen) as proc:
        client = FoxgloveClient(f"ws://127.0.0.1:{listen}")
        try:
            assert client.subprotocol == SUBPROTOCOL
            wanted = set(VIZ_TOPICS) | set(INPUT_KEYS)
            client.pump(15, until=lambda c: c.server_info and wanted <= set(c.topics()))
            assert client.server_info is not None
            assert client.server_info["capabilities"] == []  # nothing to publish or call
            topics = client.topics()
            assert wanted <= set(topics), sorted(wanted - set(topics))
            for topic, name in VIZ_TOPICS.items():
                assert topics[topic]["schemaName"] == name
                assert topics[topic]["encoding"] == "json"
                assert topics[topic]["schemaEncoding"] == "jsonschema"
            assert topics["/viz/camera"]["schema"] == (DATA / "foxglove.CompressedImage.json").read_text()
            client.subscribe(sorted(VIZ_TOPICS) + ["fusion/estimate", "camera/frame"])
            for garbage in (b"not json", b'{"width": -1}', b"\xff"):  # the view must not die
                robot.bus.put_raw("camera/frame", garbage)
            # the planner publishes its map once a second, but not while a first solve
            # (numba compile on a loaded machine) holds its worker: allow for that
            # each transform is its own message on /viz/tf (the head's, the anchor's and the
            # robot's come from different inputs): wait for the two the test reads, not
            # merely for a first message on the topic
            def tf_frames(c) -> set[tuple[str, str]]:
                return {(t["parent_frame_id"], t["child_frame_id"])
                        for t in (json.loads(p) for _, p in c.received.get("/viz/tf", []))}

            client.pump(240, until=lambda c: set(VIZ_TOPICS) | {"fusion/estimate"}
                        <= set(c.received) and {("odom", "robot"), ("world", "robot_truth")}
                        <= tf_frames(c))
            missing = (set(VIZ_TOPICS) | {"fusion/estimate"}) - set(client.received)
            assert not missing, f"no message on {sorted(missing)}"
            for topic, name in VIZ_TOPICS.items():
                for _, payload in client.received[topic][:3]:
                    validate(name, payload)
            image = json.loads(client.received["/viz/camera"][0][1])
            assert image["format"] == "jpeg" and image["frame_id"] == "camera"
            grid = json.loads(client.received["/viz/map"][0][1])
            assert grid["column_count"] > 0 and grid["frame_id"] == "odom"
            frames = tf_frames(client)
            assert ("odom", "robot") in frames and ("world", "robot_truth") in frames
            agents = json.loads(client.received["/viz/agents"][-1][1])
            assert {a["agent"] for a in agents["agents"]} >= {"world", "motion", "planner"}
            estimate = json.loads(client.received["fusion/estimate"][0][1])
            assert "target" in estimate  # a project key passes through unchanged
            for _, payload in client.received.get("camera/frame", []):
                assert json.loads(payload)["jpeg"]  # the garbage was not passed on
        finally:
            client.close()
        assert proc.poll() is None, "the view died while serving"


def test_view_has_one_declared_read_only_interface():
    """Everything the view reads is declared in one place, and it never writes to the bus."""
    from pneurob.agents.registry import peers

    assert set(view_cli.VIEW_SUBSCRIPTIONS) == set(INPUT_KEYS)  # what the translation reads
    assert peers()["view"].outputs == ()
    assert view_cli.VIEW_QUERIES == ("supervisor/status",)
    source = Path(view_cli.__file__).read_text()
    for writer in (".publish(", ".put_raw(", ".put(", "declare_publisher", "ClientPublish"):
        assert writer not in source, writer


def test_view_without_a_robot_is_one_line(tmp_path):
    port = free_port()
    done = subprocess.run([sys.executable, "-m", "pneurob.cli.main", "view", "--port", str(port),
                           "--robot-id", "nobody", "--listen", str(free_port())],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "no pneurob supervisor" in lines[0], done.stderr


@pytest.mark.slow  # the same full-stack robot
@pytest.mark.timeout(300)
def test_live_recording_carries_viewer_channels_and_a_live_snapshot_draws(full_robot, tmp_path):
    robot = full_robot
    path = tmp_path / "live.mcap"
    done = robot.pneurob_cli("record", str(path), "--duration", "6", timeout=120)
    assert done.returncode == 0, done.stderr
    assert "for viewers" in done.stdout
    from pneurob.blackboard.recording import read_messages

    recorded = list(read_messages(path, viewer=True))
    topics = {m.key for m in recorded}
    assert {"/viz/camera", "/viz/scene", "/viz/tf", "/viz/agents", "/viz/readings"} <= topics
    assert {"camera/frame", "sim/truth", "supervisor/heartbeat"} <= topics  # bus keys as before
    for m in recorded:
        if m.key in VIZ_TOPICS:
            validate(VIZ_TOPICS[m.key], m.data)
    png = tmp_path / "live.png"
    done = robot.pneurob_cli("snapshot", "--out", str(png), "--wait", "20", timeout=120)
    assert done.returncode == 0, done.stderr
    import cv2

    from pneurob.viz import picture

    img = cv2.imread(str(png))
    assert img.shape == (picture.HEIGHT, picture.WIDTH, 3)
    x, y, w, h = picture.PANELS["camera"]
    camera = img[y + 28:y + h - 4, x + 4:x + w - 4]
    assert camera.std() > 10  # a real frame, not the empty panel


def _views_started_by(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and b"pneurob.cli.main\0view\0" in \
                    (stat.parent / "cmdline").read_bytes():
                kids.append(int(stat.parent.name))
        except OSError:  # gone meanwhile
            continue
    return kids


@pytest.mark.timeout(180)
def test_up_with_view_serves_and_goes_down_with_the_supervisor(tmp_path):
    from conftest import Robot

    listen = free_port()
    robot = Robot(tmp_path)  # the foundation's agents: world and motion
    original_args = robot.args
    try:
        robot.args = lambda: [*original_args(), "--view", str(listen)]  # only `up` sees it
        robot.start()
        robot.args = original_args
        robot.wait_running()
        deadline = time.monotonic() + 20
        view_pids: list[int] = []
        while not view_pids and time.monotonic() < deadline:  # spawned right after the agents
            view_pids = _views_started_by(robot.proc.pid)
            time.sleep(0.1)
        assert len(view_pids) == 1
        robot.known_pids.update(view_pids)  # cleanup ends it even if the test fails
        client = None
        deadline = time.monotonic() + 30
        while client is None:
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{listen}", open_timeout=2)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        try:
            client.pump(10, until=lambda c: {"/viz/tf", "/viz/agents"} <= set(c.topics()))
            client.subscribe(["/viz/tf", "/viz/agents", "/viz/behaviour"])
            client.pump(30, until=lambda c: {"/viz/tf", "/viz/agents"} <= set(c.received))
            assert {"/viz/tf", "/viz/agents"} <= set(client.received)
        finally:
            client.close()
        down = robot.supervisor_cli("down")
        assert down.returncode == 0, down.stderr
        robot.proc.wait(timeout=30)
        deadline = time.monotonic() + 15
        while pid_alive(view_pids[0]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not pid_alive(view_pids[0]), "the view outlived the supervisor"
    finally:
        robot.args = original_args
        robot.cleanup()
