"""The simulated Polaroid: beam, specular planes, ball echoes, blanking, cross-talk."""

import math

import numpy as np
import pytest

from pneurob.blackboard.robot import RobotGeometry
from pneurob.sim.scenario import Ball, PolygonObstacle, Scenario, StartPose, Wall
from pneurob.sim.sonar_lab import ROBOT_POSE, lab_scenario
from pneurob.sim.sonar_model import SonarSimParams, SonarWorld, bessel_j1

GEOM = RobotGeometry()
POSE = ROBOT_POSE
SENSOR_X = POSE[0] + GEOM.sonar_offset_m  # x of the sensor board


def hall(walls=(), polygons=(), ball_x=29.0, ball_y=7.5, temperature_k=293.0):
    """An empty 30 x 8 hall; the ball parked far away unless placed."""
    return Scenario(name="t", width=30, height=8, start=StartPose(*POSE),
                    ball=Ball(ball_x, ball_y), walls=list(walls), polygons=list(polygons),
                    temperature_k=temperature_k)


def ranges(world, sensor=0, n=40, spacing=0.05, t0=0.0):
    c = world.c
    out = []
    for i in range(n):
        echo = world.ping(POSE, sensor, t0 + i * spacing)
        out.append(None if echo is None or echo > 0.065 else echo * c / 2)
    return out


def test_bessel_j1_matches_scipy():
    special = pytest.importorskip("scipy.special")
    x = np.linspace(0, 20, 401)
    assert np.max(np.abs(bessel_j1(x) - special.j1(x))) < 1e-12


def test_beam_has_ka_17_4_and_first_null_near_12_7_degrees():
    world = SonarWorld(hall())
    assert world.ka == pytest.approx(17.4, abs=0.1)
    assert math.degrees(world.null_rad) == pytest.approx(12.7, abs=0.1)
    assert world.directivity(0.0) == pytest.approx(1.0)
    assert world.directivity(0.1) == pytest.approx(world.directivity(-0.1))
    x = world.ka * math.sin(0.1)
    assert world.directivity(0.1) == pytest.approx((2 * bessel_j1(x) / x) ** 4, rel=1e-4)
    assert world.directivity(world.null_rad) < 1e-8
    # the first side lobe: about -17.6 dB one way, so -70 dB out and back
    assert 1e-8 < world.directivity(math.radians(17)) < 1e-3


def _delay_m(world) -> float:
    p = world.params
    return (p.processing_delay_s + world.counter.arm_latency_s) * world.c / 2


def test_ball_straight_ahead_reads_its_range_plus_the_module_delay():
    world = SonarWorld(lab_scenario(2.0, backdrop_m=None), seed=3)
    got = [r for r in ranges(world) if r is not None]
    true = math.sqrt((2.12) ** 2 + 0.08**2 + 0.02**2) - 0.12
    assert len(got) > 30
    # the fixed delays plus a little for the threshold crossing of a finite echo
    assert _delay_m(world) < np.median(got) - true < _delay_m(world) + 0.01


def test_ball_limit_comes_from_the_threshold_set_by_the_constructor_range():
    near = SonarWorld(lab_scenario(2.0, backdrop_m=None), seed=1)
    far = SonarWorld(lab_scenario(6.5, backdrop_m=None), seed=1)
    assert sum(r is not None for r in ranges(near, n=60)) > 55
    assert sum(r is not None for r in ranges(far, n=60)) < 3
    # the same threshold still sees a square wall out to the constructor's 10.7 m
    wall_near = SonarWorld(hall([Wall(SENSOR_X + 10.0, 0.5, SENSOR_X + 10.0, 7.5)]), seed=1)
    wall_far = SonarWorld(hall([Wall(SENSOR_X + 11.6, 0.5, SENSOR_X + 11.6, 7.5)]), seed=1)
    assert sum(r is not None for r in ranges(wall_near, n=40, spacing=0.08)) > 20
    assert sum(r is not None for r in ranges(wall_far, n=40, spacing=0.08)) < 8


def test_threshold_is_the_level_of_a_square_wall_at_10_7_m():
    world = SonarWorld(hall())
    assert world.receiver.threshold == pytest.approx(world._constructor_wall_level())
    assert world.params.constructor_range_m == 10.7
    assert not hasattr(world.params, "ball_limit_m")


def test_a_50_cm_doorway_looks_closed_from_afar_and_open_nearby():
    """Thesis Figs. 17-20: the wide beam catches the door's edges."""
    def door(distance):
        x = SENSOR_X + distance + 0.05
        y = POSE[1]
        return hall([Wall(x, 0.0, x, y - 0.25), Wall(x, y + 0.25, x, 8.0)])

    far = SonarWorld(door(2.0), seed=2)
    for sensor in (0, 1):
        got = [r for r in ranges(far, sensor, t0=10.0 * sensor) if r is not None]
        assert len(got) > 32  # the jambs' edge waves
        assert np.median(got) == pytest.approx(math.hypot(2.0, 0.17) + _delay_m(far), abs=0.03)
    near = SonarWorld(door(0.6), seed=2)
    assert sum(r is not None and r < 1.0 for r in ranges(near)) < 4


def test_a_turned_box_is_seen_by_its_corners_but_an_oblique_wall_is_not():
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    cx, cy = SENSOR_X + 1.7, POSE[1]
    pts = tuple((cx + c * x - s * y, cy + s * x + c * y)
                for x, y in ((-0.2, -0.3), (0.2, -0.3), (0.2, 0.3), (-0.2, 0.3)))
    world = SonarWorld(hall(polygons=[PolygonObstacle(pts, height=0.5)]), seed=2)
    got = [r for r in ranges(world) if r is not None]
    assert len(got) > 30 and 1.35 < np.median(got) < 1.6
    half, ang = 3.0, math.radians(30)
    cx, cy = SENSOR_X + 3.0, POSE[1]
    tilted = Wall(cx - half * math.sin(ang), cy - half * math.cos(ang),
                  cx + half * math.sin(ang), cy + half * math.cos(ang))
    world = SonarWorld(hall([tilted]), seed=2)
    assert sum(r is not None and r < 3.5 for r in ranges(world)) < 4


def test_normal_wall_is_seen():
    wall = Wall(SENSOR_X + 3.0, 1.0, SENSOR_X + 3.0, 7.0)
    world = SonarWorld(hall([wall]), seed=2)
    got = [r for r in ranges(world) if r is not None]
    assert len(got) > 35
    assert all(r == pytest.approx(3.0 - 0.05 + _delay_m(world), abs=0.02) for r in got)


def test_obstacles_lower_than_the_sensor_are_invisible():
    box = ((SENSOR_X + 1.5, 3.5), (SENSOR_X + 2.0, 3.5), (SENSOR_X + 2.0, 4.5),
           (SENSOR_X + 1.5, 4.5))
    low = SonarWorld(hall(polygons=[PolygonObstacle(box, height=0.05)]), seed=1)
    tall = SonarWorld(hall(polygons=[PolygonObstacle(box, height=0.5)]), seed=1)
    assert all(r is None for r in ranges(low))
    assert np.median([r for r in ranges(tall) if r]) == pytest.approx(1.5, abs=0.03)


def test_objects_nearer_than_the_blanking_read_about_half_a_metre():
    """Thesis ch. 4: an object closer than 0.5 m still reads about 50 cm."""
    for distance in (0.15, 0.25, 0.35):
        wall = Wall(SENSOR_X + distance, 1.0, SENSOR_X + distance, 7.0)
        got = ranges(SonarWorld(hall([wall]), seed=1))
        assert all(r is not None and 0.40 <= r <= 0.55 for r in got), (distance, got)
    ball = SonarWorld(hall(ball_x=SENSOR_X + 0.37, ball_y=POSE[1] + 0.08), seed=1)
    got = [r for r in ranges(ball) if r is not None]
    assert len(got) > 30 and all(0.40 <= r <= 0.6 for r in got)


def test_firing_too_close_together_gives_cross_talk():
    wall = Wall(SENSOR_X + 2.0, 1.0, SENSOR_X + 2.0, 7.0)
    world = SonarWorld(hall([wall]), seed=1)
    c = world.c
    world.ping(POSE, 1, 0.0)
    delay = _delay_m(world)
    early = world.ping(POSE, 0, 0.005) * c / 2  # the right sensor's echo arrives first
    assert early == pytest.approx((2 * 1.95 / c - 0.005) * c / 2 + delay, abs=0.01)
    world.ping(POSE, 1, 1.0)
    assert world.ping(POSE, 0, 1.05) * c / 2 == pytest.approx(1.95 + delay, abs=0.01)


def test_speed_of_sound_follows_the_room_temperature():
    wall = Wall(SENSOR_X + 3.0, 1.0, SENSOR_X + 3.0, 7.0)
    quiet = SonarSimParams(noise_rms=0.0, turbulence_rad_per_sqrt_m=0.0, scintillation_db=0.0)
    cold = SonarWorld(hall([wall], temperature_k=293.0), seed=4, params=quiet)
    warm = SonarWorld(hall([wall], temperature_k=313.0), seed=4, params=quiet)
    d = quiet.processing_delay_s + cold.counter.arm_latency_s
    ratio = (warm.ping(POSE, 0, 0.0) - d) / (cold.ping(POSE, 0, 0.0) - d)
    assert ratio == pytest.approx(math.sqrt(293.0 / 313.0), rel=2e-3)


def test_echo_times_are_whole_ticks_of_the_20_mhz_counter():
    world = SonarWorld(lab_scenario(1.5, backdrop_m=None), seed=2)
    for i in range(10):
        echo = world.ping(POSE, 0, 0.05 * i)
        assert echo is not None
        assert abs(echo * 20e6 - round(echo * 20e6)) < 1e-6


def test_same_seed_same_echoes():
    a = ranges(SonarWorld(lab_scenario(2.5), seed=9))
    b = ranges(SonarWorld(lab_scenario(2.5), seed=9))
    c = ranges(SonarWorld(lab_scenario(2.5), seed=10))
    assert a == b and a != c


def test_ball_to_the_right_is_nearer_to_the_right_sensor():
    world = SonarWorld(lab_scenario(2.0, math.radians(-5), backdrop_m=None), seed=1)
    left = np.median([r for r in ranges(world, 0) if r])
    right = np.median([r for r in ranges(world, 1, t0=10.0) if r])
    assert right < left


def _late_s(d: float) -> float:
    """INIT -> ECHO time beyond the ball front's out-and-back, without noise or turbulence:
    the module's delay, the counter's arming and the threshold crossing on the echo's rise."""
    world = SonarWorld(lab_scenario(d, backdrop_m=None), seed=1)
    src = world.echo_sources(POSE, 0)
    rx = world.receiver
    env = rx.envelope(src.tau, src.amp)
    k = rx.first + int(np.nonzero(env[rx.first:] >= rx.threshold)[0][0])
    b = world.scenario.ball
    sx, sy, _ = world.sensor_pose(POSE, 0)
    front = math.hypot(b.x - sx, b.y - sy) - b.radius
    return k * rx.bin + world.params.processing_delay_s + world.counter.arm_latency_s \
        - 2 * front / world.c


def test_speed_of_sound_matched_at_3_m_leaves_over_estimates_nearer_and_under_at_3_5_m():
    """Fig. 29: the speed matched at 3 m absorbs late(3 m) / 3 m per metre; a reading
    under-estimates where its lateness grew less than in proportion to the distance."""
    per_m = {d: _late_s(d) / d for d in (0.5, 1.0, 2.0, 3.0, 3.5)}
    assert per_m[0.5] > per_m[1.0] > per_m[2.0] > per_m[3.0]
    assert per_m[3.5] < per_m[3.0]
    # the ball's echo keeps a margin over the threshold out to 4 m (thesis: seen to 4.5 m)
    world = SonarWorld(lab_scenario(4.0, backdrop_m=None), seed=1)
    src = world.echo_sources(POSE, 0)
    assert world.receiver.peak_level(src.tau, src.amp) > world.receiver.threshold


def _raw_error_cm(d: float, seeds: int = 4, n: int = 50) -> float:
    """Mean error (cm) of one sensor's pings at the ball's front ``d`` m away, with noise and
    turbulence, the ball's echoes only (within 10 cm)."""
    errs = []
    for seed in range(seeds):
        world = SonarWorld(lab_scenario(d, backdrop_m=6.5), seed=seed)
        b = world.scenario.ball
        sx, sy, _ = world.sensor_pose(POSE, 0)
        front = math.hypot(math.hypot(b.x - sx, b.y - sy), b.radius - world.height) - b.radius
        errs += [100 * (r - front) for r in ranges(world, n=n, spacing=0.1)
                 if r is not None and abs(r - front) < 0.1]
    return float(np.mean(errs))


def test_after_the_3_m_match_readings_under_estimate_then_turn_over_right_before_the_limit():
    """Fig. 29: readings above 3 m "tend to" under-estimate. With a fixed threshold the
    crossing of a weakening echo slides late on its rise, so in the last half metre before
    the 4.5 m limit the readings over-estimate; the turn comes at about 4 m, within half a
    centimetre of zero (docs/fidelity.md, "Why the error turns over")."""
    raw = {d: _raw_error_cm(d) for d in (3.0, 3.25, 3.5, 3.75, 4.0, 4.25)}
    matched = {d: raw[d] - raw[3.0] * d / 3.0 for d in raw}
    assert all(matched[d] < 0 for d in (3.25, 3.5, 3.75)), matched
    assert abs(matched[4.0]) < 0.6, matched
    assert matched[4.25] > 0.5, matched
