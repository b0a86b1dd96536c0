"""Candidate choice on synthetic hard cases: red or brown regions that are not round.

All frames here are SYNTHETIC (drawn by tests/camera_helpers.py), standing in for the real
clips acceptance uses (a dark-brown wooden fence beside the ball, red strips, skin).
"""

from __future__ import annotations

import numpy as np
import pytest
from camera_helpers import draw_ball, red_strip, skin_blob, wooden_fence

from pneurob.agents.camera.tracking import HueTracker


def room(w: int = 640, h: int = 480) -> np.ndarray:
    rng = np.random.default_rng(0)
    img = np.full((h, w, 3), (175, 180, 185), np.uint8)
    return np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)


def run(frame, n=30):
    tr = HueTracker(fixed=True)
    return tr, [tr.step(frame(i), now=i / 30) for i in range(n)]


def with_ball(scene: np.ndarray, u: float, v: float, r: float) -> np.ndarray:
    img = scene.copy()
    draw_ball(img, u, v, r)
    return img


# (x0, y0, x1, y1, plank px, gap px): one big panel, planks with wide gaps, a small far panel
FENCES = [(0, 60, 330, 470, 0, 2), (0, 40, 330, 470, 40, 6), (60, 150, 160, 250, 14, 2),
          (20, 200, 300, 300, 30, 3)]


@pytest.mark.parametrize("fence", FENCES, ids=["panel", "planks", "small-panel", "low-fence"])
def test_fence_beside_ball_is_never_locked(fence):
    x0, y0, x1, y1, plank, gap = fence
    scene = room()
    wooden_fence(scene, x0, y0, x1, y1, plank_px=plank, gap_px=gap)
    _, out = run(lambda i: with_ball(scene, 470 + i, 240, 10))
    locked = [r for r in out if r.locked]
    assert len(locked) >= 27
    assert all(abs(r.detection.u - (470 + out.index(r))) < 2 for r in locked)
    _, alone = run(lambda i: scene)  # and the fence alone is no ball either
    assert not any(r.locked or r.reading.valid for r in alone)
    assert all(r.reading.reason for r in alone)  # each frame says why there is no reading


def test_red_strips_and_skin_are_refused_and_the_small_ball_chosen():
    scene = room()
    red_strip(scene, 20, 10, 40, 470)
    red_strip(scene, 600, 10, 620, 470)
    red_strip(scene, 60, 20, 580, 34)
    skin_blob(scene, 200, 330)
    _, out = run(lambda i: with_ball(scene, 330 + 0.5 * i, 200, 7))
    locked = [r for r in out if r.locked]
    assert len(locked) >= 27
    assert all(abs(r.detection.u - (330 + 0.5 * out.index(r))) < 2 for r in locked)
    # several candidates were scored and the choice is reported: the chosen one first
    first = out[0].candidates
    assert len(first) >= 4 and first[0].reason == ""
    assert all(c.reason or c.score < 0.2 * first[0].score for c in first[1:])
    assert sum(c.reason.startswith("not round") for c in first) >= 3  # the three strips
    _, alone = run(lambda i: scene)
    assert not any(r.locked for r in alone)  # neither strips nor the hand are a ball


def test_square_red_tile_is_not_a_ball():
    scene = room()
    red_strip(scene, 300, 200, 340, 240)  # a red square, 40 px
    _, out = run(lambda i: scene)
    assert not any(r.locked for r in out)
    assert "not round" in out[0].reading.reason
