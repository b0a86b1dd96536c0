"""How sure the camera is: σ that covers the error near the ball and at the image edge, a
reason for every invalid reading, adaptation that cannot drift, and a turn counted once."""

from __future__ import annotations

import math

import numpy as np
import pytest
from camera_helpers import draw_ball, red_strip

from pneurob.agents.camera.calibrate import range_scenario
from pneurob.agents.camera.config import CameraConfig
from pneurob.agents.camera.tracking import HueTracker
from pneurob.agents.camera.turns import TurnLedger
from pneurob.sim.camera_render import CameraRenderer, ball_view

H_CAM, R_BALL = 0.45, 0.12


def tilt_for(d: float) -> float:
    return max(-math.radians(25), math.atan2(R_BALL - H_CAM, d))


@pytest.fixture(scope="module")
def renderer():
    return CameraRenderer(range_scenario(1.0))


@pytest.mark.parametrize("d", [0.45, 0.55, 0.65, 0.8, 1.0])
def test_sigma_covers_the_error_close_to_the_ball(renderer, d):
    tilt = tilt_for(d)
    frame = ball_view(renderer, d, tilt=tilt)
    tr = HueTracker(fixed=True)
    for i in range(12):
        res = tr.step(frame, 0.0, tilt, now=i * 0.04)
    r = res.reading
    if r.valid:
        assert abs(r.distance - d) <= 3 * r.sigma_distance, (r.distance, r.sigma_distance)
        assert r.quality > 0
        if res.detection.partial:
            assert "partial" in r.reason
    else:
        assert r.reason  # never silently invalid


def test_sigma_grows_as_the_ball_leaves_the_image(renderer):
    """The ball slides out at the right border: σ rises, the error stays inside 3σ, and once
    more than half of it is outside the reading says so instead of giving a number."""
    d, tilt = 2.0, tilt_for(2.0)
    b = renderer.scenario.ball
    pose = (b.x - d, b.y, 0.0)
    f = CameraConfig().focal_length_px()
    r_px = f * R_BALL / math.hypot(d, H_CAM - R_BALL)
    tr = HueTracker(fixed=True)
    sigmas, t = [], 0.0
    for k in [0.0] * 12 + [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0]:
        u = 320 + k * 0.25 * 320 * (1 if k < 4 else 1) if k else 320
        u = min(u, 640 + 0.8 * r_px)
        pan = math.atan((u - 320) / f)  # the ball, straight ahead, appears at column u
        res = tr.step(renderer.render(pose, pan, tilt), pan, tilt, now=t)
        t += 0.04
        rd = res.reading
        if k >= 1.0:
            if rd.valid:
                assert abs(rd.distance - d) <= 3 * rd.sigma_distance
                sigmas.append((u, rd.sigma_distance))
            elif res.detection is not None:
                assert "outside the image" in rd.reason or rd.reason
    inside = [s for u, s in sigmas if u + r_px < 640]
    cut = [s for u, s in sigmas if u + r_px >= 640]
    assert inside and cut
    assert max(cut) > 1.5 * max(inside)
    # far out: invalid with the reason
    last = res.reading
    assert not last.valid and last.reason


def test_non_round_red_region_does_not_teach_the_hue():
    img = np.full((240, 320, 3), (175, 180, 185), np.uint8)
    red_strip(img, 20, 100, 300, 120, bgr=(40, 60, 200))  # an orange-red strip
    tr = HueTracker(fixed=True)
    before = (tr.hue.center, tr.hue.halfwidth, tr.hue.samples)
    for i in range(20):
        tr.step(img, now=i * 0.04)
    assert (tr.hue.center, tr.hue.halfwidth, tr.hue.samples) == before


def test_hue_interval_stays_bounded_when_the_ball_turns_orange():
    cfg = CameraConfig()
    tr = HueTracker(cfg, fixed=True)
    for i in range(120):
        img = np.full((240, 320, 3), (175, 180, 185), np.uint8)
        g = min(120, i)  # green channel up: the ball's hue walks from red towards orange
        draw_ball(img, 160, 120, 18, bgr=(20, 30 + g, 210))
        tr.step(img, now=i * 0.04)
    d = abs((tr.hue.center - cfg.hue_center + 90) % 180 - 90)
    assert d <= cfg.hue_max_shift + 1e-6
    assert cfg.hue_halfwidth_min <= tr.hue.halfwidth <= cfg.hue_halfwidth_max


def test_value_limit_follows_the_exposure_and_the_dim_ball_stays_locked():
    tr = HueTracker(fixed=True)
    bright_val = None
    for i in range(40):
        gain = 1.0 if i < 20 else 0.3  # the lights go down (AGC cannot keep up)
        img = np.full((240, 320, 3), (175, 180, 185), np.float32)
        draw_ball(img, 160, 120, 18)
        res = tr.step(np.clip(img * gain, 0, 255).astype(np.uint8), now=i * 0.04)
        if i == 19:
            bright_val = tr.hue.val_min
    assert tr.hue.val_min < bright_val
    assert tr.hue.val_min >= tr.hue.val_min_lo
    assert res.locked and res.reading.valid


def draw_scene(bearing: float, f: float) -> np.ndarray:
    img = np.full((240, 320, 3), (175, 180, 185), np.uint8)
    draw_ball(img, 160 - f * math.tan(bearing), 120, 12)
    return img


def test_a_reported_turn_is_not_applied_twice():
    """The ball is tracked through a 16° turn, then motion reports the turn: the ledger
    hands the filter nothing (it saw the whole turn), so the prediction stays on the ball."""
    cfg = CameraConfig(image_width=320, image_height=240)
    f = cfg.focal_length_px()
    tr = HueTracker(cfg, fixed=True)
    ledger = TurnLedger(lambda: t)
    t, bearing = 0.0, math.radians(10)
    for _ in range(10):
        tr.step(draw_scene(bearing, f), now=t)
        t += 0.04
    turn, steps = math.radians(16), 25  # the robot turns left: the ball moves right
    for _ in range(steps):
        bearing -= turn / steps
        tr.step(draw_scene(bearing, f), now=t)
        t += 0.04
    for _ in range(5):  # standing still again
        tr.step(draw_scene(bearing, f), now=t)
        t += 0.04
    ledger.report(turn, duration=steps * 0.04, end=t - 5 * 0.04)
    shift = ledger.unseen(tr.last_seen)
    assert shift == 0.0
    res = tr.step(None, now=t, robot_turn=shift)  # predict only
    assert not res.reading.valid
    assert tr.kf.az.angle == pytest.approx(bearing, abs=math.radians(1.0))
    # the old way (the whole turn on top) would have put the prediction 16° off
    assert abs((tr.kf.az.angle - turn) - bearing) > math.radians(10)


def test_ledger_gives_the_unseen_part_of_a_turn():
    ledger = TurnLedger(lambda: 10.0)
    ledger.report(1.0, duration=2.0, end=10.0)  # from 8 s to 10 s
    assert ledger.unseen(None) == 1.0
    ledger.report(1.0, duration=2.0, end=10.0)
    assert ledger.unseen(9.5) == pytest.approx(0.25)
    ledger.report(1.0, duration=2.0, end=10.0)
    assert ledger.unseen(7.0) == 1.0
    assert ledger.unseen(7.0) == 0.0  # taken once
