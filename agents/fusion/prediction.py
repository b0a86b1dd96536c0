"""The prediction ("mathematical") sensors: dead reckoning of a known object (thesis ch. 4).

After a move, an object last seen at (d, α) in the robot frame is expected at the position
given by the move's displacement (Figs. 33-36). The thesis's printed formulas use acos and
so lose the sign of the new angle; here the object is carried as a point (x forward, y left)
and the new bearing is atan2, which keeps it. Turning left by θ rotates the frame left, so
every bearing *decreases* by θ (Fig. 34); turning right increases it (Fig. 33).

The σ follows the thesis's 2 cm per move (ch. 4, "In practice"), growing for each further
move without a sighting, combined in quadrature with the σ the object already had.
"""

from __future__ import annotations

import math

from pneurob.blackboard.robot import RobotGeometry, wrap_angle
from pneurob.blackboard.schemas import AbstractReading

SOURCE_TARGET = "predicted_target"
SOURCE_OBSTACLE = "predicted_obstacle"


class PredictionError(ValueError):
    """A move or an object state the prediction cannot use."""


def displace(
    distance: float, angle: float, forward: float, left: float, dtheta: float
) -> tuple[float, float]:
    """(d, α) of a fixed point after the robot moved by (forward, left) then turned dtheta.

    Turns are about the reference point (the rotation centre), as the thesis assumes.
    """
    x = distance * math.cos(angle) - forward
    y = distance * math.sin(angle) - left
    return math.hypot(x, y), wrap_angle(math.atan2(y, x) - dtheta)


def predict_move(
    distance: float, angle: float, move: str, geometry: RobotGeometry | None = None
) -> tuple[float, float]:
    """The thesis's four moves (Figs. 33-36) with the sign of the angle kept."""
    g = geometry or RobotGeometry()
    try:
        fwd, left, dth = g.move_delta(move)
    except ValueError as e:
        raise PredictionError(str(e)) from None
    return displace(distance, angle, fwd, left, dth)


class ObjectPrediction:
    """One prediction sensor: remembers an object and carries it through the moves made."""

    def __init__(
        self,
        source: str,
        *,
        geometry: RobotGeometry | None = None,
        sigma_m: float = 0.02,
        sigma_growth_m: float = 0.01,
        sigma_angle_min_deg: float = 0.5,
        max_sigma_m: float = 0.5,
    ) -> None:
        for name, v in (("sigma_m", sigma_m), ("sigma_growth_m", sigma_growth_m),
                        ("sigma_angle_min_deg", sigma_angle_min_deg),
                        ("max_sigma_m", max_sigma_m)):
            if not math.isfinite(v) or v < 0 or (name in ("sigma_m", "max_sigma_m") and v == 0):
                raise PredictionError(f"{source}: {name} must be finite and positive, got {v}")
        self.source = source
        self.geometry = geometry or RobotGeometry()
        self.sigma_m = sigma_m
        self.sigma_growth_m = sigma_growth_m
        self.sigma_angle_min = math.radians(sigma_angle_min_deg)
        self.max_sigma_m = max_sigma_m
        self._state: tuple[float, float, float, float] | None = None
        self.moves_unseen = 0
        self.moves_since_update = 0

    @property
    def known(self) -> bool:
        return self._state is not None

    def update(self, estimate: AbstractReading, *, seen: bool = True) -> None:
        """Anchor on a new fused estimate; ``seen`` = a physical sensor contributed to it."""
        if not estimate.valid or estimate.distance is None:
            self._state = None
            self.moves_unseen = 0
            self.moves_since_update = 0
            return
        vals = (estimate.distance, estimate.sigma_distance, estimate.angle, estimate.sigma_angle)
        if any(v is None or not math.isfinite(v) for v in vals) or min(vals[1], vals[3]) <= 0:
            raise PredictionError(f"{self.source}: estimate has a non-finite or zero-σ value: "
                                  f"{vals}")
        self._state = (float(vals[0]), float(vals[1]), wrap_angle(float(vals[2])), float(vals[3]))
        self.moves_since_update = 0
        if seen:
            self.moves_unseen = 0

    def forget(self) -> None:
        self._state = None
        self.moves_unseen = 0
        self.moves_since_update = 0

    def apply_move(self, move: str) -> None:
        """Carry the object through one completed move; σ grows (ch. 4, 2 cm per move)."""
        self.apply_displacement(self._delta(move))

    def apply_displacement(self, fwd_left_dth: tuple[float, float, float]) -> None:
        """Carry the object through a displacement (a whole move, or the part of a move cut
        short that motion reports); σ grows as for one move."""
        if self._state is None:
            return
        d, sd, a, sa = self._state
        d2, a2 = displace(d, a, *fwd_left_dth)
        step_sigma = self.sigma_m + self.sigma_growth_m * self.moves_unseen
        sd2 = math.hypot(sd, step_sigma)
        ang_sigma = max(math.atan2(step_sigma, max(d2, 1e-3)), self.sigma_angle_min)
        sa2 = min(math.hypot(sa, ang_sigma), math.pi)
        self._state = (d2, sd2, a2, sa2)
        self.moves_unseen += 1
        self.moves_since_update += 1

    def _delta(self, move: str) -> tuple[float, float, float]:
        try:
            return self.geometry.move_delta(move)
        except ValueError as e:
            raise PredictionError(str(e)) from None

    def reading(self, stamp: float = 0.0) -> AbstractReading:
        """The prediction as an abstract sensor reading (invalid when nothing is known)."""
        if self._state is None:
            return AbstractReading(stamp=stamp, source=self.source, valid=False, status="lost")
        d, sd, a, sa = self._state
        if sd > self.max_sigma_m:
            return AbstractReading(stamp=stamp, source=self.source, valid=False,
                                   status="out_of_range")
        return AbstractReading(stamp=stamp, source=self.source, valid=True, status="ok",
                               distance=d, sigma_distance=sd, angle=a, sigma_angle=sa)
