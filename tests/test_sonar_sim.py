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


def hall(walls=(), polygons=(), ball_x=13.0, temperature_k=293.0):
    """An empty 14 x 8 hall; the ball parked far away unless placed."""
    return Scenario(name="t", width=30, height=8, start=StartPose(*POSE),
                    ball=Ball(ball_x, 7.5), walls=list(walls), polygons=list(polygons),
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
    assert world.directivity(0.1) == pytest.approx((2 * bessel_j1(x) / x) ** 4)
    assert world.directivity(math.radians(14)) == 0.0  # side lobes suppressed
    lobes = SonarWorld(hall(), params=SonarSimParams(side_lobes=True))
    assert 0 < lobes.directivity(math.radians(17)) < 1e-3


def test_ball_straight_ahead_reads_its_range_plus_the_module_delay():
    world = SonarWorld(lab_scenario(2.0, backdrop_m=None), seed=3)
    got = [r for r in ranges(world) if r is not None]
    true = math.sqrt((2.12) ** 2 + 0.08**2 + 0.03**2) - 0.12
    delay = world.params.module_delay_s * world.c / 2
    assert len(got) > 30
    assert np.median(got) == pytest.approx(true + delay, abs=0.005)


def test_ball_is_lost_beyond_about_4_5_m():
    near = SonarWorld(lab_scenario(3.5, backdrop_m=None), seed=1)
    far = SonarWorld(lab_scenario(5.8, backdrop_m=None), seed=1)
    assert sum(r is not None for r in ranges(near, n=100)) > 90
    assert sum(r is not None for r in ranges(far, n=100)) < 5


def test_missed_direct_echoes_come_back_late():
    world = SonarWorld(lab_scenario(2.0, backdrop_m=4.5), seed=5,
                       params=SonarSimParams(miss_probability=0.3))
    got = [r for r in ranges(world, n=200) if r is not None]
    late = [r for r in got if r > 2.1]
    assert late and all(r > 2.0 for r in late)
    assert any(r == pytest.approx(4.5 + 0.017, abs=0.02) for r in late)  # the backdrop
    assert np.median(got) < 2.1


def test_normal_wall_is_seen_and_oblique_wall_is_not():
    wall = Wall(SENSOR_X + 3.0, 1.0, SENSOR_X + 3.0, 7.0)
    world = SonarWorld(hall([wall]), seed=2)
    got = [r for r in ranges(world) if r is not None]
    assert len(got) > 30
    delay = world.params.module_delay_s * world.c / 2
    assert all(r == pytest.approx(3.0 - 0.05 + delay, abs=0.02) for r in got)
    # the same wall turned by 30 degrees about the point ahead: no direct echo
    half = 3.0
    ang = math.radians(30)
    cx, cy = SENSOR_X + 3.0, POSE[1]
    tilted = Wall(cx - half * math.sin(ang), cy - half * math.cos(ang),
                  cx + half * math.sin(ang), cy + half * math.cos(ang))
    world = SonarWorld(hall([tilted]), seed=2)
    assert all(r is None or r > 3.5 for r in ranges(world))


def test_obstacles_lower_than_the_sensor_are_invisible():
    box = ((SENSOR_X + 1.5, 3.5), (SENSOR_X + 2.0, 3.5), (SENSOR_X + 2.0, 4.5),
           (SENSOR_X + 1.5, 4.5))
    low = SonarWorld(hall(polygons=[PolygonObstacle(box, height=0.05)]), seed=1)
    tall = SonarWorld(hall(polygons=[PolygonObstacle(box, height=0.5)]), seed=1)
    assert all(r is None for r in ranges(low))
    assert np.median([r for r in ranges(tall) if r]) == pytest.approx(1.5, abs=0.03)


def test_objects_inside_the_blanking_read_as_the_minimum_range():
    wall = Wall(SENSOR_X + 0.25, 1.0, SENSOR_X + 0.25, 7.0)
    world = SonarWorld(hall([wall]), seed=1)
    got = ranges(world)
    minimum = world.params.blanking_s * world.c / 2
    assert all(r is not None and r == pytest.approx(minimum + 0.017, abs=0.01) for r in got)


def test_firing_too_close_together_gives_cross_talk():
    wall = Wall(SENSOR_X + 2.0, 1.0, SENSOR_X + 2.0, 7.0)
    world = SonarWorld(hall([wall]), seed=1)
    c = world.c
    world.ping(POSE, 1, 0.0)
    delay = world.params.module_delay_s * c / 2
    early = world.ping(POSE, 0, 0.005) * c / 2  # the right sensor's echo arrives first
    assert early == pytest.approx((2 * 1.95 / c - 0.005) * c / 2 + delay, abs=0.01)
    world.ping(POSE, 1, 1.0)
    assert world.ping(POSE, 0, 1.05) * c / 2 == pytest.approx(1.95 + delay, abs=0.01)


def test_speed_of_sound_follows_the_room_temperature():
    wall = Wall(SENSOR_X + 3.0, 1.0, SENSOR_X + 3.0, 7.0)
    cold = SonarWorld(hall([wall], temperature_k=293.0), seed=4,
                      params=SonarSimParams(timing_noise_s=0.0))
    warm = SonarWorld(hall([wall], temperature_k=313.0), seed=4,
                      params=SonarSimParams(timing_noise_s=0.0))
    d = warm.params.module_delay_s
    ratio = (warm.ping(POSE, 0, 0.0) - d) / (cold.ping(POSE, 0, 0.0) - d)
    assert ratio == pytest.approx(math.sqrt(293.0 / 313.0), rel=1e-9)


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
