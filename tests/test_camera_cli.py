"""The camera CLI: tracking a never-seen video through OpenCV, and calibration."""

from __future__ import annotations

import json
import math
import tomllib

import pytest
from camera_helpers import write_video

from pneurob.cli.main import main


def run(argv, capsys):
    code = main(argv)  # the one dispatch of every pneurob command
    return code, capsys.readouterr()


def test_track_finds_ball_in_unseen_video(tmp_path, capsys):
    video = tmp_path / "ball.avi"
    truth = write_video(video)
    shows = tmp_path / "shown"
    code, out = run(["camera", "track", "--source", str(video), "--json",
                     "--show-out", str(shows)], capsys)
    assert code == 0
    lines = [json.loads(x) for x in out.out.splitlines()]
    assert len(lines) == len(truth)
    assert set(lines[0]) >= {"frame", "locked", "u", "v", "radius", "distance", "valid", "quality",
                             "reason", "candidates"}
    locked = [ln for ln in lines if ln["locked"]]
    assert len(locked) >= len(truth) - 3  # only the first frames may be spent locking
    for ln in locked:
        u, v, r = truth[ln["frame"]]
        assert math.hypot(ln["u"] - u, ln["v"] - v) < 3.0
        assert abs(ln["radius"] - r) < 2.5
        assert ln["distance"] is not None and ln["distance"] > 0
    for ln in lines:
        if not ln["locked"]:
            assert ln["u"] is None and ln["distance"] is None
    assert len(list(shows.glob("frame_*.jpg"))) == len(truth)


def test_track_missing_source_is_a_clear_error(tmp_path, capsys):
    code, out = run(["camera", "track", "--source", str(tmp_path / "nope.avi")], capsys)
    assert code == 1
    assert "cannot open video source" in out.err


@pytest.mark.timeout(60)
def test_calibrate_writes_a_distance_model(tmp_path, capsys):
    path = tmp_path / "cal.toml"
    code, out = run(["camera", "calibrate", "--out", str(path), "--min", "1.0", "--max", "3.0",
                     "--step", "0.5"], capsys)
    assert code == 0, out.err
    data = tomllib.loads(path.read_text())
    assert 0.2 < data["distance"]["a"] < 0.3
    assert data["calibration"]["rms_fitted_m"] < 0.05
    assert data["calibration"]["rms_fitted_m"] <= data["calibration"]["rms_pinhole_m"] + 1e-9


def test_calibrate_rejects_bad_range(tmp_path, capsys):
    code, out = run(["camera", "calibrate", "--out", str(tmp_path / "c.toml"), "--min", "3",
                     "--max", "1"], capsys)
    assert code == 2 and "--min" in out.err


def test_calibrate_learns_the_ball_colour_from_a_video(tmp_path, capsys):
    video = tmp_path / "clip.avi"
    write_video(video, frames=30)
    consts = tmp_path / "hue.toml"
    code, out = run(["camera", "calibrate", "--out", str(tmp_path / "c.toml"), "--min", "1.0",
                     "--max", "2.0", "--step", "0.5", "--source", str(video),
                     "--constants", str(consts)], capsys)
    assert code == 0 and "learned from" in out.out
    from pneurob.agents.camera.hue import HueModel

    m = HueModel()
    m.load(consts)
    assert m.samples > 5 and m.sat_mean > 0 and m.halfwidth < 8.0  # narrower than the prior


def test_track_scores_against_labels(tmp_path, capsys):
    video = tmp_path / "clip.avi"
    truth = write_video(video, frames=30)
    labels = tmp_path / "labels.csv"
    labels.write_text("frame,visible,blurred,u,v,radius\n" + "".join(
        f"{i},1,0,{u:.2f},{v:.2f},{r:.2f}\n" for i, (u, v, r) in enumerate(truth)))
    code, out = run(["camera", "track", "--source", str(video), "--labels", str(labels)],
                    capsys)
    assert code == 0 and "locked on the ball in" in out.out
    assert "0 frames locked on something" in out.out
