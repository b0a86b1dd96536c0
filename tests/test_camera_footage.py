"""The tracker on real footage against hand-checked labels (tests/data/trackball/README.md).

Goals (docs/camera.md): at least 95 % of the ball frames locked on the ball, median centre
error at most 0.15 ball radii, and never more than 5 consecutive frames locked on something
that is not the ball. The clip has no licence to ship; the test runs where it is put.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from pneurob.agents.camera.evaluate import LabelError, load_labels, score, track_clip

DATA = Path(__file__).parent / "data" / "trackball"
CLIP = DATA / "trackball.mp4"


def test_labels_cover_every_frame():
    labels = load_labels(DATA / "labels.csv")
    assert [lab.frame for lab in labels] == list(range(437))
    assert all(lab.visible and 3 < lab.radius < 12 for lab in labels)


def test_bad_label_file_is_one_clear_error(tmp_path):
    bad = tmp_path / "labels.csv"
    bad.write_text("frame,visible\n0,x\n")
    with pytest.raises(LabelError, match="cannot read labels"):
        load_labels(bad)


def test_scoring_counts_false_locks_and_runs():
    labels = load_labels(DATA / "labels.csv")[:10]
    locks = [(lab.u, lab.v) for lab in labels]
    locks[3:6] = [(5.0, 5.0)] * 3  # far from the ball: not the ball
    locks[8] = None
    s = score(labels, locks)
    assert (s.locked_on_ball, s.false_locks, s.longest_false_run) == (6, 3, 3)
    assert s.median_error == pytest.approx(0.0)


@pytest.mark.skipif(not CLIP.is_file(), reason=f"real clip not present: put it at {CLIP} "
                    "(no licence to ship it, see tests/data/trackball/README.md)")
@pytest.mark.timeout(300)
def test_tracker_meets_the_goals_on_trackball_mp4():
    labels = load_labels(DATA / "labels.csv")
    s = score(labels, track_clip(CLIP))
    assert s.frames == 437
    assert s.locked_share >= 0.95, s.as_dict()
    assert s.median_error <= 0.15, s.as_dict()
    assert s.longest_false_run <= 5, s.as_dict()
