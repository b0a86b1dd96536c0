"""The fusion step: explicit accuracy bounds decide who sees what, fuzzy rules weigh them.

Thesis ch. 5. Four abstract sensors come in — sonar, camera, predicted target, predicted
obstacle — and a target and an obstacle go out, each value a weighted average of the
inputs that can see it (the formula under Fig. 48), with the weights from four fuzzy rule
bases (target distance/angle, obstacle distance/angle) and the σ of an output averaged with
the same weights. The explicit-accuracy-bounds gate ([x − 3σ, x + 3σ]) runs first and
zeroes the weight of a sensor that measures another object: the sonar on an obstacle when
its interval misses the camera's, or a prediction whose interval misses the new reading.
Fuzzy COG cannot give an exact zero, which is why the thesis gates outside the controller.

:class:`Fusion` holds the state (the latest readings, the two prediction sensors) and is
what a bus process wraps: ``on_reading``, ``on_move_result``, ``estimate(now)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import msgspec

from pneurob.blackboard.config import ConfigError, check_table
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult, reading_problem

from .config import FusionConfig
from .fuzzy import FuzzyError, FuzzySystem
from .prediction import SOURCE_OBSTACLE, SOURCE_TARGET, ObjectPrediction, PredictionError
from .rulefile import load_system

SONAR, CAMERA = "sonar", "camera"
SOURCES = (SONAR, CAMERA, SOURCE_TARGET, SOURCE_OBSTACLE)
# short names used in rule files: us_distance, k_cam, ...
SHORT = {SONAR: "us", CAMERA: "cam", SOURCE_TARGET: "pt", SOURCE_OBSTACLE: "po"}
QUANTITIES = ("target_distance", "target_angle", "obstacle_distance", "obstacle_angle")
# which sources may carry weight for which quantity (the camera never sees obstacles,
# the obstacle prediction never the target)
ALLOWED = {
    "target_distance": (SONAR, CAMERA, SOURCE_TARGET),
    "target_angle": (SONAR, CAMERA, SOURCE_TARGET),
    "obstacle_distance": (SONAR, SOURCE_OBSTACLE),
    "obstacle_angle": (SONAR, SOURCE_OBSTACLE),
}
_FIELDS = ("distance", "distance_sigma", "angle", "angle_sigma")
DISPLACING = ("completed", "recovered")


class FusionError(ValueError):
    """Bad input to the fusion (a reading, a move result, a rule file, the clock)."""


def checked(config: FusionConfig) -> FusionConfig:
    """A table built in code, checked against the rules written on its fields (FusionError)."""
    try:
        return check_table(config, "fusion")
    except ConfigError as exc:
        raise FusionError(str(exc)) from None


def check_reading(r: AbstractReading) -> None:
    """Raise FusionError unless the reading obeys the schema's rules (schemas.reading_problem).

    Decoded messages are already checked by the schema; this protects direct API use
    (fields can be assigned after construction).
    """
    if not isinstance(r, AbstractReading):
        raise FusionError(f"expected an AbstractReading, got {type(r).__name__}")
    if not isinstance(r.stamp, int | float) or not math.isfinite(r.stamp):
        raise FusionError(f"{r.source}: stamp must be finite, got {r.stamp!r}")
    problem = reading_problem(r)
    if problem:
        raise FusionError(f"{r.source}: {problem}")


def overlap(a: AbstractReading, b: AbstractReading, k: float, field: str = "distance") -> bool:
    """Do [x − kσ, x + kσ] of two valid readings overlap (explicit accuracy bounds)?"""
    xa, xb = getattr(a, field), getattr(b, field)
    sa, sb = getattr(a, f"sigma_{field}"), getattr(b, f"sigma_{field}")
    return abs(xa - xb) <= k * (sa + sb)


@dataclass
class Gate:
    """The accuracy-bounds decisions of one fusion step."""

    sonar_on_target: bool = False
    sonar_on_obstacle: bool = False
    camera_sees_target: bool = False
    predicted_target_kept: bool = False
    predicted_obstacle_kept: bool = False
    fallback_weights: bool = False

    def as_dict(self) -> dict[str, bool]:
        return dict(self.__dict__)


def as_target(sonar: AbstractReading | None, radius: float) -> AbstractReading | None:
    """The sonar reading as a target distance: the echo comes from the ball's near surface,
    the camera (and so the target) measures to its centre, ``radius`` further on."""
    if sonar is None or not sonar.valid or radius <= 0.0:
        return sonar
    return msgspec.structs.replace(sonar, distance=sonar.distance + radius)


def decide_gate(
    readings: Mapping[str, AbstractReading | None], k: float, sonar_max_angle: float,
    target_radius: float = 0.0, sonar_target_max_sigma: float = math.inf,
    sonar_near: float = 0.0,
) -> Gate:
    """Who sees the target, who the obstacle (thesis ch. 5, explicit accuracy bounds).

    The sonar is compared with the target readings as ``as_target`` puts it (ball centre),
    with the obstacle readings as it is. A sonar reading wider than
    ``sonar_target_max_sigma`` is never the target (its mean lies between two objects), nor
    one at ``sonar_near`` or nearer (the blanking edge: the object may be nearer still)."""
    s, c = readings.get(SONAR), readings.get(CAMERA)
    pt, po = readings.get(SOURCE_TARGET), readings.get(SOURCE_OBSTACLE)
    s = s if s is not None and s.valid else None
    c = c if c is not None and c.valid else None
    pt = pt if pt is not None and pt.valid else None
    po = po if po is not None and po.valid else None
    g = Gate(camera_sees_target=c is not None)
    st = as_target(s, target_radius)

    def in_sonar_view(r: AbstractReading) -> bool:
        return abs(r.angle) - k * r.sigma_angle <= sonar_max_angle

    # the prediction of the target survives only if it agrees with a fresh target reading
    if pt is not None:
        # distance AND bearing: a move that did not happen (a turn reported complete while
        # the robot stuck) leaves the distance right and the bearing wrong by 16° a turn
        g.predicted_target_kept = (overlap(pt, c, k) and overlap(pt, c, k, "angle")) \
            if c is not None else True
    if s is not None and st is not None and (s.sigma_distance > sonar_target_max_sigma
                                             or s.distance <= sonar_near):
        g.sonar_on_obstacle = True
    elif s is not None and st is not None:
        if c is not None:
            g.sonar_on_target = overlap(st, c, k) and in_sonar_view(c)
        elif pt is not None:
            g.sonar_on_target = overlap(st, pt, k) and in_sonar_view(pt)
        g.sonar_on_obstacle = not g.sonar_on_target
    if pt is not None and c is None and st is not None and not g.sonar_on_target \
            and abs(pt.angle) + k * pt.sigma_angle <= sonar_max_angle \
            and st.distance - k * st.sigma_distance > pt.distance + k * pt.sigma_distance:
        # the sonar looks straight through where the target should be (surely inside the
        # beam) and its first echo comes from beyond: the target is not there. A nearer
        # echo only hides the target (an obstacle in the way), so the memory stays.
        g.predicted_target_kept = False
    if po is not None:
        if g.sonar_on_obstacle:
            g.predicted_obstacle_kept = overlap(po, s, k)
        elif s is not None or _no_echo(readings.get(SONAR)):
            # the sonar looks straight on and saw the target or nothing: an obstacle it
            # should have seen is gone (or was the target)
            g.predicted_obstacle_kept = not in_sonar_view(po)
            if g.sonar_on_target and overlap(po, s, k):
                g.predicted_obstacle_kept = False
        else:
            g.predicted_obstacle_kept = True  # sonar silent for another reason: keep memory
    return g


def _no_echo(r: AbstractReading | None) -> bool:
    return r is not None and not r.valid and r.status == "no_echo"


class FusionCore:
    """Stateless fusion of four readings with four rule bases."""

    def __init__(self, config: FusionConfig | None = None,
                 systems: Mapping[str, FuzzySystem] | None = None) -> None:
        self.config = config or FusionConfig()
        cfg = self.config
        checked(cfg)
        if systems is None:
            systems = {}
            for q in QUANTITIES:
                try:
                    systems[q] = load_system(cfg.rule_path(q), aggregation=cfg.aggregation,
                                             resolution=cfg.resolution)
                except FuzzyError as e:
                    raise FusionError(f"{q} rules: {e}") from None
        self.systems = dict(systems)
        for q in QUANTITIES:
            if q not in self.systems:
                raise FusionError(f"missing rule base for {q}")
            self._check_system(q, self.systems[q])

    @staticmethod
    def _check_system(q: str, system: FuzzySystem) -> None:
        allowed_k = {f"k_{SHORT[s]}" for s in ALLOWED[q]}
        bad = set(system.outputs) - allowed_k
        if bad:
            raise FusionError(f"{q} rules: outputs {sorted(bad)} are not weights of sources "
                              f"that can see it; allowed are {sorted(allowed_k)}")
        names = {f"{SHORT[s]}_{f}" for s in SOURCES for f in _FIELDS}
        bad = set(system.inputs) - names
        if bad:
            raise FusionError(f"{q} rules: unknown inputs {sorted(bad)}; inputs are named "
                              "<us|cam|pt|po>_<distance|distance_sigma|angle|angle_sigma>")

    @staticmethod
    def fuzzy_inputs(readings: Mapping[str, AbstractReading | None]) -> dict:
        """The 16 controller inputs (metres, degrees; angles as magnitudes).

        Distances and angles are Gaussian input sets with their measured σ (thesis Fig. 49);
        the σ values themselves are singletons.
        """
        out: dict[str, object] = {}
        for src in SOURCES:
            r = readings.get(src)
            p = SHORT[src]
            if r is None or not r.valid:
                out.update({f"{p}_{f}": None for f in _FIELDS})
                continue
            sa = math.degrees(r.sigma_angle)
            out[f"{p}_distance"] = (r.distance, r.sigma_distance)
            out[f"{p}_distance_sigma"] = r.sigma_distance
            out[f"{p}_angle"] = (abs(math.degrees(r.angle)), sa)
            out[f"{p}_angle_sigma"] = sa
        return out

    def fuse(self, readings: Mapping[str, AbstractReading | None], stamp: float = 0.0
             ) -> FusionEstimate:
        cfg = self.config
        gate = decide_gate(readings, cfg.gate_sigma_factor, math.radians(cfg.sonar_max_angle_deg),
                           cfg.target_radius_m, cfg.sonar_target_max_sigma_m,
                           cfg.geometry.sonar_offset_m + cfg.sonar_blanking_edge_m)
        as_ball = {**readings, SONAR: as_target(readings.get(SONAR), cfg.target_radius_m)}
        usable_target = {
            SONAR: gate.sonar_on_target,
            CAMERA: gate.camera_sees_target,
            SOURCE_TARGET: gate.predicted_target_kept,
        }
        usable_obstacle = {
            SONAR: gate.sonar_on_obstacle,
            SOURCE_OBSTACLE: gate.predicted_obstacle_kept,
        }
        inputs = self.fuzzy_inputs(readings)
        weights: dict[str, dict[str, float]] = {}
        firing: dict[str, list[float]] = {}
        values: dict[str, tuple[float, float] | None] = {}
        for q in QUANTITIES:
            usable = usable_target if q.startswith("target") else usable_obstacle
            field = "distance" if q.endswith("distance") else "angle"
            system = self.systems[q]
            want = [f"k_{SHORT[s]}" for s in ALLOWED[q]
                    if usable.get(s) and f"k_{SHORT[s]}" in system.outputs]
            sys_inputs = {k: inputs[k] for k in system.inputs}
            res = system.evaluate(sys_inputs, outputs=want)
            firing[q] = [float(t) for t in res.firing]
            w: dict[str, float] = {}
            for s in ALLOWED[q]:
                k = res.outputs.get(f"k_{SHORT[s]}")
                w[s] = float(k) if (usable.get(s) and k is not None) else 0.0
            present = [s for s in ALLOWED[q] if usable.get(s)]
            if present and sum(w.values()) <= 0.0:
                # sources see it but no rule fired for any: average them equally
                w = {s: (1.0 if s in present else 0.0) for s in ALLOWED[q]}
                gate.fallback_weights = True
            weights[q] = w
            source = as_ball if q.startswith("target") else readings
            values[q] = _weighted(source, w, field) if present else None
        target = _reading("target", values["target_distance"], values["target_angle"], stamp)
        obstacle = _reading("obstacle", values["obstacle_distance"], values["obstacle_angle"],
                            stamp)
        return FusionEstimate(
            stamp=stamp, target=target, obstacle=obstacle, weights=weights, firing=firing,
            behaviour="straight_ahead" if gate.sonar_on_target else "plan", gate=gate.as_dict(),
        )


def _weighted(readings: Mapping[str, AbstractReading | None], w: Mapping[str, float],
              field: str) -> tuple[float, float] | None:
    total = sum(w.values())
    if total <= 0.0:
        return None
    x = sum(wi * getattr(readings[s], field) for s, wi in w.items() if wi > 0) / total
    sx = sum(wi * getattr(readings[s], f"sigma_{field}") for s, wi in w.items() if wi > 0) / total
    if not (math.isfinite(x) and math.isfinite(sx)) or sx <= 0:
        return None
    return x, sx


def _reading(source: str, dist: tuple[float, float] | None, ang: tuple[float, float] | None,
             stamp: float) -> AbstractReading:
    if dist is None or ang is None:
        return AbstractReading(stamp=stamp, source=source, valid=False, status="lost")
    return AbstractReading(stamp=stamp, source=source, valid=True, status="ok",
                           distance=max(dist[0], 0.0), sigma_distance=dist[1],
                           angle=max(-math.pi, min(math.pi, ang[0])), sigma_angle=ang[1])


class Fusion:
    """The fusion agent's state: latest readings, the two prediction sensors, last estimate.

    A process wrapper feeds ``on_reading`` (sonar and camera readings), ``on_move_result``
    (motion results) and calls ``estimate(now)`` once per control cycle. Bad input raises
    :class:`FusionError` and leaves the state defined (the offending source is cleared).
    """

    def __init__(self, config: FusionConfig | None = None, *,
                 now: Callable[[], float] | None = None,
                 systems: Mapping[str, FuzzySystem] | None = None) -> None:
        self.config = config or FusionConfig()
        cfg = self.config
        checked(cfg)
        self.core = FusionCore(cfg, systems)
        kw = dict(geometry=cfg.geometry, sigma_m=cfg.prediction_sigma_m,
                  sigma_growth_m=cfg.prediction_sigma_growth_m,
                  sigma_angle_min_deg=cfg.prediction_sigma_angle_min_deg,
                  max_sigma_m=cfg.max_prediction_sigma_m)
        try:
            self.target_prediction = ObjectPrediction(SOURCE_TARGET, **kw)
            self.obstacle_prediction = ObjectPrediction(SOURCE_OBSTACLE, **kw)
        except PredictionError as e:
            raise FusionError(str(e)) from None
        self._now = now
        self.readings: dict[str, AbstractReading | None] = {SONAR: None, CAMERA: None}
        self.taken_at: dict[str, float] = {SONAR: 0.0, CAMERA: 0.0}
        self.last: FusionEstimate | None = None
        self.rejected = 0
        # frame bookkeeping: a reading describes the robot frame it was taken in, so one
        # taken before (or during) a move is in the wrong frame after it
        self.moving = False
        self.moved_at = -math.inf
        self.dropped = 0

    def on_reading(self, reading: AbstractReading, kind: str | None = None, *,
                   taken_at: float | None = None) -> bool:
        """Store the latest sonar or camera reading (``kind`` defaults to its source).

        ``taken_at`` is when the measurement began (default: its stamp). A reading taken
        while the robot moves, or before the last move ended, is in a frame the robot has
        left: it is dropped (False returned, ``dropped`` counted), not an error.
        """
        kind = kind or getattr(reading, "source", None)
        if kind not in self.readings:
            self.rejected += 1
            raise FusionError(f"reading from unknown source {kind!r}; expected 'sonar' or "
                              "'camera' (or pass kind=)")
        try:
            check_reading(reading)
        except FusionError:
            self.readings[kind] = None
            self.rejected += 1
            raise
        began = reading.stamp if taken_at is None else taken_at
        if not (isinstance(began, int | float) and math.isfinite(began)):
            self.rejected += 1
            raise FusionError(f"{kind}: taken_at must be a finite time, got {taken_at!r}")
        if self.moving or began < self.moved_at:
            self.dropped += 1
            return False
        self.readings[kind] = reading
        self.taken_at[kind] = float(began)
        return True

    def on_motion(self, moving: bool, stamp: float | None = None) -> None:
        """The robot started (True) or stopped (False) moving, at ``stamp``.

        Starting clears the sonar and camera readings: the robot is leaving their frame.
        Stopping (a motion result of any kind, even an aborted move that went part way)
        marks ``stamp`` as the start of the new frame; older readings stay out.
        """
        if stamp is not None and not (isinstance(stamp, int | float) and math.isfinite(stamp)):
            raise FusionError(f"motion stamp must be a finite time, got {stamp!r}")
        if moving:
            self.moving = True
            self.readings = {SONAR: None, CAMERA: None}
            return
        self.moving = False
        if stamp is not None:
            self.moved_at = max(self.moved_at, float(stamp))
        for k, at in self.taken_at.items():
            if self.readings[k] is not None and at < self.moved_at:
                self.readings[k] = None

    def on_move_result(self, result: MoveResult) -> None:
        """Carry both predictions through a move that actually displaced the robot."""
        if not isinstance(result, MoveResult):
            raise FusionError(f"expected a MoveResult, got {type(result).__name__}")
        if result.outcome not in DISPLACING:
            return
        try:
            self.config.geometry.move_delta(result.move)
        except ValueError as e:
            self.rejected += 1
            raise FusionError(f"move result {result.seq}: {e}") from None
        self.target_prediction.apply_move(result.move)
        self.obstacle_prediction.apply_move(result.move)
        self.on_motion(False, result.stamp)

    def on_partial_move(self, delta: tuple[float, float, float], stamp: float) -> None:
        """Carry both predictions through the displacement of a move cut short (e-stop,
        bumper, crash): motion reports what it really moved (robot frame)."""
        if not all(isinstance(v, float) and math.isfinite(v) for v in delta):
            self.rejected += 1
            raise FusionError(f"partial displacement must be finite numbers, got {delta!r}")
        self.target_prediction.apply_displacement(delta)
        self.obstacle_prediction.apply_displacement(delta)
        self.on_motion(False, stamp)

    def current_readings(self, now: float) -> dict[str, AbstractReading | None]:
        """Sonar and camera readings young enough to use, and both predictions.

        Only readings taken since the last move are stored, so a sonar reading describes
        the robot's present frame; it is held for ``sonar_hold_s`` (the sonar measures
        only between moves and a series takes several seconds), the camera, which
        reports continuously, for ``max_reading_age_s``.
        """
        out: dict[str, AbstractReading | None] = {}
        limit = {SONAR: max(self.config.sonar_hold_s, self.config.max_reading_age_s),
                 CAMERA: self.config.max_reading_age_s}
        for k, r in self.readings.items():
            out[k] = r if r is not None and abs(now - r.stamp) <= limit[k] else None
        out[SOURCE_TARGET] = self.target_prediction.reading(now)
        out[SOURCE_OBSTACLE] = self.obstacle_prediction.reading(now)
        return out

    def estimate(self, now: float | None = None) -> FusionEstimate:
        """Fuse what is known at ``now`` and re-anchor the predictions on the result."""
        if now is None:
            if self._now is None:
                raise FusionError("estimate() needs now= or a now callable")
            now = self._now()
        if not isinstance(now, int | float) or not math.isfinite(now):
            raise FusionError(f"now must be a finite time, got {now!r}")
        readings = self.current_readings(float(now))
        est = self.core.fuse(readings, stamp=float(now))
        g = est.gate
        target_seen = g["camera_sees_target"] or g["sonar_on_target"]
        self.target_prediction.update(est.target, seen=target_seen)
        self.obstacle_prediction.update(est.obstacle, seen=g["sonar_on_obstacle"])
        self.last = est
        return est
