"""Range from time, temperature and linear corrections, triangulation, frame change."""

import math

import numpy as np
import pytest

from pneurob.agents.sonar.errors import SonarError
from pneurob.agents.sonar.physics import (
    correct_range,
    fuse_pair,
    pair_to_reference,
    range_from_time,
    speed_of_sound,
    triangulate,
)

B = 0.16
E = B / 2


def ranges_to(x: float, y: float) -> tuple[float, float]:
    """Exact ranges from the left (0, +e) and right (0, -e) sensors to a point."""
    return math.hypot(x, y - E), math.hypot(x, y + E)


def test_speed_of_sound_uses_gamma_1_4():
    assert speed_of_sound(293.0) == pytest.approx(math.sqrt(1.4 * 287 * 293))
    assert speed_of_sound(293.0) == pytest.approx(343.1, abs=0.1)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -5.0, 0.0])
def test_speed_of_sound_rejects_bad_temperature(bad):
    with pytest.raises(SonarError, match="temperature"):
        speed_of_sound(bad)


def test_temperature_correction_matches_thesis_formula():
    t = 0.01
    d_ref = range_from_time(t, speed_of_sound(293.0))
    d_env = range_from_time(t, speed_of_sound(313.0))
    assert d_env == pytest.approx(d_ref * math.sqrt(313.0 / 293.0))


def test_linear_correction():
    assert correct_range(2.0, 0.99, -0.015) == pytest.approx(1.965)
    assert correct_range(2.0, 1.0, 0.0) == 2.0


def test_triangulation_straight_ahead_is_symmetric():
    fix = triangulate(2.0, 2.0, B)
    assert fix.angle == pytest.approx(0.0, abs=1e-12)
    assert fix.distance == pytest.approx(math.sqrt(4.0 - E * E))


@pytest.mark.parametrize("x,y", [(1.0, 0.05), (2.5, -0.3), (0.6, 0.1), (4.0, 0.0)])
def test_triangulation_recovers_known_geometry(x, y):
    fix = triangulate(*ranges_to(x, y), B)
    assert fix.distance == pytest.approx(math.hypot(x, y), abs=1e-9)
    assert fix.angle == pytest.approx(math.atan2(y, x), abs=1e-9)


def test_triangulation_mirror_symmetry_and_sign_convention():
    r_l, r_r = ranges_to(1.5, 0.2)  # target to the left: nearer to the left sensor
    left = triangulate(r_l, r_r, B)
    right = triangulate(r_r, r_l, B)
    assert left.angle > 0 > right.angle
    assert left.angle == pytest.approx(-right.angle)
    assert left.distance == pytest.approx(right.distance)


def test_triangulation_takes_solution_in_front_and_rejects_non_intersecting_arcs():
    fix = triangulate(*ranges_to(1.0, 0.0), B)
    assert abs(fix.angle) < math.pi / 2
    assert triangulate(1.0, 1.2, B) is None  # |r1 - r2| > baseline: arcs do not meet


def test_different_objects_nearer_distance_and_4_degrees_towards_it():
    four = math.radians(4)
    fix = fuse_pair(1.0, 2.0, B, B, four)  # left sees the nearer object
    assert (fix.distance, fix.angle, fix.different_objects) == (1.0, pytest.approx(four), True)
    fix = fuse_pair(3.0, 1.4, B, B, four)  # right sees the nearer object
    assert (fix.distance, fix.angle) == (1.4, pytest.approx(-four))
    assert fuse_pair(None, 2.2, B, B, four).angle == pytest.approx(-four)
    assert fuse_pair(2.2, None, B, B, four).angle == pytest.approx(four)
    assert fuse_pair(None, None, B, B, four) is None
    consistent = fuse_pair(*ranges_to(2.0, 0.1), B, B, four)
    assert not consistent.different_objects


def test_a_smaller_difference_limit_treats_wide_angles_as_different_objects():
    r_l, r_r = ranges_to(1.0, -0.5)  # ~27 deg: geometrically possible, physically not
    assert not fuse_pair(r_l, r_r, B, B, 0.07).different_objects
    assert fuse_pair(r_l, r_r, B, 0.02, 0.07).different_objects


def test_pair_to_reference_on_axis_adds_the_offset():
    d, a, sd, sa = pair_to_reference(2.0, 0.0, 0.01, 0.02, 0.30)
    assert (d, a) == (pytest.approx(2.3), pytest.approx(0.0))
    assert sd == pytest.approx(0.01)
    assert sa == pytest.approx(0.02 * 2.0 / 2.3)


def test_pair_to_reference_matches_finite_difference_jacobian():
    d, a, off = 1.7, 0.12, 0.3
    base = np.array(pair_to_reference(d, a, 0, 0, off)[:2])
    h = 1e-6
    jd = (np.array(pair_to_reference(d + h, a, 0, 0, off)[:2]) - base) / h
    ja = (np.array(pair_to_reference(d, a + h, 0, 0, off)[:2]) - base) / h
    _, _, sd, sa = pair_to_reference(d, a, 0.02, 0.03, off)
    assert sd == pytest.approx(math.hypot(jd[0] * 0.02, ja[0] * 0.03), rel=1e-4)
    assert sa == pytest.approx(math.hypot(jd[1] * 0.02, ja[1] * 0.03), rel=1e-4)
    x, y = d * math.cos(a) + off, d * math.sin(a)
    assert base == pytest.approx([math.hypot(x, y), math.atan2(y, x)])
