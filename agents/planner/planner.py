"""The planner: fused estimates and move results in, one discrete move and a state out.

A thin process wrapper feeds ``on_estimate`` (fusion/estimate) and ``on_move_result``
(motion/result), calls ``plan()`` once per control cycle and publishes what it returns on
planner/move and planner/state, and ``snapshot_map()`` on planner/map. Bad input raises
``PlannerInputError`` before anything is changed; the wrapper counts it and carries on.

The map is re-centred (``recentre_if_needed``) whenever the robot comes within
``recentre_margin_m`` of its edge, before an estimate is stamped and before a plan; the
``on_recentre(origin)`` hook runs inside the same write-guard window as the shift, so a
process can write the new origin into the shared-memory header atomically with the arrays.

States on planner/state: ``no_target``, ``planning`` (with or without a move: the detail says
why there is none), ``straight_ahead``, ``reached``, ``unreachable`` (the target is inside an
obstacle, enclosed, or outside the map with clamping off), ``boxed_in`` (the field leads on
but no discrete move follows it), ``flat`` (the field carries no trustworthy direction here).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass

import msgspec
import numpy as np

from pneurob.blackboard.robot import RobotGeometry, completed_moves, wrap_angle
from pneurob.blackboard.schemas import (
    INVERSE,
    MOVES,
    STEPS,
    AbstractReading,
    FusionEstimate,
    MoveCommand,
    MoveResult,
    PlannerMap,
    PlannerState,
    reading_problem,
)

from .config import PlannerConfig
from .grid import Grid, GridError
from .moves import MoveEvaluator, apply_move, candidate_sequences
from .search import TargetSearch, beam_sector
from .solver import LOW_VALUE, THESIS_FREE_INIT, SolverError, solve, solve_log, solve_thesis
from .stamp import (
    decay_obstacles,
    mark_visit,
    polar_to_world,
    stamp_goal,
    stamp_obstacle,
    trail_mask,
)

CLAMPED_GOAL_M = 0.6  # half the stretch of map edge a target beyond the map pulls toward
EDGE_BAND_CELLS = 14  # how deep into the map it reaches: a 23 cm step plus a cell lands in it


def w_sonar(estimate: FusionEstimate) -> float:
    """The sonar's weight in the fused obstacle (1 for an estimate built without weights)."""
    if not estimate.weights:
        return 1.0
    return (estimate.weights.get("obstacle_distance") or {}).get("sonar", 0.0)


@dataclass
class NearStamp:
    """A blanking-edge obstacle stamp (``sonar_near_m``) and what it changed, so it can be
    taken back once the robot has walked away from where it was measured (the sonar
    measures the place again, from beyond its blanking, when the robot comes back)."""

    x: float
    y: float
    window: tuple[slice, slice]
    old: np.ndarray  # occupancy in the window before the stamp
    new: np.ndarray  # and after it

    def shift(self, di: int, dj: int, shape: tuple[int, int]) -> bool:
        """Follow Grid.shift (new cell (i, j) = old (i + di, j + dj)); False when the
        stamp has left the map."""
        rows, cols = self.window
        r0, r1 = rows.start - di, rows.stop - di
        c0, c1 = cols.start - dj, cols.stop - dj
        a0, a1 = max(0, r0), min(shape[0], r1)
        b0, b1 = max(0, c0), min(shape[1], c1)
        if a0 >= a1 or b0 >= b1:
            return False
        crop = (slice(a0 - r0, a1 - r0), slice(b0 - c0, b1 - c0))
        self.old, self.new = self.old[crop], self.new[crop]
        self.window = (slice(a0, a1), slice(b0, b1))
        return True

    def undo(self, occupancy: np.ndarray) -> None:
        """Cells still holding this stamp's value get their old one back (a later, solid
        stamp that raised a cell further keeps it)."""
        win = occupancy[self.window]
        mask = (win == self.new) & (self.new > self.old)
        win[mask] = self.old[mask]


class PlannerInputError(ValueError):
    """An estimate, move result or grid the planner refuses; the message names the problem."""


def growth_m(config: PlannerConfig, geometry: RobotGeometry) -> float:
    """Obstacle growth: (d_robot + d_security) / 2 unless configured (see config.py)."""
    if config.growth_m >= 0:
        return config.growth_m
    return 0.5 * (geometry.diameter_m + geometry.security_m)


def _check_reading(name: str, r: AbstractReading) -> None:
    problem = reading_problem(r)  # the schema's rules, for estimates handed over in code
    if problem:
        raise PlannerInputError(f"{name}: {problem}")


def _seen_by(estimate: FusionEstimate, sensors: tuple[str, ...]) -> bool:
    """One of ``sensors`` carries weight in the fused target; an estimate without weights
    (built by hand, tests) counts as seen when valid."""
    if not estimate.target.valid:
        return False
    w = estimate.weights.get("target_angle") or estimate.weights.get("target_distance")
    return not w or any(w.get(sensor, 0.0) > 0.0 for sensor in sensors)


def target_seen(estimate: FusionEstimate) -> bool:
    """A physical sensor (camera or sonar) carries weight in the fused target."""
    return _seen_by(estimate, ("camera", "sonar"))


def camera_sees_target(estimate: FusionEstimate) -> bool:
    """The camera carries weight in the fused target."""
    return _seen_by(estimate, ("camera",))


class Planner:
    """Map building, field solving and move choice over one ``Grid``."""

    # optimized mode: solve and choose moves on the log of the field (solver.solve_log, Wray
    # et al. 2016), so a cell far below the smallest double keeps its direction; the grid's
    # potential (shared memory, viewers, a restart's warm start) gets exp of it
    log_field = True

    def __init__(
        self,
        config: PlannerConfig | None = None,
        geometry: RobotGeometry | None = None,
        grid: Grid | None = None,
        clock: Callable[[], float] = time.monotonic,
        write_guard: Callable[[], AbstractContextManager] | None = None,
        on_recentre: Callable[[tuple[float, float]], None] | None = None,
    ) -> None:
        """``write_guard()`` is entered around every write to the grid's arrays (e.g. the
        segment's seqlock: odd on enter, even on exit). The solver iterates on a private
        copy, so the guarded window of a solve is one array copy, not the whole solve.
        ``on_recentre(new_origin)`` is called inside the guard after the map moved."""
        self.config = config or PlannerConfig()
        self.guard = write_guard or contextlib.nullcontext
        self.geometry = geometry or RobotGeometry()
        self.clock = clock
        cfg = self.config
        res = cfg.resolution_m
        if grid is None:
            origin = (-cfg.cols * res * cfg.start_fraction_x,
                      -cfg.rows * res * cfg.start_fraction_y)
            grid = Grid.allocate(cfg.rows, cfg.cols, res, origin)
        self.grid = grid
        self.on_recentre = on_recentre
        # capped at a quarter of the shorter side, so a re-centred robot is never in the margin
        margin = min(max(0.0, cfg.recentre_margin_m) / grid.resolution, min(grid.shape) / 4.0)
        self.recentre_cells = int(round(margin))
        self.recentred = 0  # shifts since construction
        self._recentred_since_plan = False
        self.growth_cells = growth_m(cfg, self.geometry) / grid.resolution
        self.sequences = candidate_sequences(cfg.sequence_depth, cfg.max_turns)
        self.forward_sequences = [q for q in self.sequences if "backward" not in q]
        self.behaviour = "plan"
        self.goal_clamped = False
        self._clamped_xy = (0.0, 0.0)
        self.target_out_of_map = False
        self.rejected = 0
        self.search = TargetSearch(cfg, grid.shape, self.geometry)
        self.unseen_moves = 0  # completed moves since a sensor last saw the target
        # a sensor saw the target since this planner started (a restarted one takes the
        # target from the map and has not counted its unseen moves: no sight line on it)
        self._sighted = False
        # where the robot stood when a sensor saw the target (odometry frame), and the target
        # then: the camera's sight of the ball proves only the lines from these places, so the
        # sight line takes only poses inside the fan they span (Planner._witnessed)
        self._witnesses: list[tuple[float, float]] = []
        self._witnessed_target: tuple[float, float] | None = None
        self._unseen_looks = 0  # estimates in a row without a sighting
        self.ball_target = True  # False: a point placed by set_target_xy (no ball, no memory)
        self._reached: tuple[float, float, tuple[float, float, float]] | None = None  # target, pose
        self.contacts = 0
        self._near_stamps: list[NearStamp] = []  # blanking-edge stamps, forgotten later
        self._contact_points: list[tuple[float, float]] = []  # where contacts were stamped
        # headings the sonar measured from where the robot stands (cleared by a step): a
        # forward step after turning back to one is as blind as a first one (moves.py)
        self._looks: list[float] = []
        self._look_stamp = 0.0  # sensed_at of the last sonar series counted as a look
        self._last_move = ""  # the move of the last command issued
        # moves that met something and left the robot where it stood (an aborted step back
        # whose rear or side met a solid, a turn a corner stopped): not tried again from
        # this pose; a move that changes the pose clears them. Without this a robot whose
        # only free-looking move kept failing chose it 100 times (5 m room 15 of seed 7)
        self._failed_moves: set[str] = set()
        self._escapes = 0  # boxed-in escape moves in a row (config boxed_in_escapes)
        self._last_escape = ""
        # a restarted planner goes on after the last move it issued: a move issued but not
        # yet reported must not be issued again under the same seq (motion would walk it twice)
        self._seq = int(max(grid.get("next_planner_seq"), grid.get("issued_planner_seq")))
        self._iterations_done = grid.get("field_valid") > 0
        self._lphi: np.ndarray | None = None  # the log field (log_field), and its map origin
        self._lphi_origin: tuple[float, float] | None = None
        self._log_used = False  # the last solve was solve_log (value and tests in log)
        # restart: rebuild the derived masks from what the segment holds
        grid.rebuild(self.growth_cells, cfg.occupancy_threshold)
        if grid.get("target_valid") > 0:
            self._place_goal(grid.get("target_x"), grid.get("target_y"))

    # --- inputs --------------------------------------------------------------------------------

    def on_estimate(self, estimate: FusionEstimate) -> None:
        """Stamp the fused target and obstacle (relative to the present pose)."""
        _check_reading("target", estimate.target)
        _check_reading("obstacle", estimate.obstacle)
        self.recentre_if_needed()  # before stamping: what lies ahead should land on the map
        cfg = self.config
        pose = self.grid.pose
        self.behaviour = estimate.behaviour
        if estimate.sensed_at > 0.0 and estimate.sensed_at != self._look_stamp:
            self._look_stamp = estimate.sensed_at  # a new sonar series: a look at this heading
            self._looks.append(pose[2])
        t = estimate.target
        target_xy = None
        seen = camera_sees_target(estimate)
        if not seen and target_seen(estimate):
            # the sonar alone: its echo matched fusion's predicted target, but a wall in that
            # direction matches as well. The remembered ball walked off with it (5 m room 14
            # of seed 11: 0.8 m, then "reached" at a wall), and after the planner had
            # forgotten the target such an echo brought it back as a sighting (room 15: the
            # robot stopped 1.48 m from the ball, behind a wall). The memory stays where the
            # camera last put it; only the camera finds the ball (thesis ch. 4: the sonar
            # cannot tell the ball from anything else).
            t = AbstractReading(source=t.source, valid=False, status="lost")
        self._unseen_looks = 0 if seen else self._unseen_looks + 1
        if t.valid and (seen or self.grid.get("target_valid") > 0):
            self.ball_target = True
            if seen:
                self.unseen_moves = 0
                self._sighted = True
                self.search.reset()
            target_xy = polar_to_world(pose, t.distance, t.angle)  # type: ignore[arg-type]
            if seen:
                self._witness(pose, target_xy)
            with self.guard():
                self.grid.put("target_x", target_xy[0])
                self.grid.put("target_y", target_xy[1])
                self.grid.put("target_valid", 1.0)
            self._place_goal(*target_xy)
        elif self.grid.get("target_valid") > 0:
            target_xy = (self.grid.get("target_x"), self.grid.get("target_y"))
        o = estimate.obstacle
        self._observe_free(estimate)
        if not o.valid or w_sonar(estimate) <= 0.0:
            # no fresh echo in it: fusion's obstacle memory (its prediction sensor) is what
            # the map already holds; stamped again with the σ it grows by every move it
            # smeared a jamb's echo across the doorway beside it
            return
        if o.sigma_distance > cfg.max_sigma_distance_m or o.sigma_angle > cfg.max_sigma_angle_rad:
            return  # too vague to stamp: a wide arc would wall the robot in
        if o.distance > cfg.obstacle_stamp_range_m:  # type: ignore[operator]
            return  # far sonar evidence: a doorway may read closed from there (config.py)
        oxy = polar_to_world(pose, o.distance, o.angle)  # type: ignore[arg-type]
        if target_xy is not None and math.dist(oxy, target_xy) < cfg.target_is_obstacle_m:
            return  # the sonar sees the ball itself
        d, sd = o.distance, o.sigma_distance
        near = d <= cfg.sonar_near_m and w_sonar(estimate) > 0.0  # type: ignore[operator]
        if near:
            # at the blanking edge: somewhere between the bumper and the reading
            lo = self.geometry.bumper_offset_m + cfg.contact_depth_m
            d, sd = 0.5 * (lo + d), max(sd, 0.5 * (d - lo))  # type: ignore[operator]
        with self.guard():
            before = self.grid.occupancy.copy() if near else None
            window = stamp_obstacle(
                self.grid, d, sd, o.angle,  # type: ignore[arg-type]
                o.sigma_angle,  # type: ignore[arg-type]
                growth_cells=self.growth_cells, core_sigmas=cfg.core_sigmas,
                threshold=cfg.occupancy_threshold,
            )
            if near and window is not None and cfg.near_stamp_forget_m > 0:
                # a stamp this vague (a 30 cm blob) in front of a doorway closes it for good:
                # it is kept only while the robot stands near where it was measured
                self._near_stamps.append(NearStamp(pose[0], pose[1], window,
                                                   before[window], self.grid.occupancy[window]))

    def _observe_free(self, estimate: FusionEstimate) -> None:
        """The sonar's beam was free up to its echo: the search may count what the camera
        saw through it (search.py), and a forward step into it is no blind step (moves.py).
        The first echo counts, so an echo says that nothing was nearer in the beam, except
        at the blanking edge: the pair reads anything closer than its 40 cm (sonar
        min_range_m) as about that far, so an echo within ``sonar_near_m`` says nothing
        about the strip in front of the bumper. No echo at all frees only
        ``search_no_echo_free_m`` (a wall at a glancing angle returns none, ch. 4)."""
        cfg, g = self.config, self.geometry
        o, t = estimate.obstacle, estimate.target
        w = estimate.weights.get("obstacle_distance") or {}
        if not estimate.weights:
            # built by hand (tests, tools): no word on who saw what; as target_seen, the
            # readings count as seen, and the beam as free up to them
            free = min(r.distance for r in (o, t) if r.valid) if (o.valid or t.valid) \
                else cfg.search_view_range_m  # type: ignore[type-var]
            free -= 0.05
        elif (estimate.gate or {}).get("sonar_on_target") and t.valid:
            free = t.distance - cfg.ball_radius_m - 0.05  # type: ignore[operator]
            self._clear_beam(free)
        elif o.valid:
            if w.get("sonar", 0.0) <= 0.0:
                return  # the obstacle memory, not a fresh echo
            # at the blanking edge the obstacle may be anywhere nearer: nothing is free
            near = o.distance <= cfg.sonar_near_m  # type: ignore[operator]
            free = 0.0 if near else o.distance - 2.0 * o.sigma_distance - 0.05  # type: ignore[operator]
            self._clear_beam(free)
        else:
            free = cfg.search_no_echo_free_m
        self.search.observe(self.grid, min(free, cfg.search_view_range_m), g.sonar_offset_m,
                            0.5 * g.sonar_baseline_m)

    def _clear_beam(self, free_m: float) -> None:
        """Free-space evidence on the map: a first echo from beyond says nothing solid lies
        in the middle of the beam nearer than it, so stamps there are taken out (a jamb's
        echo placed a few degrees into a doorway closed it for the rest of the run; seen
        through the doorway later, it opens again). Only the beam's core (±
        ``sonar_clear_half_angle_deg``) and only beyond the blanking edge
        (``sonar_near_m``, where a contact stamp lies and the pair sees nothing)."""
        cfg, g = self.config, self.geometry
        if cfg.sonar_clear_half_angle_deg <= 0 or free_m <= cfg.sonar_near_m:
            return
        sector = beam_sector(self.grid, math.radians(cfg.sonar_clear_half_angle_deg),
                             min(free_m, cfg.search_view_range_m), cfg.sonar_near_m,
                             0.5 * g.sonar_baseline_m)
        if sector is None:
            return
        (rows, cols), mask = sector
        win = self.grid.occupancy[rows, cols]
        hit = mask & (win > 0)
        if not hit.any():
            return
        H, W = self.grid.shape
        k = int(math.ceil(self.growth_cells))  # the grown mask changes this far around them
        grown = (slice(max(0, rows.start - k), min(H, rows.stop + k)),
                 slice(max(0, cols.start - k), min(W, cols.stop + k)))
        with self.guard():
            win[hit] = 0
            self.grid.refresh_obstacles(*grown, self.growth_cells, cfg.occupancy_threshold)

    def set_target_xy(self, x: float, y: float) -> None:
        """Place the target at a point of the odometry frame (stand-alone planning, tests)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PlannerInputError(f"target must be finite, got ({x!r}, {y!r})")
        self.ball_target = False
        with self.guard():
            self.grid.put("target_x", x)
            self.grid.put("target_y", y)
            self.grid.put("target_valid", 1.0)
        self._place_goal(x, y)

    def on_contact(self, result: MoveResult) -> None:
        """A real bumper contact (a reversed or aborted move with bumper events): stamp an
        obstacle just beyond the bumper, across the body's width (or only where the map
        already holds an obstacle beside the strip the step swept, ``_mapped_at_bumper``),
        at the pose the move started from (the reflex undid it), so the step that hit is
        blocked from now on.
        Call it before the recovery steps are dead-reckoned (``on_motion_result`` does)."""
        if result.bumper_events <= 0 or result.outcome not in ("reversed", "aborted"):
            return
        g, cfg = self.geometry, self.config
        if result.move in ("left", "right"):
            # a turn is stopped by a front corner: the one swinging outward on that side
            half = 0.5 * g.body_width_m
            d = math.hypot(g.bumper_offset_m, half) + cfg.contact_depth_m
            angle = math.atan2(half, g.bumper_offset_m) * (-1.0 if result.move == "right" else 1.0)
            sigma_angle = math.atan2(0.5 * half, d)
        else:
            d = g.bumper_offset_m + cfg.contact_depth_m
            angle = 0.0
            sigma_angle = math.atan2(0.5 * g.body_width_m, d)
            side = self._mapped_at_bumper()
            x, y, th = self.grid.pose
            here = (x + d * math.cos(th), y + d * math.sin(th))
            first = all(math.dist(here, c) > 0.5 * g.body_width_m for c in self._contact_points)
            self._contact_points.append(here)
            if side is not None and first:
                # the map holds what the bumper met, a few cm off: the contact is there
                angle = math.atan2(side, d)
                sigma_angle = math.atan2(cfg.contact_attributed_half_m, d)
        with self.guard():
            stamp_obstacle(self.grid, d, cfg.contact_depth_m, angle, sigma_angle,
                           growth_cells=self.growth_cells, core_sigmas=cfg.core_sigmas,
                           threshold=cfg.occupancy_threshold)
        self.contacts += 1

    def _mapped_at_bumper(self) -> float | None:
        """Across the bumper (m, left positive), where the mapped obstacle nearest to it
        lies, if the map holds one within ``contact_attribution_m`` of the strip a forward
        step from the present pose sweeps with the front; None when it holds none."""
        g, cfg, grid = self.geometry, self.config, self.grid
        reach = cfg.contact_attribution_m
        if reach <= 0:
            return None
        x, y, th = grid.pose
        half = 0.5 * g.body_width_m
        lo, hi = g.bumper_offset_m - reach, g.bumper_offset_m + g.step_m + reach
        c, s = math.cos(th), math.sin(th)
        corners = [(x + a * c - b * s, y + a * s + b * c)
                   for a in (lo, hi) for b in (-half - reach, half + reach)]
        cells = [grid.to_cell(px, py) for px, py in corners]
        H, W = grid.shape
        r0 = max(0, int(math.floor(min(r for r, _ in cells))))
        r1 = min(H, int(math.ceil(max(r for r, _ in cells))) + 1)
        c0 = max(0, int(math.floor(min(q for _, q in cells))))
        c1 = min(W, int(math.ceil(max(q for _, q in cells))) + 1)
        if r0 >= r1 or c0 >= c1:
            return None
        rr, cc = np.nonzero(grid.occupancy[r0:r1, c0:c1] >= cfg.occupancy_threshold)
        if len(rr) == 0:
            return None
        px = grid.origin[0] + (cc + c0 + 0.5) * grid.resolution - x
        py = grid.origin[1] + (rr + r0 + 0.5) * grid.resolution - y
        along = px * c + py * s
        across = -px * s + py * c
        inside = (along >= lo) & (along <= hi) & (np.abs(across) <= half + reach)
        if not inside.any():
            return None
        k = int(np.argmin(np.where(inside, along, np.inf)))
        edge = half - cfg.contact_attributed_half_m
        return float(np.clip(across[k], -edge, edge))

    def on_motion_result(self, result: MoveResult) -> None:
        """A motion result as motion publishes it: the contact first, then each complete
        move it amounts to (RobotGeometry's completed_moves), or only the seq bookkeeping.
        A planner result already applied is skipped whole: its extra steps back carry no seq
        of their own, and a restarted planner that motion sends it again would walk them twice."""
        if not self.is_new_result(result):
            return
        self.on_contact(result)
        moves = completed_moves(result, self.geometry.step_m)
        if result.outcome in ("reversed", "aborted") and moves and self.config.body_footprint:
            moves = moves[:self._steps_back_possible(len(moves))]
        for move in moves or [result]:
            self.on_move_result(move)

    def _steps_back_possible(self, steps: int) -> int:
        """How many of the reflex's blind steps back the body can have made by the map:
        the rear has no bumper and stalls, unsensed, at what it backs into (a robot
        jammed in a corner dead-reckoned 0.69 m per contact, and its map ran off)."""
        grid = self.grid
        ev = self._evaluator(grid.blocked(), grid.potential)
        pose = grid.pose
        for k in range(steps):
            if not ev.footprint_free(pose, "backward"):
                return k
            pose = apply_move(pose, "backward", self.geometry)
        return steps

    def on_move_result(self, result: MoveResult) -> None:
        """Dead reckoning: completed and recovered moves displace the pose by their nominal
        delta (RobotGeometry.move_delta); reversed, aborted and refused ones do not."""
        if result.move not in MOVES:
            raise PlannerInputError(f"move result for unknown move {result.move!r}")
        with self.guard():
            self._apply_result(result)

    def is_new_result(self, result: MoveResult) -> bool:
        """False for a planner result already applied (a duplicate, a replay)."""
        return result.source != "planner" or result.seq >= self.grid.get("next_planner_seq")

    def on_partial_move(self, delta: tuple[float, float, float]) -> None:
        """Dead reckoning of the part of a move cut short (e-stop, bumper, crash) that is no
        whole move: motion reports the displacement it really made (robot frame). The
        caller applies it once per result (``is_new_result`` before ``on_move_result``)."""
        if not all(math.isfinite(v) for v in delta):
            raise PlannerInputError(f"partial displacement must be finite, got {delta!r}")
        with self.guard():
            grid = self.grid
            mark_visit(grid)
            x, y, th = grid.pose
            fwd, left, dth = delta
            if fwd or left:
                self._looks.clear()
            grid.pose = (x + fwd * math.cos(th) - left * math.sin(th),
                         y + fwd * math.sin(th) + left * math.cos(th), wrap_angle(th + dth))

    def _apply_result(self, result: MoveResult) -> None:
        grid = self.grid
        if result.source == "planner":
            if result.seq < grid.get("next_planner_seq"):
                return  # already applied (duplicate, or replay after a restart)
            grid.put("next_planner_seq", float(result.seq + 1))
            self._seq = max(self._seq, result.seq + 1)
        if result.outcome not in ("completed", "recovered"):
            if result.bumper_events > 0 and result.source == "planner" \
                    and not completed_moves(result, self.geometry.step_m):
                self._failed_moves.add(result.move)
            return
        self._failed_moves.clear()
        mark_visit(grid)
        grid.pose = apply_move(grid.pose, result.move, self.geometry)
        if result.move in STEPS:
            self._looks.clear()  # looks from elsewhere
        self._forget_near_stamps()
        self.search.on_move()
        if grid.get("target_valid") > 0 and self.ball_target:
            self.unseen_moves += 1
            if self.unseen_moves > self.config.target_memory_moves:
                self._forget_target()
        decay_obstacles(grid, self.config.obstacle_decay, self.growth_cells,
                        self.config.occupancy_threshold)

    def _forget_near_stamps(self) -> None:
        """Take back the blanking-edge stamps the robot has walked away from. Inside the
        guard."""
        if not self._near_stamps:
            return
        x, y, _ = self.grid.pose
        far = self.config.near_stamp_forget_m
        keep = []
        for stamp in reversed(self._near_stamps):  # the latest first: undo in reverse order
            if math.hypot(x - stamp.x, y - stamp.y) > far:
                stamp.undo(self.grid.occupancy)
                rows, cols = stamp.window
                self.grid.refresh_obstacles(rows, cols, self.growth_cells,
                                            self.config.occupancy_threshold)
            else:
                keep.append(stamp)
        self._near_stamps = keep[::-1]

    # --- re-centring ----------------------------------------------------------------------------

    def recentre_if_needed(self) -> bool:
        """Shift the map when the robot is within ``recentre_margin_m`` of an edge (only
        along the axis that is too close), so it stands ``recentre_slack_m`` beyond the
        margin (at most at the centre).

        Exact: whole cells move, the origin moves with them, pose and target keep their
        odometry coordinates. Exposed cells are unknown: no obstacle, no trail, and the
        solver's start value of a free cell as potential (warm start stays valid).
        Returns True when the map moved.
        """
        m = self.recentre_cells
        if m <= 0:
            return False
        grid = self.grid
        H, W = grid.shape
        r, c = grid.to_cell(*grid.pose[:2])
        i, j = math.floor(r), math.floor(c)
        keep = m + int(round(self.config.recentre_slack_m / grid.resolution))

        def along(k: int, n: int) -> int:  # the shift that brings cell k to ``keep`` from the edge
            if k < m:
                return k - min(keep, n // 2)
            if k >= n - m:
                return k - max(n - 1 - keep, n // 2)
            return 0

        return self._shift_map(along(i, H), along(j, W))

    def shift_toward_target(self) -> bool:
        """A target beyond the map's edge: move the window toward it, as far as keeps the
        robot out of the re-centring margin, so the field leads to the target itself and
        not to the stretch of edge in its direction (behind narrow-door's block, the edge
        point lay behind the wall and the field led the robot up and down that wall for
        ninety moves). Returns True when the map moved."""
        m = self.recentre_cells
        grid = self.grid
        if m <= 0 or grid.get("target_valid") <= 0 or not self.ball_target:
            return False
        H, W = grid.shape
        r, c = grid.to_cell(*grid.pose[:2])
        tr, tc = grid.to_cell(grid.get("target_x"), grid.get("target_y"))
        inside = int(math.ceil(self.config.target_radius_m / grid.resolution)) + 2

        def along(t: float, robot: float, n: int) -> int:
            lo, hi = inside, n - 1 - inside  # where the target should lie
            room_lo, room_hi = robot - (m + 1), (n - 1 - m - 1) - robot  # the robot's slack
            if t > hi:
                return max(0, min(math.ceil(t - hi), math.floor(room_lo)))
            if t < lo:
                return -max(0, min(math.ceil(lo - t), math.floor(room_hi)))
            return 0

        return self._shift_map(along(tr, r, H), along(tc, c, W))

    def _shift_map(self, di: int, dj: int) -> bool:
        if di == 0 and dj == 0:
            return False
        grid = self.grid
        fill = LOW_VALUE if self.config.mode == "optimized" else THESIS_FREE_INIT
        with self.guard():
            grid.shift(di, dj, fill)
            self._near_stamps = [n for n in self._near_stamps if n.shift(di, dj, grid.shape)]
            self.search.shift(di, dj)
            if self.on_recentre is not None:
                self.on_recentre(grid.origin)
        # derived masks exactly as a restarted planner would rebuild them
        grid.rebuild(self.growth_cells, self.config.occupancy_threshold)
        if grid.get("target_valid") > 0:
            self._place_goal(grid.get("target_x"), grid.get("target_y"))
        self.recentred += 1
        self._recentred_since_plan = True
        return True

    # --- planning ------------------------------------------------------------------------------

    def _witness(self, pose: tuple[float, float, float], target_xy: tuple[float, float]) -> None:
        """A sensor saw the target from ``pose``: one more line of the witnessed fan. A
        target that moved (continuous mode) starts a new fan."""
        seen = self._witnessed_target
        if seen is None or math.dist(seen, target_xy) > self.config.reached_hold_m:
            self._witnesses.clear()
            self._witnessed_target = target_xy
        if not self._witnesses or math.dist(self._witnesses[-1], pose[:2]) > 0.02:
            self._witnesses.append((pose[0], pose[1]))

    def _witnessed(self, x: float, y: float, tx: float, ty: float) -> bool:
        """The line from (x, y) to the target lies inside the fan of lines the target was
        seen along, widened by ``sight_line_fan_slack_m`` at (x, y). Beside a doorway the
        grown map is clear along a line through the unmapped wall next to it as well, and
        the sight line led the robot along the wall there (5 m room 1 of seed 7); only the
        lines the camera looked along are known free of walls."""
        if not self._witnesses:
            return False
        dist = math.hypot(x - tx, y - ty)
        if dist <= 1e-9:
            return True
        own = math.atan2(y - ty, x - tx)
        rel = [wrap_angle(math.atan2(wy - ty, wx - tx) - own) for wx, wy in self._witnesses]
        slack = math.atan2(self.config.sight_line_fan_slack_m, dist)
        return min(rel) <= slack and max(rel) >= -slack

    def _forget_target(self) -> None:
        """A long absence: the remembered target is dropped and the search starts again."""
        self._witnesses.clear()
        self._witnessed_target = None
        self.grid.put("target_valid", 0.0)
        self.grid.goal[:] = False
        self.goal_clamped = self.target_out_of_map = False  # the frontier is on the map
        self.unseen_moves = 0
        self.search.reset()

    def _place_goal(self, tx: float, ty: float) -> None:
        grid = self.grid
        margin = 1  # inside the blocked border ring
        self.target_out_of_map = not grid.inside_margin(tx, ty, margin)
        self.goal_clamped = False
        if self.target_out_of_map:
            if not self.config.clamp_target_to_map:
                grid.goal[:] = False
                return
            tx, ty = self._clamp(tx, ty, margin)
            self.goal_clamped = True
            self._clamped_xy = (tx, ty)
        stamp_goal(grid, tx, ty, self.config.target_radius_m / grid.resolution)  # private mask

    def _clamp(self, tx: float, ty: float, margin: int) -> tuple[float, float]:
        """Where the ray robot → target leaves the map (shrunk by a margin)."""
        g = self.grid
        x, y, _ = g.pose
        H, W = g.shape
        r = g.resolution
        lo_x, hi_x = g.origin[0] + (margin + 0.5) * r, g.origin[0] + (W - margin - 0.5) * r
        lo_y, hi_y = g.origin[1] + (margin + 0.5) * r, g.origin[1] + (H - margin - 0.5) * r
        dx, dy = tx - x, ty - y
        t = 1.0
        for p, d, lo, hi in ((x, dx, lo_x, hi_x), (y, dy, lo_y, hi_y)):
            if d > 0:
                t = min(t, (hi - p) / d)
            elif d < 0:
                t = min(t, (lo - p) / d)
        t = max(0.0, t)
        return min(max(x + t * dx, lo_x), hi_x), min(max(y + t * dy, lo_y), hi_y)

    def _still_reached(self, tx: float, ty: float) -> bool:
        """Reached before, the robot has not moved since, and the target is where it was
        (within ``reached_hold_m``): a new estimate of the same ball is no reason to walk."""
        if self._reached is None:
            return False
        rx, ry, pose = self._reached
        x, y, th = self.grid.pose
        stood = math.hypot(x - pose[0], y - pose[1]) < 1e-3 and abs(th - pose[2]) < 1e-3
        if stood and math.hypot(tx - rx, ty - ry) <= self.config.reached_hold_m:
            return True
        self._reached = None
        return False

    def _state(self, state: str, detail: str = "", **kw) -> PlannerState:
        return PlannerState(stamp=self.clock(), state=state, behaviour=self.behaviour,
                            detail=detail, **kw)

    def plan(self, now: float | None = None) -> tuple[MoveCommand | None, PlannerState]:
        """One planning step: a move to execute (or None) and the state to publish.

        ``now`` is the robot time of the decision (seconds, any origin; the search's head
        scan waits on it); None takes the planner's clock. Nothing else here reads a clock.
        """
        now = self.clock() if now is None else now
        command, state = self._plan(now)
        if command is None and state.state == "boxed_in" and self._failed_moves:
            # the moves that failed from here were the only ones left (an escape's inverse is
            # barred too): try them again rather than stand for good
            self._failed_moves.clear()
            command, state = self._plan(now)
        return command, state

    def _plan(self, now: float) -> tuple[MoveCommand | None, PlannerState]:
        cfg, grid = self.config, self.grid
        self.recentre_if_needed()
        if self.target_out_of_map and cfg.shift_toward_target:
            self.shift_toward_target()
        recentred, self._recentred_since_plan = self._recentred_since_plan, False
        if grid.get("target_valid") <= 0:
            return self._search(now)
        x, y, th = grid.pose
        tx, ty = grid.get("target_x"), grid.get("target_y")
        dist = math.hypot(tx - x, ty - y)
        memory = (f"; target out of view for {self.unseen_moves} moves, kept at its last "
                  "position" if self.unseen_moves else "")
        if self._still_reached(tx, ty):
            if self.ball_target and self._unseen_looks > cfg.reached_unseen_looks:
                # standing where it was reached, the camera has not seen the ball for this
                # many looks: it was moved out of view (continuous mode, thesis ch. 8; 28 of
                # 50 continuous runs of seed 3 stood "reached" 1-4 m from the moved ball).
                # What was searched before says nothing of where it is now.
                self.search.forget_searched()
                return self._search_again(now, "the ball is gone from where it was reached")
            return None, self._state("reached", f"target {dist:.2f} m away, where it was "
                                     f"reached{memory}")
        near = dist <= cfg.goal_reached_m or (self.ball_target
                                              and self._ball_ahead_within_step(tx, ty))
        if near and self.ball_target and self.unseen_moves > cfg.reach_unseen_moves:
            # at a target remembered for this many moves: not reached on memory alone (a
            # far camera reading is off by tens of cm; 5 m room 33 of seed 7 stopped 1.06 m
            # from the ball after 21 moves without a sighting). Search from here: its head
            # scan finds the ball if it is near, and a sighting decides.
            return self._search_again(now, f"target remembered for more than "
                                      f"{cfg.reach_unseen_moves} moves and not in view where "
                                      "it should be")
        if dist <= cfg.goal_reached_m:
            self._reached = (tx, ty, grid.pose)
            return None, self._state("reached", f"target {dist:.2f} m away{memory}")
        if self.ball_target and self._ball_ahead_within_step(tx, ty):
            self._reached = (tx, ty, grid.pose)
            return None, self._state("reached", f"target {dist:.2f} m away, ahead within one step "
                                     f"of the bumper{memory}")
        self._reached = None
        if self.target_out_of_map and not cfg.clamp_target_to_map:
            return None, self._state(
                "unreachable", f"target {dist:.2f} m away is outside the map "
                "(clamp_target_to_map is off)")
        blocked = grid.blocked()
        if self.behaviour == "straight_ahead" and not self.unseen_moves:
            ev = self._evaluator(blocked, grid.potential)
            if ev.step_free(grid.pose, "forward"):
                return self._command("forward"), self._state(
                    "straight_ahead", "target straight ahead, way clear", best_sequence=["forward"])
        if not (grid.goal & ~blocked).any() and self.goal_clamped:
            # the edge point is inside a stamp: pull toward the stretch of edge around it,
            # not "unreachable" (ours)
            stamp_goal(grid, *self._clamped_xy, CLAMPED_GOAL_M / grid.resolution)
            grid.goal &= ~grid.inner(1 + EDGE_BAND_CELLS)
        if not (grid.goal & ~blocked).any():
            if self.goal_clamped:
                detail = (f"target {dist:.2f} m away lies beyond the map edge, and the map edge "
                          "toward it is inside a grown obstacle")
            else:
                detail = "target inside a grown obstacle"
            return None, self._state("unreachable", detail)
        if cfg.sight_line and cfg.mode == "optimized" and self.ball_target and self._sighted \
                and self.unseen_moves <= cfg.sight_line_unseen_moves:
            sight = self._sight_line(blocked, tx, ty, memory)
            if sight is not None:
                return sight
        notes = []
        if self.goal_clamped:
            notes.append(f"goal clamped to the map edge: target {dist:.2f} m away, beyond the map")
        if recentred:
            notes.append(f"map re-centred, origin now ({grid.origin[0]:.2f}, "
                         f"{grid.origin[1]:.2f}) m")
        if memory:
            notes.append(memory.lstrip("; "))
        return self._descend(blocked, dist, notes)

    def _search_again(self, now: float, why: str) -> tuple[MoveCommand | None, PlannerState]:
        """The target is not where the robot stands for it: forget it and search, saying why."""
        self._forget_target()
        command, state = self._search(now)
        return command, msgspec.structs.replace(state, detail=f"{why}; {state.detail}")

    def _sight_line(self, blocked: np.ndarray, tx: float, ty: float, memory: str = ""
                    ) -> tuple[MoveCommand, PlannerState] | None:
        """The target is in view: of the collision-free forward-facing sequences that end
        nearer to it at a pose whose straight line to it crosses no grown obstacle (as far
        as the map reaches), the one that gets there soonest: its moves, the turns still
        needed to face the target from its end, and the rest of the line, in steps. Its
        first move, unless it undoes the last move; None: the field decides.

        The camera's sight of the ball says no wall stands on that line, the map says no
        mapped obstacle does; the line is then the shortest way the map allows. The field
        leaks through unmapped space: beside a doorway whose jambs are mapped and whose wall
        is not, it led round a jamb along the wall (doorway-turn, live; docs/autonomy.md)."""
        grid, g = self.grid, self.geometry
        x, y, _ = grid.pose
        ev = self._evaluator(blocked, grid.potential)
        if not ev.point_free(x, y):
            return None
        here = math.hypot(tx - x, ty - y)
        best: tuple[float, tuple[str, ...], float] | None = None
        for seq in self.forward_sequences:
            scored = ev.evaluate(grid.pose, seq)
            if scored is None:
                continue
            px, py, pth = scored.end
            rest = math.hypot(tx - px, ty - py)
            if rest >= here or not self._witnessed(px, py, tx, ty) \
                    or not self._line_clear(ev, blocked, scored.end, tx, ty):
                continue
            bearing = wrap_angle(math.atan2(ty - py, tx - px) - pth)
            turns = max(0, math.ceil((abs(bearing) - 0.5 * g.turn_rad) / g.turn_rad))
            cost = len(seq) + turns + rest / g.step_m
            if best is None or cost < best[0]:
                best = (cost, seq, bearing)
        if best is None:
            return None
        move = best[1][0]
        if move == INVERSE.get(self._last_move):
            # never undo the last move: the field turned away because no step along a line
            # was free from there (a jamb beside the body), and turning back to the line and
            # away again went on for a dozen moves (doorway-turn, live)
            return None
        self._escapes, self._last_escape = 0, ""
        return self._command(move), self._state(
            "planning", f"the line to the target clear from {len(best[1])} moves on "
            f"({math.degrees(best[2]):.0f}° off there){memory}", best_sequence=list(best[1]))

    def _line_clear(self, ev: MoveEvaluator, blocked: np.ndarray, pose, tx: float, ty: float
                    ) -> bool:
        """The straight line from ``pose`` to the target crosses no grown obstacle as far
        as the map reaches (beyond it nothing is known either way)."""
        x, y = pose[0], pose[1]
        dist = math.hypot(tx - x, ty - y)
        step = 0.5 * self.grid.resolution
        for k in range(1, int(math.ceil(dist / step)) + 1):
            t = min(1.0, k * step / dist)
            cell = ev.cell(x + t * (tx - x), y + t * (ty - y))
            if cell is None:
                return True
            if blocked[cell]:
                return False
        return True

    def _search(self, now: float) -> tuple[MoveCommand | None, PlannerState]:
        """No target known: the search behaviour (search.py) decides."""
        if not self.config.search_enabled:
            return None, self._state("no_target", "no target estimate yet")
        grid = self.grid
        blocked = grid.blocked()
        step = self.search.decide(grid, blocked, now)
        if step.action == "not_found":
            return None, self._state("not_found", step.detail)
        if step.action == "wait":
            return None, self._state("searching", step.detail)
        if step.action == "move":
            assert step.move is not None
            return self._command(step.move), self._state("searching", step.detail,
                                                         best_sequence=[step.move])
        assert step.goal is not None
        grid.goal[...] = step.goal
        command, state = self._descend(blocked, math.nan, [step.detail])
        grid.goal[:] = False  # the frontier is no target: a restart rebuilds no goal
        if command is None and state.state == "flat" and self.search.aim is not None:
            # the field gives no direction here: head for the frontier's nearest cell
            command = self._toward_cell(blocked, self.search.aim)
            if command is not None:
                return command, msgspec.structs.replace(
                    state, state="searching", detail=f"{step.detail}; flat field: straight "
                    "for the frontier")
        if command is None and state.state in ("boxed_in", "flat", "unreachable"):
            self.search.give_up_frontier(step.goal)
            return None, msgspec.structs.replace(state, state="searching",
                                                 detail=f"searching: {state.detail}")
        return command, msgspec.structs.replace(state, state="searching")

    def _toward_cell(self, blocked: np.ndarray, cell: tuple[int, int]) -> MoveCommand | None:
        """The first move of the collision-free sequence that ends nearest to ``cell`` and
        nearer than the robot is now (a fallback where the field is flat), or None."""
        grid = self.grid
        ii, jj = np.indices(grid.shape)
        value = -np.hypot(ii + 0.5 - (cell[0] + 0.5), jj + 0.5 - (cell[1] + 0.5))
        ev = self._evaluator(blocked, value)
        best, _ = ev.best(grid.pose, self.forward_sequences)
        if best is None or best.score <= ev.score(grid.pose):
            return None
        return self._command(best.sequence[0])

    def _descend(self, blocked: np.ndarray, dist: float, notes: list[str], _cold: bool = False
                 ) -> tuple[MoveCommand | None, PlannerState]:
        """Solve the field toward ``grid.goal`` and choose the best move sequence."""
        cfg, grid = self.config, self.grid
        x, y, _ = grid.pose
        warm = grid.get("field_valid") > 0
        evaluator_blocked = blocked
        if cfg.trail_repulsion:
            trail = trail_mask(grid, cfg.trail_radius_m / grid.resolution,
                               cfg.trail_clearance_m / grid.resolution)
            blocked = blocked | trail
        try:
            result = self._solve(blocked)
        except SolverError as exc:
            return None, self._state("unreachable", str(exc))
        stats = dict(iterations=result.iterations, residual=result.residual,
                     solve_ms=result.solve_ms)
        value = self._value()
        # collisions against obstacles only: the trail repels through the field, it is no wall
        ev = self._evaluator(evaluator_blocked, value)
        best, n_free = ev.best(grid.pose, self.sequences)
        if cfg.prefer_forward and best is not None and "backward" in best.sequence:
            # the sonar, the bumper and the camera's home all face forward: a step back is
            # blind, so it is taken only when no forward-facing sequence improves the field
            ahead, _ = ev.best(grid.pose, self.forward_sequences)
            if ahead is not None and ahead.score > ev.score(grid.pose):
                best = ahead
        if best is None:
            # the outline touches the map at every move (a contact stamp in front after the
            # steps back, the rear in a box): the grown map, where the robot is a point, may
            # still show a way out; a few moves along it, the bumper reflex guarding the front
            # (no step back first: the rear is blind, and a body stalled there would still
            # be dead-reckoned a step)
            point, _ = self._evaluator(evaluator_blocked, value, outline=False).best(
                grid.pose, [q for q in self.sequences if q[0] != "backward"])
            if point is not None and self._escapes < cfg.boxed_in_escapes \
                    and point.sequence[0] != INVERSE.get(self._last_escape):
                self._escapes += 1
                self._last_escape = point.sequence[0]
                notes.append(f"boxed in by the body's outline: escape move {self._escapes} of "
                             f"{cfg.boxed_in_escapes} in the grown map")
                return self._command(point.sequence[0]), self._state(
                    "planning", "; ".join(n for n in notes if n),
                    best_sequence=list(point.sequence), **stats)
            return None, self._state(
                "boxed_in", "boxed in: every candidate move sequence collides with an obstacle",
                **stats)
        here = ev.score(grid.pose)
        here_free = ev.point_free(x, y)
        seq = list(best.sequence)
        if cfg.mode == "optimized" and best.score <= (-math.inf if self._log_used else 0.0):
            toward = "the map-edge point toward the target" if self.goal_clamped else "the target"
            detail = f"robot enclosed: no free cell around it connects to {toward}"
            return None, self._state("unreachable", detail, best_sequence=seq, **stats)
        stuck = here_free and (self._flat_at_robot(value, result.residual) or best.score <= here)
        if stuck and self.goal_clamped and self._at_map_edge():
            # not boxed in: the target is off the map and the robot already stands at its edge
            detail = (f"target {dist:.2f} m away lies beyond the map edge and the robot is at "
                      "the edge: no move gets closer inside the map")
            if self.recentre_cells == 0:
                detail += " (map re-centring is off: recentre_margin_m = 0)"
            return None, self._state("planning", detail, best_sequence=seq, **stats)
        if here_free and self._flat_at_robot(value, result.residual):
            if cfg.mode == "optimized" and warm and not _cold:
                # a warm solve toward a goal far from the last one (a new frontier) may not
                # have carried the field here yet: solve once from scratch before trusting it
                with self.guard():
                    grid.put("field_valid", 0.0)
                return self._descend(evaluator_blocked, dist, notes, _cold=True)
            return None, self._state(
                "flat", "flat field: around the robot the potential differs by less than the "
                "solver's error, so no direction can be trusted", best_sequence=seq, **stats)
        if here_free and best.score <= here:
            g = self.geometry
            if self._escapes < cfg.boxed_in_escapes and seq[0] != INVERSE.get(self._last_escape):
                # the field leads on but the body cannot follow from here (footprint, a blind
                # step): one move that changes the pose, then the field is asked again
                self._escapes += 1
                self._last_escape = seq[0]
                notes.append(f"boxed in: escape move {self._escapes} of {cfg.boxed_in_escapes}")
                return self._command(seq[0]), self._state(
                    "planning", "; ".join(n for n in notes if n), best_sequence=seq, **stats)
            return None, self._state(
                "boxed_in", f"boxed in: the field leads on, but none of the {n_free} "
                f"collision-free move sequences ({g.step_m * 100:.0f} cm steps, "
                f"{math.degrees(g.turn_rad):.0f}° turns) improves the potential here",
                best_sequence=seq, **stats)
        self._escapes, self._last_escape = 0, ""
        return self._command(seq[0]), self._state("planning", "; ".join(n for n in notes if n),
                                                  best_sequence=seq, **stats)

    def _evaluator(self, blocked: np.ndarray, value: np.ndarray, outline: bool = True
                   ) -> MoveEvaluator:
        """Move checks on ``blocked`` plus the bumper's sweep against the ball (footprint;
        ``outline`` False: the reference point in the grown map only)."""
        grid = self.grid
        ball = None
        if grid.get("target_valid") > 0 and self.ball_target:
            ball = (grid.get("target_x"), grid.get("target_y"),
                    self.config.ball_radius_m + self.config.ball_margin_m)
        # the map's border ring keeps the reference point in; the body may reach past it
        front = grid.occupancy >= self.config.occupancy_threshold
        return MoveEvaluator(blocked, grid.to_cell, value, grid.resolution, self.geometry,
                             front=front, ball=ball,
                             footprint_margin_m=self.config.footprint_margin_m,
                             outline=self.config.body_footprint and outline,
                             observed=self.search.observed if self.config.no_blind_steps else None,
                             looked=self._looks if self.config.no_blind_steps else (),
                             failed=self._failed_moves)

    def _ball_ahead_within_step(self, tx: float, ty: float) -> bool:
        """The target lies ahead within the body's width and one more step would bring the
        bumper onto it: stop here (the run ends without touching the ball)."""
        g, cfg = self.geometry, self.config
        x, y, th = self.grid.pose
        fwd = (tx - x) * math.cos(th) + (ty - y) * math.sin(th)
        side = -(tx - x) * math.sin(th) + (ty - y) * math.cos(th)
        reach = g.bumper_offset_m + g.step_m + cfg.ball_radius_m + cfg.ball_margin_m
        return 0.0 < fwd <= reach and abs(side) <= 0.5 * g.body_width_m + cfg.ball_radius_m

    def _at_map_edge(self) -> bool:
        """The robot is within one step (plus a cell) of the blocked border ring."""
        g = self.grid
        edge = int(math.ceil(self.geometry.step_m / g.resolution)) + 2
        return not g.inside_margin(g.pose[0], g.pose[1], edge)

    def _flat_at_robot(self, value: np.ndarray, residual: float) -> bool:
        """The field's differences around the robot are no larger than its error."""
        grid = self.grid
        cell = grid.cell_of(grid.pose[0], grid.pose[1])
        if cell is None:
            return True
        i, j = cell
        H, W = grid.shape
        here = float(value[i, j])
        nb = [float(value[a, b]) for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))
              if 0 <= a < H and 0 <= b < W]
        spread = max(abs(v - here) for v in nb)
        if self.config.mode == "thesis":
            return spread < 1.0  # one unit of the short-integer field
        noise = max(self.config.flat_tolerance, 10.0 * residual)
        if self._log_used:  # log values: a relative difference is a difference of logs
            return here == -math.inf or spread <= math.log1p(noise)
        if here <= 0.0:
            return True  # reachable (the target is) yet no value: underflow or not solved
        return spread <= noise * here

    def _solve(self, blocked: np.ndarray):
        cfg, grid = self.config, self.grid
        warm = grid.get("field_valid") > 0
        work = grid.potential.copy()
        if cfg.mode == "thesis":
            n = cfg.thesis_update_iterations if warm else cfg.thesis_first_iterations
            r = solve_thesis(work, blocked, grid.goal, iterations=n,
                             omega=cfg.thesis_omega, warm=warm)
        else:
            adapt = cfg.omega == "optimal"
            omega = None if adapt else float(cfg.omega)  # adapt afresh: the map changed
            kw = dict(omega=omega, tol=cfg.tolerance, max_iter=cfg.max_iterations, warm=warm,
                      adapt=adapt, focus=self._focus_cells() if warm and cfg.focus_solve
                      else None)
            self._log_used = self.log_field
            if self.log_field:
                r = self._solve_log(blocked, warm, kw)
                np.exp(self._lphi, out=work)
            else:
                r = solve(work, blocked, grid.goal, check_every=cfg.check_every, **kw)
        with self.guard():
            grid.potential[...] = work
            grid.put("field_valid", 1.0)
        return r

    def _solve_log(self, blocked: np.ndarray, warm: bool, kw: dict):
        """solve_log on the planner's own log field, warm from the last solve; from the
        grid's potential when there is none or the map moved since (re-centred, restart)."""
        grid = self.grid
        if self._lphi is None or self._lphi_origin != grid.origin:
            with np.errstate(divide="ignore"):
                self._lphi = np.log(np.maximum(grid.potential, 0.0))
            self._lphi_origin = grid.origin
        return solve_log(self._lphi, blocked, grid.goal, **kw)

    def _value(self) -> np.ndarray:
        """What the move choice ranks: higher is better (the log field, the linear field,
        or the thesis's field negated)."""
        if self.config.mode != "optimized":
            return -self.grid.potential
        return self._lphi if self._log_used else self.grid.potential

    def _focus_cells(self) -> np.ndarray | None:
        """The cells the move choice reads: every end cell of a candidate sequence (at most
        ``sequence_depth`` steps from the robot), the robot's cell and its neighbours (the
        flat test), as a disc with a two-cell margin."""
        grid = self.grid
        cell = grid.cell_of(grid.pose[0], grid.pose[1])
        if cell is None:
            return None
        r = self.config.sequence_depth * self.geometry.step_m / grid.resolution + 2.0
        k = int(math.ceil(r))
        di, dj = np.mgrid[-k : k + 1, -k : k + 1]
        inside = di * di + dj * dj <= r * r
        return np.stack([di[inside] + cell[0], dj[inside] + cell[1]], axis=1)

    def _command(self, move: str) -> MoveCommand:
        cmd = MoveCommand(stamp=self.clock(), seq=self._seq, move=move, source="planner")
        self._seq += 1
        self._last_move = move
        with self.guard():
            self.grid.put("issued_planner_seq", float(self._seq))
        return cmd

    # --- viewers -------------------------------------------------------------------------------

    def snapshot_map(self, max_side: int = 125) -> PlannerMap:
        """Downsampled uint8 copy: potential on a log scale (16 decades), occupancy max-pooled."""
        grid = self.grid
        H, W = grid.shape
        f = max(1, math.ceil(max(H, W) / max_side))
        h, w = math.ceil(H / f), math.ceil(W / f)
        phi = grid.potential
        if self.config.mode == "optimized":
            with np.errstate(divide="ignore"):
                pot = np.clip(1.0 + np.log10(np.maximum(phi, 1e-300)) / 16.0, 0.0, 1.0)
        else:
            pot = np.clip((32767.0 - phi) / 65535.0, 0.0, 1.0)
        occ = np.where(grid.blocked(), 255, grid.occupancy).astype(np.uint8)
        pot_p = np.zeros((h * f, w * f))
        occ_p = np.zeros((h * f, w * f), np.uint8)
        pot_p[:H, :W] = pot
        occ_p[:H, :W] = occ
        pot_s = (pot_p.reshape(h, f, w, f).mean(axis=(1, 3)) * 255).astype(np.uint8)
        occ_s = occ_p.reshape(h, f, w, f).max(axis=(1, 3))
        x, y, th = grid.pose
        return PlannerMap(
            stamp=self.clock(), width=w, height=h, resolution=grid.resolution * f,
            origin_x=grid.origin[0], origin_y=grid.origin[1],
            potential=pot_s.tobytes(), occupancy=occ_s.tobytes(),
            robot_x=x, robot_y=y, robot_theta=th,
        )


__all__ = ["Planner", "PlannerInputError", "GridError", "growth_m"]
