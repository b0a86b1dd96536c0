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


@pytest.mark.timeout(300)
def test_view_serves_every_kind_of_channel(tmp_path):
    with robot_running(tmp_path, agents=FULL_STACK) as robot:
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
                client.subscribe(sorted(VIZ_TOPICS) + ["fusion/estimate"])
                # the planner publishes its map once a second, but not while a first solve
                # (numba compile on a loaded machine) holds its worker: allow for that
                client.pump(240, until=lambda c: set(VIZ_TOPICS) | {"fusion/estimate"}
                            <= set(c.received))
                missing = (set(VIZ_TOPICS) | {"fusion/estimate"}) - set(client.received)
                assert not missing, f"no message on {sorted(missing)}"
                for topic, name in VIZ_TOPICS.items():
                    for _, payload in client.received[topic][:3]:
                        validate(name, payload)
                image = json.loads(client.received["/viz/camera"][0][1])
                assert image["format"] == "jpeg" and image["frame_id"] == "camera"
                grid = json.loads(client.received["/viz/map"][0][1])
                assert grid["column_count"] > 0 and grid["frame_id"] == "odom"
                frames = {(t["parent_frame_id"], t["child_frame_id"])
                          for t in (json.loads(p) for _, p in client.received["/viz/tf"])}
                assert ("odom", "robot") in frames and ("world", "robot_truth") in frames
                agents = json.loads(client.received["/viz/agents"][-1][1])
                assert {a["agent"] for a in agents["agents"]} >= {"world", "motion", "planner"}
                estimate = json.loads(client.received["fusion/estimate"][0][1])
                assert "target" in estimate  # a project key passes through unchanged
            finally:
                client.close()
            assert proc.poll() is None, "the view died while serving"


def test_view_has_one_declared_read_only_interface():
    """Everything the view reads is declared in one place, and it never writes to the bus."""
    assert set(view_cli.VIEW_SUBSCRIPTIONS) == set(INPUT_KEYS)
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
