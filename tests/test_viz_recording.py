"""Recordings for Foxglove: viewer channels beside the bus keys, conversion of old files, and
the snapshot picture drawn from a recording.

The session here is synthetic but made of real messages (a JPEG frame, a planner map, sonar
and fused readings, move results, the truth), written the way ``pneurob record`` wrote files
before the viewer channels existed.
"""

from __future__ import annotations

import base64
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from pneurob.blackboard.bus import encode
from pneurob.blackboard.recording import Recorder, RecordingError, read_messages
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import (
    AbstractReading,
    BallTruth,
    CameraFrame,
    FusionEstimate,
    MotionState,
    MoveResult,
    PlannerMap,
    PlannerState,
    Pose,
    SonarReading,
    Truth,
)
from pneurob.viz import picture
from pneurob.viz.mapgrid import map_colours
from pneurob.viz.messages import schema_bytes
from pneurob.viz.record import ViewerRecorder, convert
from pneurob.viz.translate import VIZ_TOPICS, Translator

DATA = Path(__file__).parent / "data" / "foxglove-jsonschema"
T0 = 1_800_000_000.0
SECONDS = 20


def _jpeg() -> bytes:
    img = np.full((240, 320, 3), (200, 190, 180), np.uint8)
    img[150:] = (40, 80, 140)
    cv2.circle(img, (170, 130), 40, (20, 20, 200), -1)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _map(stamp: float, x: float) -> PlannerMap:
    h = w = 50
    yy, xx = np.mgrid[0:h, 0:w]
    potential = np.clip(255 - np.hypot(yy - 25, xx - 45) * 5, 1, 255).astype(np.uint8)
    occupancy = np.zeros((h, w), np.uint8)
    occupancy[10:20, 30:33] = 255  # a grown obstacle
    occupancy[30, 20] = 140  # a believed obstacle cell not yet grown
    return PlannerMap(stamp=stamp, width=w, height=h, resolution=0.1, origin_x=-1.0, origin_y=-2.5,
                      potential=potential.tobytes(), occupancy=occupancy.tobytes(),
                      robot_x=x, robot_y=0.0, robot_theta=0.0)


def _reading(source: str, stamp: float, distance: float, sigma: float) -> AbstractReading:
    return AbstractReading(stamp=stamp, source=source, valid=True, distance=distance,
                           sigma_distance=sigma, angle=0.1, sigma_angle=0.05)


def write_old_session(path: Path) -> int:
    """A recording as ``pneurob record`` wrote it before viewer channels: bus keys only."""
    rec = Recorder(path)
    jpeg = _jpeg()
    step = RobotGeometry().step_m
    x = 0.0
    for k in range(SECONDS):
        t = T0 + k
        ns = int(t * 1e9)
        d = 2.0 - x
        rec.add("sim/truth", encode(Truth(stamp=t, robot=Pose(x=1.0 + x, y=2.0, theta=0.0),
                                          ball=BallTruth(x=3.0, y=2.2, radius=0.12))), ns)
        rec.add("camera/frame", encode(CameraFrame(stamp=t, width=320, height=240, jpeg=jpeg)), ns + 1)
        sonar = SonarReading(stamp=t, source="sonar", valid=True, distance=d, sigma_distance=0.05,
                             angle=0.05, sigma_angle=0.06, pings_used=8)
        rec.add("sonar/reading", encode(sonar), ns + 2)
        rec.add("camera/reading", encode(_reading("camera", t, d + 0.02, 0.1 + 0.01 * k)), ns + 3)
        estimate = FusionEstimate(
            stamp=t, target=_reading("fused", t, d, 0.04 + 0.005 * k),
            obstacle=_reading("fused", t, d - 0.3, 0.08),
            weights={"target_distance": {"sonar": 0.2, "camera": 0.6, "predicted_target": 0.3}},
            gate={"camera_sees_target": True}, sensed_at=t)
        rec.add("fusion/estimate", encode(estimate), ns + 4)
        rec.add("planner/state", encode(PlannerState(stamp=t, state="planning",
                                                     best_sequence=["forward"])), ns + 5)
        rec.add("motion/state", encode(MotionState(stamp=t, state="moving" if k % 4 == 0 else "idle",
                                                   move="forward" if k % 4 == 0 else None)), ns + 6)
        if k % 4 == 3:
            x += step
            rec.add("motion/result", encode(MoveResult(stamp=t, seq=k, move="forward",
                                                       outcome="completed", dx=step)), ns + 7)
        if k % 5 == 0:
            rec.add("planner/map", encode(_map(t, x)), ns + 8)
        rec.add("supervisor/heartbeat", b'{"stamp":0.0,"seq":1,"estop":false}', ns + 9)
    rec.finish()
    return rec.count


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("rec")
    old, new = folder / "old.mcap", folder / "new.mcap"
    write_old_session(old)
    convert(old, new, Translator())
    return old, new


def _validator(name: str) -> jsonschema.Draft202012Validator:
    if name.startswith("foxglove."):
        schema = json.loads((DATA / f"{name}.json").read_text())
    else:
        schema = json.loads(schema_bytes(name))
    return jsonschema.Draft202012Validator(schema)


def test_converted_recording_has_foxglove_channels_that_validate(session):
    _, new = session
    seen: dict[str, int] = {}
    with open(new, "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            if not channel.topic.startswith("/viz/"):
                continue
            assert schema.name == VIZ_TOPICS[channel.topic]
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            if schema.name.startswith("foxglove."):  # Foxglove's own schema, unchanged
                assert json.loads(schema.data) == json.loads((DATA / f"{schema.name}.json").read_text())
            _validator(schema.name).validate(json.loads(message.data))
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    # every kind but the agent table (that comes from the supervisor's status query)
    assert set(seen) == set(VIZ_TOPICS) - {"/viz/agents"}
    assert seen["/viz/camera"] == SECONDS and seen["/viz/map"] == SECONDS // 5


def test_bus_keys_stay_exactly_as_recorded_for_replay(session):
    old, new = session
    before = [(m.key, m.log_time_ns, m.data) for m in read_messages(old)]
    after = [(m.key, m.log_time_ns, m.data) for m in read_messages(new)]
    assert after == before  # replay (read_messages) sees no viewer channel
    everything = list(read_messages(new, viewer=True))
    assert len(everything) > len(after) and any(m.key == "/viz/scene" for m in everything)


def test_viewer_messages_carry_the_picture_map_and_frames(session):
    _, new = session
    by_topic: dict[str, list[dict]] = {}
    for m in read_messages(new, viewer=True):
        if m.key.startswith("/viz/"):
            by_topic.setdefault(m.key, []).append(json.loads(m.data))
    image = by_topic["/viz/camera"][0]
    assert base64.b64decode(image["data"]) == _jpeg() and image["format"] == "jpeg"
    grid = by_topic["/viz/map"][0]
    cells = base64.b64decode(grid["data"])
    assert len(cells) == grid["row_stride"] * 50 and grid["cell_stride"] == 6
    rgba = np.frombuffer(cells, np.uint8).reshape(50, 50, 6)
    assert (rgba[15, 31, :3] == 0).all()  # a blocked cell is black
    assert rgba[25, 45, :3].tolist() != rgba[25, 5, :3].tolist()  # the field is colour-mapped
    assert grid["pose"]["position"]["x"] == -1.0 and grid["cell_size"]["x"] == 0.1
    # dead reckoning: the robot frame advances one step per completed forward move
    step = RobotGeometry().step_m
    last_robot = [t for t in by_topic["/viz/tf"] if t["child_frame_id"] == "robot"][-1]
    assert math.isclose(last_robot["translation"]["x"], 5 * step, abs_tol=1e-9)
    trail = [e for u in by_topic["/viz/scene"] for e in u["entities"] if e["id"] == "trail"][-1]
    assert len(trail["lines"][0]["points"]) == 6  # the start and five steps
    obstacles = [e for u in by_topic["/viz/scene"] for e in u["entities"] if e["id"] == "obstacles"][-1]
    widths = sorted(round(c["size"]["x"], 6) for c in obstacles["cubes"])
    assert widths == [0.1] + [0.3] * 10  # one cube per row of the wall, one for the lone cell
    fused = by_topic["/viz/fused"]
    assert len(fused) == SECONDS and fused[-1]["target_sigma_distance"] == pytest.approx(0.135)


def test_converted_twice_gives_the_same_channels(session, tmp_path):
    _, new = session
    again = tmp_path / "again.mcap"
    convert(new, again, Translator())

    def summary(path):
        return sorted((m.key, m.log_time_ns, m.data) for m in read_messages(path, viewer=True))

    assert summary(again) == summary(new)


def test_record_convert_command_and_its_errors(session, tmp_path):
    old, _ = session
    out = tmp_path / "cli.mcap"
    cmd = [sys.executable, "-m", "pneurob.cli.main", "record", "--convert"]
    done = subprocess.run(cmd + [str(old), str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "converted" in done.stdout and out.stat().st_size > old.stat().st_size
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file" * 20)
    for args in ([str(junk), str(tmp_path / "x.mcap")], [str(old), str(old)]):
        bad = subprocess.run(cmd + args, capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2
        assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert old.stat().st_size > 0  # never overwritten


def test_agent_table_is_recorded_as_a_viewer_channel(tmp_path):
    path = tmp_path / "status.mcap"
    rec = ViewerRecorder(path, Translator())
    status = {"robot_id": "r", "pid": 1, "estop": False, "estop_reason": "", "state": "running",
              "agents": {"motion": {"pid": 12, "state": "running", "restarts": 2, "last_error": "",
                                    "uptime_s": 3.0, "health": "running"}}}
    rec.add_status(json.dumps(status).encode(), 5)
    rec.add_status(b"{not json", 6)  # a bad answer is dropped, not recorded
    rec.finish()
    rows = [json.loads(m.data) for m in read_messages(path, viewer=True)]
    assert len(rows) == 1 and rows[0]["agents"][0] == {
        "agent": "motion", "pid": 12, "state": "running", "restarts": 2, "health": "running",
        "last_error": ""}
    _validator("pneurob.AgentTable").validate(rows[0])
    # a conversion cannot derive the table from bus keys: it copies it
    with pytest.raises(RecordingError, match="no bus messages"):
        convert(path, tmp_path / "none.mcap", Translator())
    write_old_session(tmp_path / "bus.mcap")
    both = ViewerRecorder(tmp_path / "both.mcap", Translator())
    for m in read_messages(tmp_path / "bus.mcap"):
        both.add(m.key, m.data, m.log_time_ns)
    both.add_status(json.dumps(status).encode(), int(T0 * 1e9) + 5)
    both.finish()
    convert(tmp_path / "both.mcap", tmp_path / "again.mcap", Translator())
    copied = [m.data for m in read_messages(tmp_path / "again.mcap", viewer=True) if m.key == "/viz/agents"]
    assert [json.loads(c) for c in copied] == [json.loads(m.data) for m in read_messages(
        tmp_path / "both.mcap", viewer=True) if m.key == "/viz/agents"]


def test_bad_payload_is_counted_not_translated():
    translator = Translator()
    assert translator.feed("camera/frame", b'{"width": "wide"}', 1) == []
    assert translator.feed("sonar/reading", b"\xff\xfe", 2) == []
    assert translator.rejected == 2
    assert translator.feed("no/such/key", b"{}", 3) == []


def test_map_colours_follow_the_log_field_and_black_obstacles():
    m = _map(T0, 0.0)
    rgba = map_colours(m)
    assert rgba.shape == (50, 50, 4) and (rgba[..., 3] == 255).all()
    assert (rgba[12, 31, :3] == 0).all()
    # viridis: high potential is yellow (red+green high), low is purple (blue above green)
    assert rgba[25, 45, 0] > 200 and rgba[25, 45, 1] > 200
    assert rgba[49, 0, 2] > rgba[49, 0, 1]


def _panel_pixels(img: np.ndarray, name: str) -> np.ndarray:
    x, y, w, h = picture.PANELS[name]
    return img[y + 28:y + h - 4, x + 4:x + w - 4]


def test_snapshot_from_a_recording_draws_every_panel(session, tmp_path):
    _, new = session
    out = tmp_path / "snap.png"
    done = subprocess.run([sys.executable, "-m", "pneurob.cli.main", "snapshot", "--from", str(new),
                           "--at", "15", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    img = cv2.imread(str(out))
    assert img.shape == (picture.HEIGHT, picture.WIDTH, 3)
    blank = np.full((picture.HEIGHT, picture.WIDTH, 3), picture.BG, np.uint8)
    blank_panel = np.full((10, 10, 3), picture.PANEL_BG, np.uint8)
    assert not np.array_equal(img, blank)
    for name in picture.PANELS:
        pixels = _panel_pixels(img, name)
        drawn = np.any(pixels != blank_panel[0, 0], axis=2).mean()
        assert drawn > 0.005, f"panel {name} is empty ({drawn:.4f} of its pixels drawn)"
    camera = _panel_pixels(img, "camera")
    assert (camera[..., 2] > 150).sum() > 1000  # the red ball of the frame is in the picture
    map_panel = _panel_pixels(img, "map")
    trail_red = (map_panel[..., 2] > 180) & (map_panel[..., 1] < 80) & (map_panel[..., 0] < 80)
    assert trail_red.sum() > 20  # the path is drawn on the map


def test_snapshot_at_an_earlier_time_shows_less(session, tmp_path):
    _, new = session
    translator_early, translator_late = Translator(), Translator()
    from pneurob.cli.snapshot import from_recording

    assert from_recording(translator_early, str(new), 3.5) == pytest.approx(3.5, abs=0.01)
    from_recording(translator_late, str(new), None)
    assert len(translator_early.state.series) == 4 and len(translator_late.state.series) == SECONDS
    assert len(translator_early.state.trail) < len(translator_late.state.trail)


def test_snapshot_argument_errors(tmp_path):
    cmd = [sys.executable, "-m", "pneurob.cli.main", "snapshot", "--out", str(tmp_path / "a.png")]
    for extra in (["--at", "3"], ["--from", str(tmp_path / "missing.mcap")]):
        done = subprocess.run(cmd + extra, capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_frames_without_a_scenario_anchor_odometry_at_the_first_truth():
    from pneurob.viz.scene import compose, inverse

    translator = Translator()
    start = Pose(x=1.0, y=2.0, theta=0.5)
    ball = BallTruth(x=3.0, y=2.0, radius=0.12)
    out = translator.feed("sim/truth", encode(Truth(stamp=T0, robot=start, ball=ball)), int(T0 * 1e9))
    anchor = [json.loads(v.data) for v in out if v.topic == "/viz/tf"
              and json.loads(v.data)["child_frame_id"] == "odom"][0]
    assert anchor["parent_frame_id"] == "world" and anchor["translation"]["x"] == 1.0
    assert anchor["rotation"]["z"] == pytest.approx(math.sin(0.25))
    step = RobotGeometry().step_m
    translator.feed("motion/result", encode(MoveResult(stamp=T0 + 1, seq=1, move="forward",
                                                       outcome="completed", dx=step)), int((T0 + 1) * 1e9))
    assert translator.state.pose == pytest.approx((step, 0.0, 0.0))
    # a true pose one step ahead along the start heading is the odometry pose: no drift
    ahead = (1.0 + step * math.cos(0.5), 2.0 + step * math.sin(0.5), 0.5)
    assert compose(inverse(translator.state.anchor), ahead) == pytest.approx((step, 0.0, 0.0))
    # a refused move moves nothing
    translator.feed("motion/result", encode(MoveResult(stamp=T0 + 2, seq=2, move="left",
                                                       outcome="refused")), int((T0 + 2) * 1e9))
    assert translator.state.pose == pytest.approx((step, 0.0, 0.0))
