"""Scenario keys for slip, and the camera errors the renderer produces (issue 15)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from pneurob.agents.camera.calibrate import calibrate_sim, range_scenario
from pneurob.agents.camera.config import CameraConfig
from pneurob.agents.camera.tracking import HueTracker
from pneurob.blackboard.robot import RobotGeometry
from pneurob.sim.camera_render import CameraRenderer, Intrinsics, ball_view
from pneurob.sim.mechanics import slip_model
from pneurob.sim.scenario import ScenarioError, load_scenario, parse_scenario
from pneurob.world.config import WorldConfig

BASE = """
[room]
width = 4.0
height = 4.0
[robot]
x = 1.0
y = 2.0
[ball]
x = 3.0
y = 2.0
"""


def test_old_scenarios_load_with_the_thesis_floor_and_stifled_valves() -> None:
    s = load_scenario("empty")
    assert (s.floor_friction, s.slider_step_speed, s.slider_turn_speed) == (0.4, 1.0, 1.0)


def test_floor_and_slider_keys_set_the_slip() -> None:
    s = parse_scenario(tomllib.loads(BASE + "[floor]\nfriction = 0.2\n[slider]\nturn_speed = 3.0\n"))
    model = slip_model(WorldConfig(), s)
    assert model.friction == 0.2 and model.turn_speed == 3.0 and model.step_speed == 1.0
    for bad, word in (("[floor]\nfriction = 0.0\n", "floor.friction"),
                      ("[slider]\nturn_speed = 50.0\n", "slider.turn_speed"),
                      ("[floor]\ngrip = 1.0\n", "unknown key")):
        with pytest.raises(ScenarioError, match=word):
            parse_scenario(tomllib.loads(BASE + bad))


def _errors(light: float, glare: float, distance: float, frames: int = 12) -> list[float]:
    cfg = CameraConfig(image_width=320, image_height=240, partial_circle_fit=False)
    g = RobotGeometry()
    r = CameraRenderer(range_scenario(light), Intrinsics(320, 240), g, light=light,
                       glare=glare, seed=7)
    tilt = max(-math.radians(25), math.atan2(0.12 - g.camera_height_m, distance))
    tr = HueTracker(cfg, fixed=True, camera_height_m=g.camera_height_m)
    out = []
    for i in range(frames):
        res = tr.step(ball_view(r, distance, tilt=tilt), 0.0, tilt, now=i * 0.04)
        if i >= 6 and res.reading.valid:
            out.append(res.reading.distance - distance)
    return out


def test_glare_gives_large_errors_that_do_not_repeat() -> None:
    steady = _errors(1.0, 0.0, 2.0)
    glare = _errors(1.2, 0.8, 2.0)
    assert steady and np.std(steady) < 0.03
    assert len(glare) < len(steady) or np.std(glare) > 3 * max(np.std(steady), 0.01)


def test_dim_light_is_as_bright_but_noisier() -> None:
    """Auto exposure makes up for dim light with gain (appendix C: up to +18 dB)."""
    s = range_scenario(1.0)
    g = RobotGeometry()
    bright = CameraRenderer(s, Intrinsics(160, 120), g, light=1.0, seed=1)
    dim = CameraRenderer(s, Intrinsics(160, 120), g, light=0.2, seed=1)
    a = bright.render((1.0, 2.5, 0.0), 0.0, -0.3).astype(float)
    b = dim.render((1.0, 2.5, 0.0), 0.0, -0.3).astype(float)
    assert abs(a.mean() - b.mean()) < 0.1 * a.mean()
    assert np.std(b - a) > 2.0


def test_ball_cut_by_the_body_reads_farther_at_half_a_metre() -> None:
    """Thesis Fig. 13: at short range the robot's body hides the ball's lower part."""
    near, clear = _errors(1.0, 0.0, 0.5), _errors(1.0, 0.0, 1.0)
    assert near and clear
    assert np.mean(near) > np.mean(clear) + 0.04


def test_floor_beside_the_ball_is_reddened_and_mirrors_more_at_grazing_views() -> None:
    r = CameraRenderer(range_scenario(1.0), Intrinsics(64, 48))
    shade = np.ones(2, np.float32)
    near, far = r._floor_colour(shade, np.array([0.02, 2.0], np.float32),
                                np.array([1.0, 1.0], np.float32))
    # BGR: red against green is higher where the ball's light falls
    assert near[2] / near[1] > 1.3 * far[2] / far[1]
    grazing, steep = r._fresnel(np.array([0.05, 1.0], np.float32))
    assert grazing > 3 * steep


def test_in_the_dark_the_red_brown_floor_joins_the_ball_and_it_reads_nearer() -> None:
    """Thesis Fig. 13: in the dark the brown floor is taken for red, the far ball reads short;
    good light keeps the floor out."""
    good, dark = _errors(1.0, 0.0, 3.0), _errors(0.05, 0.0, 3.0)
    assert good and abs(np.mean(good)) < 0.12  # the pinhole model, uncalibrated
    assert dark and np.mean(dark) < np.mean(good) - 0.15


def test_renderer_refuses_a_chroma_blur_that_is_not_positive() -> None:
    with pytest.raises(ValueError, match="chroma blur"):
        CameraRenderer(range_scenario(1.0), Intrinsics(64, 48), chroma_blur_px=0.0)


def _calibrated_errors(size: tuple[int, int], light: float, distances: list[float]) -> dict:
    """The thesis's tracker at a capture size, its distance model fitted in good light on
    1–4 m: mean error (m) per distance over the settled frames, None when none is valid."""
    from bench.fidelity import thesis_tracker

    cfg = thesis_tracker(size)
    model = calibrate_sim(cfg, [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0], light=1.0).model
    g = RobotGeometry()
    r = CameraRenderer(range_scenario(light), Intrinsics(*size), g, light=light, seed=7)
    out = {}
    for d in distances:
        tilt = max(-math.radians(25), math.atan2(0.12 - g.camera_height_m, d))
        tr = HueTracker(cfg, fixed=True, distance_model=model, camera_height_m=g.camera_height_m)
        errs = []
        for i in range(12):
            res = tr.step(ball_view(r, d, tilt=tilt), 0.0, tilt, now=i * 0.04)
            if i >= 6 and res.reading.valid:
                errs.append(res.reading.distance - d)
        out[d] = float(np.mean(errs)) if errs else None
    return out


def test_at_the_thesis_quarter_pal_capture_the_far_ball_fails_and_qvga_still_measures_it() -> None:
    """Table 1: far objects (> 5 m) make the camera fail. The bench gives the thesis's tracker
    a quarter of the PAL frame (docs/fidelity.md, "Capture size"): there the 5–6 m ball is a
    few pixels across and errs by decimetres, and the dark loses it; at 320 × 240 it is still
    measured. Nearer, the quarter-PAL capture keeps the thesis's "about 10 cm"."""
    from bench.fidelity import THESIS_CAPTURE

    assert THESIS_CAPTURE == (192, 144)
    far = [5.5, 6.0]
    qpal = _calibrated_errors(THESIS_CAPTURE, 1.0, [2.0, 3.0] + far)
    qvga = _calibrated_errors((320, 240), 1.0, far)
    assert all(qpal[d] is not None and abs(qpal[d]) < 0.2 for d in (2.0, 3.0))
    assert max(abs(qpal[d]) for d in far if qpal[d] is not None) > 0.3
    assert all(qvga[d] is not None and abs(qvga[d]) < 0.25 for d in far)
    dark = _calibrated_errors(THESIS_CAPTURE, 0.05, far)
    assert all(v is None for v in dark.values())
