"""Range, triangulation and frame conversion of the sonar pair (thesis ch. 4).

Pair frame: origin midway between the two sensors, x forward along the robot's axis, y to
the left. The left sensor (index 0) sits at (0, +e), the right one (index 1) at (0, -e),
with e half the baseline (8 cm). Angles are radians, positive to the left (Fig. 28).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import SonarError

LEFT, RIGHT = 0, 1


def speed_of_sound(temperature_k: float, gamma: float = 1.4, gas_constant: float = 287.0) -> float:
    """c = sqrt(gamma R T) (ch. 4 "Influencing factors", with gamma = 1.4 for air)."""
    if not math.isfinite(temperature_k) or temperature_k <= 0:
        raise SonarError(f"temperature must be finite kelvin > 0, got {temperature_k!r}")
    return math.sqrt(gamma * gas_constant * temperature_k)


def range_from_time(echo_s: float, c: float) -> float:
    """Out-and-back time to one-way range: d = c t / 2."""
    return 0.5 * c * echo_s


def correct_range(d: float, slope: float, offset_m: float) -> float:
    """The linear correction of Fig. 29 (absorbs the ~0.1 ms module delay)."""
    return slope * d + offset_m


@dataclass(frozen=True)
class PairFix:
    """One triangulated (or single-sensor) position in the pair frame."""

    distance: float
    angle: float
    different_objects: bool = False


def triangulate(r_left: float, r_right: float, baseline: float) -> PairFix | None:
    """Intersection in front of the two arcs, or None when they do not intersect.

    From (x^2 + (y - e)^2 = rL^2, x^2 + (y + e)^2 = rR^2): y = (rR^2 - rL^2) / (4 e),
    x = +sqrt(rL^2 - (y - e)^2) (the solution in front), distance = sqrt(x^2 + y^2),
    angle = atan2(y, x), measured from the robot axis (the printed formula measures it
    from the baseline).
    """
    e = baseline / 2
    y = (r_right**2 - r_left**2) / (4 * e)
    x2 = r_left**2 - (y - e) ** 2
    if x2 < 0:
        return None
    x = math.sqrt(x2)
    return PairFix(math.hypot(x, y), math.atan2(y, x))


def fuse_pair(
    r_left: float | None,
    r_right: float | None,
    baseline: float,
    max_diff_m: float,
    side_angle_rad: float,
) -> PairFix | None:
    """Fuse the two mean ranges of one round into a fix (Fig. 26 / Fig. 27).

    Both ranges consistent: triangulate. Different objects (no intersection, or ranges
    further apart than ``max_diff_m``) or only one sensor seeing anything: the nearer
    range, at +-``side_angle_rad`` towards the sensor that saw it. Neither: None.
    """
    if r_left is None and r_right is None:
        return None
    if r_left is None or r_right is None:
        seen_left = r_right is None
        d = r_left if seen_left else r_right
        return PairFix(d, side_angle_rad if seen_left else -side_angle_rad, True)  # type: ignore[arg-type]
    if abs(r_left - r_right) <= max_diff_m:
        fix = triangulate(r_left, r_right, baseline)
        if fix is not None:
            return fix
    if r_left <= r_right:
        return PairFix(r_left, side_angle_rad, True)
    return PairFix(r_right, -side_angle_rad, True)


def pair_to_reference(
    distance: float,
    angle: float,
    sigma_distance: float,
    sigma_angle: float,
    offset_m: float,
) -> tuple[float, float, float, float]:
    """Move a fix from the sensor-pair midpoint to the robot's reference point.

    The pair midpoint is ``offset_m`` ahead of the reference point on the robot axis. The
    sigmas are carried through the first-order Jacobian of the change of frame (the two
    sigmas treated as independent).
    """
    ca, sa = math.cos(angle), math.sin(angle)
    px, py = distance * ca + offset_m, distance * sa
    big_d = math.hypot(px, py)
    big_a = math.atan2(py, px)
    if big_d == 0:
        return 0.0, 0.0, sigma_distance, math.pi
    dD_dd = (px * ca + py * sa) / big_d
    dD_da = distance * (py * ca - px * sa) / big_d
    dA_dd = (px * sa - py * ca) / big_d**2
    dA_da = distance * (px * ca + py * sa) / big_d**2
    s_d = math.hypot(dD_dd * sigma_distance, dD_da * sigma_angle)
    s_a = math.hypot(dA_dd * sigma_distance, dA_da * sigma_angle)
    return big_d, big_a, s_d, s_a
