"""Configuration of the planner agent (the [planner] table of pneurob.toml).

Interpretation of the thesis's obstacle growth (ch. 6, "Grid parameters"): the smallest
door is w = 2·s + d_robot + d_security = 2·2 cm + 30 cm + 15 cm ≈ 50 cm. Read as the
classic "grow every obstacle, then plan for a point robot" rule (appendix D, vertex-graph
and grid navigation), a door of width w stays passable for a point when each side is
grown by (d_robot + d_security)/2 = 22.5 cm: 50 cm − 2·22.5 cm leaves 5 cm ≈ 2 cells
(the 2·s term). The growth is therefore ``(RobotGeometry.diameter_m +
RobotGeometry.security_m) / 2`` unless ``growth_m`` overrides it.
"""

from __future__ import annotations

from typing import Literal

from pneurob.blackboard.config import (
    AtLeastOne,
    Count,
    Finite,
    NonNegative,
    Positive,
    Table,
    between,
    int_between,
)

GridSide = int_between(8, 20000)  # the shared-memory header accepts up to 20000 cells a side
SorFactor = between(0.0, 2.0, open_low=True, open_high=True)  # over-relaxation converges in (0, 2)


class PlannerConfig(Table):
    """Every field has a default; cite the thesis section a constant comes from."""

    enabled: bool = True

    # --- grid (thesis ch. 6 "Grid parameters": 250 x 250 cells of 2 cm = 5 m x 5 m) ---------
    rows: GridSide = 250
    cols: GridSide = 250
    resolution_m: Positive = 0.02
    # Odometry frame: the robot's start pose (0, 0, 0) sits at this fraction of the grid
    # (0.5, 0.5 = centre). Our choice; the thesis map was robot-relative (ch. 6, "Position
    # estimation"), which needs a resampling at every 16° turn (docs/planner.md).
    start_fraction_x: between(0.0, 1.0) = 0.5
    start_fraction_y: between(0.0, 1.0) = 0.5
    # Re-centring (our addition): the 5 m map reaches only 2.5 m ahead of the start, less
    # than the 3.4 m to the ball in the thesis room (Fig. 57). When the robot comes this close
    # to the map edge the map is shifted by whole cells to put it back at the centre (exact,
    # no resampling; newly exposed cells start unknown). 0 turns re-centring off (fixed maps);
    # the margin is capped at a quarter of the map's shorter side.
    recentre_margin_m: NonNegative = 1.0
    # ... by as much as leaves the robot this far beyond the margin (at most back to the
    # centre): the map is as large as a 5 m room, and a shift to the centre dropped the
    # room's other side, doorway and all (narrow-door: the passage below the block left the
    # map when the robot went up along the wall, and the field had no way round). Ours.
    recentre_slack_m: NonNegative = 0.5

    # --- solver (docs/planner.md; thesis ch. 6 "The Gauss-Seidel method") ---------------------
    mode: Literal["optimized", "thesis"] = "optimized"
    # SOR factor in (0, 2); "optimal": 2/(1+sqrt(1-mu^2)) of the grid
    omega: Literal["optimal"] | SorFactor = "optimal"
    tolerance: Positive = 1e-6  # stop when no free cell changes by more than tol * its value
    max_iterations: AtLeastOne = 20000  # safety cap of the optimized solver
    check_every: AtLeastOne = 4  # sweeps between convergence tests
    # size guard (ours): a map with more cells is refused in one line naming this limit and
    # the estimated memory (solver.PEAK_BYTES_PER_CELL, docs/planner.md) instead of running
    # the machine out of memory; 2^23 cells is about 0.9 GB
    max_cells: AtLeastOne = 1 << 23
    # Thesis-faithful mode: omega 1.3 "found by trial and error", short integers, obstacles
    # +32767, target -32768, free cells initialised to 25000, fixed iteration counts. The
    # thesis does not print its counts; these are ours.
    thesis_omega: SorFactor = 1.3
    thesis_first_iterations: AtLeastOne = 1000
    thesis_update_iterations: AtLeastOne = 200

    # --- obstacles (thesis ch. 6 "Interpretation", "Grid parameters") ----------------------
    growth_m: Finite = -1.0  # < 0: (diameter_m + security_m) / 2 = 22.5 cm, see above
    core_sigmas: Positive = 1.0  # the Gaussian blob is "solid" inside this many sigmas
    occupancy_threshold: int_between(1, 255) = 128  # belief (0..255) at which a cell counts as an obstacle
    max_sigma_distance_m: Positive = 0.5  # a vaguer obstacle estimate is not stamped
    max_sigma_angle_rad: Positive = 0.35  # about 20°: wider arcs would wall the robot in
    # belief factor per move; 1.0 keeps obstacles for the run
    obstacle_decay: between(0.0, 1.0, open_low=True) = 1.0
    target_is_obstacle_m: NonNegative = 0.25  # an obstacle this close to the target is the ball
    # Sonar obstacles farther than this from the reference point are not stamped: from
    # beyond about 1.2 m of the sonar board the pair reads a 50 cm doorway as closed (thesis
    # Figs. 17-20: both jambs in the cone), which would wall off the door for good. The robot
    # re-measures when closer (1.3 m = 1.0 m from the board, four steps before the bumper);
    # farther echoes still count as free space in front of them (search). Ours.
    obstacle_stamp_range_m: Positive = 1.3
    # --- target -----------------------------------------------------------------------------
    target_radius_m: Positive = 0.04  # goal cells stamped around the fused target position
    # Reached when one more 23 cm step would put the bumper (0.36 m ahead, ch. 2) on the
    # ball (radius 0.12 m, ch. 1): 0.36 + 0.12 + 0.23 = 0.71 m from the reference point.
    goal_reached_m: Positive = 0.72
    # Once reached, the robot stands: a later estimate of the same ball (the fusion's noise
    # moves it a few cm, and "ahead within one step" depends on its bearing) keeps it reached
    # until the target has moved more than this from where it was reached (a moved ball,
    # continuous mode, thesis ch. 8) or the robot itself moved. Ours: without it a blackboard
    # run walked on into the ball after reaching it (fault campaign, docs/reliability.md).
    reached_hold_m: Positive = 0.25
    clamp_target_to_map: bool = True  # a target beyond the map pulls toward the map edge
    # ... after the map window has moved toward it as far as the robot stays out of the
    # re-centring margin (Planner.shift_toward_target; ours)
    shift_toward_target: bool = True

    # --- the robot as an obstacle (thesis ch. 6 "Potential Field Navigation") --------------
    trail_repulsion: bool = True
    trail_radius_m: NonNegative = 0.03  # disk marked repulsive at every past pose
    trail_clearance_m: NonNegative = 0.06  # no trail mark this close to an obstacle: keeps doors open

    # --- move choice (thesis ch. 3: execute only the first move of the best sequence) ------
    sequence_depth: int_between(1, 6) = 3  # all move sequences up to this length ...
    max_turns: int_between(0, 22) = 11  # ... plus "k turns then a step", k up to 11·16° = 176°
    # warm re-solves converge the disc the candidate sequences reach (sequence_depth steps
    # around the robot) instead of every cell: solve(focus=...), docs/planner.md (ours)
    focus_solve: bool = True
    # Steps back are blind (sonar ±7° and bumper face forward, ch. 2 and 4): prefer the best
    # sequence without one whenever it improves the potential too (ours).
    prefer_forward: bool = True
    # A target the camera sees now: head for the nearest pose (a few moves on) whose straight
    # line to it is free in the grown map, and walk the line (Planner._sight_line; measured
    # in docs/scenarios.md: doorway-turn gains, generated rooms do not). The straight line is the shortest
    # way the known map allows; the harmonic field leaks through space the sonar has not
    # mapped, and beside a doorway whose jambs are mapped and whose wall is not it led round
    # the jamb along the unmapped wall instead of through the door (doorway-turn, live; ours;
    # optimized mode only: thesis mode stays the thesis's planner)
    sight_line: bool = True
    # ... also this many completed moves after the last sighting: the camera loses the ball
    # for about one estimate after a body turn (its tracking lags the turn), and the field,
    # asked then, undid the turn the line had asked for (ours)
    sight_line_unseen_moves: Count = 1
    # ... and only from poses whose line to the target lies in the fan of lines it was seen
    # along, this much wider at the pose: the grown map is also clear through a wall the
    # sonar has not mapped, beside the doorway the camera looks through (ours)
    sight_line_fan_slack_m: NonNegative = 0.15
    # Boxed in (the field leads on, but no collision-free sequence improves it: the body's
    # outline or a blind step, not the field, which has no local minima): up to this many
    # moves in a row along the best free sequence anyway, never undoing the last (ours)
    boxed_in_escapes: Count = 3
    flat_tolerance: NonNegative = 1e-4  # improvement below this share of the value is noise

    # --- search target (thesis ch. 3, Fig. 8 "search target"; frontier exploration after
    # Yamauchi 1997 is ours, see agents/planner/search.py) -----------------------------------
    search_enabled: bool = True
    # Robot seconds one head scan takes: the camera's seven scan positions (camera
    # search_pan_deg, ±100°) at its search speed plus the dwell frames, about 720° at 53°/s
    # plus 7 dwells ≈ 14 s on the emulated EVI-D31 (ours). The planner waits this long at a
    # scan pose before it moves (8 s cut the sweep short).
    search_head_scan_s: Positive = 15.0
    # Body turn after the first head scan without a lock: 11 × 16° = 176° brings the half the
    # ±100° pan range (appendix C) could not reach into view (ch. 2: 16° per turn).
    search_turn_moves: Count = 11
    # What one head scan counts as searched: the pan limit plus half the 48.8° field of view
    # (appendix C) either side of the heading, up to this range (the camera's distance
    # reading is usable to about 4 m, ch. 4). Walls the sonar has not mapped do not cut the
    # camera's view in the map, so beyond search_sure_range_m (where the sonar ahead would
    # have mapped a wall: obstacle_stamp_range_m) a ray only counts through cells the sonar's
    # beam (± search_sonar_half_angle_deg, about the pair's ±7° cone plus its 16 cm
    # baseline; 16° turns tile it) observed free: up to the echo, or
    # search_no_echo_free_m without one (a wall at a glancing angle returns none, ch. 4). Ours.
    search_view_half_angle_deg: between(0.0, 180.0) = 124.0
    search_view_range_m: Positive = 4.0
    search_sure_range_m: NonNegative = 1.0
    # ... but only within this angle of the heading, where the sonar looks: to the sides a
    # ray needs observed cells beyond the bumper (the camera's ±124° counted the room
    # behind an unmapped wall 1 m to the side as searched: 5 m room 10, ball never looked for)
    search_sure_half_angle_deg: between(0.0, 180.0) = 15.0
    search_sonar_half_angle_deg: between(0.0, 90.0) = 8.0
    search_no_echo_free_m: NonNegative = 1.0
    search_scan_every_moves: AtLeastOne = 4  # exploring: a head scan after this many moves
    search_frontier_min_cells: Count = 12  # smaller unsearched slivers are no frontier
    # Which frontier: the one whose utility, information gain less cost (González-Baños and
    # Latombe 2002 on Yamauchi's frontiers; the weights are ours), is highest, in moves: the
    # reachable unsearched area within search_gain_radius_m of the frontier cell (about the
    # camera's sure view, 1.5 m), search_gain_moves_per_m2 moves per m², less the steps of
    # the walk there and the turns to face it. The field is pulled to the part of the
    # frontier within search_goal_radius_m of that cell.
    search_gain_radius_m: Positive = 1.5
    search_gain_moves_per_m2: NonNegative = 3.0
    search_goal_radius_m: Positive = 0.5
    # after a head scan the frontier headed for is kept unless another is worth this many
    # moves more (ours)
    search_keep_aim_moves: NonNegative = 4.0
    # moves of searching before the state is not_found: enough to walk through a 10 m
    # room's rooms (the benchmark gives a 10 m run 400 moves), ours
    search_max_moves: Count = 300

    # --- target memory (thesis ch. 4 "Mathematical sensors"; ch. 8: the ball "could be put
    # out of view for a considerable part of the operation time") ------------------------
    # A target out of view stays at its last fused position (fusion's target prediction
    # carries it through the moves with a σ growing per unseen move); after this many
    # completed moves without a sighting it is forgotten and the search starts again (ours).
    target_memory_moves: Count = 24
    # ... but reached on memory alone only this many moves after the last sighting; later,
    # the robot searches from there (a head scan), and a sighting decides (ours)
    reach_unseen_moves: Count = 3
    # Standing at a target reached, the robot searches again after this many more looks
    # (estimates) in a row without a sighting: the ball was moved out of view (continuous
    # mode, thesis ch. 8; ours)
    reached_unseen_looks: Count = 1

    # --- footprint (thesis ch. 2: bumper 36 cm ahead of the reference, body 34 cm wide) ----
    # A bumper contact is stamped as an obstacle this far beyond the bumper, so the step
    # that hit it is blocked in the grown map (thesis ch. 3: the reflex, then re-plan).
    contact_depth_m: Positive = 0.06
    # ... across the bumper's width, unless the map holds an obstacle within this of the
    # strip the step's front swept (mapped walls lie a few cm off the real ones: contacts were
    # found within 6 cm of the mapped wall, docs/scenarios.md): then only there, this wide
    # either side. Across the 34 cm and grown by 22.5 cm, one contact at a door's jamb
    # closed a 0.8 m door for good (ours). A second contact near the first is stamped whole.
    contact_attribution_m: NonNegative = 0.06
    contact_attributed_half_m: Positive = 0.04
    # The run stops short of the ball: a forward step whose bumper would come within the
    # ball radius (0.12 m, ch. 1) plus this margin of the target is not taken; the target
    # counts as reached when it lies ahead within the body's width.
    # margin: three times the 2 cm slip σ of a step (ch. 4) plus a few cm of the fused
    # distance's error near the ball (ours; 4 cm let a run touch the ball now and then)
    ball_radius_m: Positive = 0.12
    ball_margin_m: NonNegative = 0.10
    # Every move is also checked with the body's outline (RobotGeometry body_front_m,
    # body_rear_m, body_width_m) against the mapped, ungrown obstacles, grown by this margin:
    # the corners are 40 cm from the reference point, beyond the 22.5 cm growth, so a turn
    # next to a box would swing a corner into it (moves.py; ours, one cell of 2 cm)
    footprint_margin_m: NonNegative = 0.02
    body_footprint: bool = True  # False: a point robot in the grown map (field studies, tests)
    # No blind step: the next forward step is taken only into space the sonar's beam has
    # seen free (the strip the bumper sweeps, along the axis). The pair accepts echoes from
    # 40 cm of its board on (sonar min_range_m), so after a turn toward a wall that close
    # nothing is mapped and only the bumper would find it (thesis ch. 3); the robot turns
    # on or steps back instead (ours).
    no_blind_steps: bool = True
    # The pair reads an obstacle closer than its 40 cm blanking (sonar min_range_m) as about
    # 40 cm away: an echo within this distance of the reference point (0.30 m board offset
    # + 0.40 m + 5 cm) may come from anything nearer (measured on the simulated pair, ours):
    # it frees no space and is stamped between the bumper and the reading
    sonar_near_m: Positive = 0.75
    # Such a stamp (a blob of about 30 cm between the bumper and the reading) is taken back
    # once the robot's reference point is this far from where it was measured: it keeps
    # the robot from stepping into what it cannot see from there, but left on the map it
    # closed doorways the robot had looked at from too close (a jamb in the cone) for the
    # rest of the run. Coming back, the sonar measures the place again from farther. 0
    # keeps them (ours).
    near_stamp_forget_m: NonNegative = 0.5
    # Free-space evidence: a fresh echo beyond the blanking edge clears the stamps inside
    # the beam's core, this far either side of the axis (plus half the pair's baseline),
    # from sonar_near_m up to the echo less 2σ. Narrower than the pair's ±7° cone (ch. 4),
    # so what the core holds would have returned the first echo itself. 0: no clearing (ours).
    sonar_clear_half_angle_deg: between(0.0, 20.0) = 3.0

    def __post_init__(self) -> None:
        """The grid against the size guard, one line naming the key (config loading)."""
        from .solver import SolverError, check_size

        if self.max_cells < 9:
            raise ValueError(f"max_cells: must be >= 9, got {self.max_cells}")
        if self.rows < 3 or self.cols < 3:
            raise ValueError(f"rows: the grid must be at least 3 x 3, got {self.rows} x "
                             f"{self.cols}")
        try:
            check_size(self.rows, self.cols, self.max_cells, "planner.max_cells")
        except SolverError as exc:
            raise ValueError(f"max_cells: {exc}") from None
