"""Searching for a target nobody has seen yet (thesis ch. 3, Fig. 8 "search target").

The thesis's search aims the camera at a few positions and asks the tracker whether the ball
is there. The camera agent does that head scan on its own whenever it has no lock; what the
robot's body adds, here, is where to stand while the head scans:

1. ``head_scan``: stand still for one head scan (``search_head_scan_s`` robot seconds);
2. ``turn``: turn the body about 180° (the half the pan range cannot reach), scan again;
   once per run: a search after a lost target starts on a map searched around already,
   and the frontiers know which way is unsearched (the turn cost 11 moves each time);
3. ``explore``: frontier-based exploration (Yamauchi 1997) on the planner's own map. Every
   head scan marks what the camera could see from that pose as *searched*: a sector of
   heading ± pan limit ± half the field of view, up to a range, cut at mapped obstacles.
   A wall the sonar has not mapped yet does not cut that view, so beyond a short sure range
   (where the sonar would have mapped a wall in front of the robot) a ray only goes on
   through cells the sonar has *observed* free: its beam (± ``search_sonar_half_angle_deg``)
   up to the echo it returned (``observe``). The far side of an unmapped wall is
   therefore never counted as searched, and the robot goes there.
   A frontier is an unsearched free cell next to a searched one, reachable from the robot;
   the nearest cluster becomes the goal of the harmonic field (so detours come from the
   field, as for the ball), and every few moves the robot stops for another head scan;
4. ``not_found``: no frontier is left, or the move budget is spent.

The class reads no clock: the caller passes the robot time of each decision, so the
lock-step benchmark and the planner process drive it the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from pneurob.blackboard.robot import RobotGeometry

from .config import PlannerConfig
from .grid import Grid, _shift_in_place
from .paths import walk_distance

PHASES = ("idle", "head_scan", "turn", "explore", "not_found")


@dataclass(frozen=True)
class SearchStep:
    """One search decision: ``wait`` (stand still, the head scans), ``move`` (a turn),
    ``goal`` (plan toward ``goal`` cells with the field) or ``not_found``."""

    action: str
    detail: str
    move: str | None = None
    goal: np.ndarray | None = None


def view_sector(grid: Grid, obstacle: np.ndarray, half_angle: float, range_m: float,
                rays: int = 181, observed: np.ndarray | None = None,
                sure_m: float = math.inf, sure_half_angle: float = math.pi,
                side_sure_m: float = 0.0) -> np.ndarray:
    """Cells the camera can see from the grid's pose: rays over heading ± half_angle up to
    range_m, each stopped at the first obstacle cell (the obstacle itself is seen) and,
    with ``observed``, at the first cell not observed free beyond ``sure_m`` (rays within
    ``sure_half_angle`` of the heading, where the sonar looks) or ``side_sure_m`` (the
    others: nothing has looked there for a wall)."""
    seen = np.zeros(grid.shape, dtype=bool)
    x, y, th = grid.pose
    r0, c0 = grid.to_cell(x, y)
    H, W = grid.shape
    n = max(2, int(math.ceil(range_m / grid.resolution)))
    t = np.arange(n + 1, dtype=float)
    for a in np.linspace(th - half_angle, th + half_angle, rays):
        sure = sure_m if abs(a - th) <= sure_half_angle else min(sure_m, side_sure_m)
        rr = (r0 + t * math.sin(a)).astype(int)
        cc = (c0 + t * math.cos(a)).astype(int)
        inside = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        if not inside.all():
            stop = int(np.argmin(inside))
            rr, cc = rr[:stop], cc[:stop]
        hits = obstacle[rr, cc]
        if hits.any():
            k = int(np.argmax(hits)) + 1
            rr, cc = rr[:k], cc[:k]
        if observed is not None:
            unknown = ~observed[rr, cc] & (t[: len(rr)] * grid.resolution > sure)
            if unknown.any():
                k = int(np.argmax(unknown))
                rr, cc = rr[:k], cc[:k]
        seen[rr, cc] = True
    return seen


def beam_sector(grid: Grid, half_angle: float, range_m: float, start_m: float = 0.0,
                half_base_m: float = 0.0) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """The cells a beam from the grid's pose along its heading covers: from ``start_m``
    ahead (the sonar board) to ``range_m``, ``half_base_m`` either side at the board (half
    the pair's baseline) widening by ``half_angle``; a window of the grid and a mask in it."""
    x, y, th = grid.pose
    res = grid.resolution
    H, W = grid.shape
    r, c = grid.to_cell(x, y)
    k = int(math.ceil(range_m / res)) + 1
    r0, r1 = max(0, int(r) - k), min(H, int(r) + k + 1)
    c0, c1 = max(0, int(c) - k), min(W, int(c) + k + 1)
    if r0 >= r1 or c0 >= c1 or range_m <= start_m:
        return None
    ii, jj = np.mgrid[r0:r1, c0:c1]
    dy, dx = (ii + 0.5 - r) * res, (jj + 0.5 - c) * res
    along = dx * math.cos(th) + dy * math.sin(th)
    side = np.abs(-dx * math.sin(th) + dy * math.cos(th))
    mask = ((along >= start_m) & (np.hypot(dx, dy) <= range_m)
            & (side <= half_base_m + (along - start_m) * math.tan(half_angle)))
    return (slice(r0, r1), slice(c0, c1)), mask


class TargetSearch:
    """The search state machine; ``decide`` once per planning step without a target."""

    def __init__(self, config: PlannerConfig, shape: tuple[int, int],
                 geometry: RobotGeometry | None = None) -> None:
        self.config = config
        self.geometry = geometry or RobotGeometry()
        H, W = self.shape = shape
        # what was searched and observed is kept beyond the map's window too (one window
        # on every side, odometry-fixed): re-centring a 5 m map in a 10 m room dropped it,
        # and the robot searched the same rooms again. ``searched`` and ``observed`` are
        # the window's views into these.
        self._searched = np.zeros((3 * H, 3 * W), dtype=bool)
        self._observed = np.zeros((3 * H, 3 * W), dtype=bool)  # free as the sonar's beam saw it
        self._offset = (H, W)
        self.phase = "idle"
        self.scan_started = 0.0
        self.turns_left = 0
        self.turned = False
        self.moves = 0
        self.moves_since_scan = 0
        self.scans = 0
        self.aim: tuple[int, int] | None = None  # the frontier cell being headed for
        self.rechoose = True  # rank the frontiers again (after a head scan)

    def reset(self) -> None:
        """A target was seen: the next search starts afresh (what was searched stays, and
        the body turn is not made again)."""
        self.phase = "idle"
        self.moves_since_scan = 0
        self.moves = 0

    def forget_searched(self) -> None:
        """The target moved out of view (continuous mode): where the search looked before
        says nothing of where it is now, and the body turn may be made again. What the
        sonar observed free stays (the room did not move)."""
        self._searched[...] = False
        self.turned = False
        self.aim = None
        self.reset()

    def _window(self, big: np.ndarray) -> np.ndarray:
        i, j = self._offset
        H, W = self.shape
        return big[i:i + H, j:j + W]

    @property
    def searched(self) -> np.ndarray:
        return self._window(self._searched)

    @searched.setter
    def searched(self, value: np.ndarray) -> None:  # ``searched |= ...`` writes the view
        self._window(self._searched)[...] = value

    @property
    def observed(self) -> np.ndarray:
        return self._window(self._observed)

    @observed.setter
    def observed(self, value: np.ndarray) -> None:
        self._window(self._observed)[...] = value

    def shift(self, di: int, dj: int) -> None:
        """Follow the map's re-centring (Grid.shift): the window moves over the kept
        memory; only what lies beyond it is unsearched (and the memory itself moves when
        the window would leave it, forgetting its far side)."""
        H, W = self.shape
        i, j = self._offset[0] + di, self._offset[1] + dj
        if not (0 <= i <= 2 * H and 0 <= j <= 2 * W):
            for big in (self._searched, self._observed):
                _shift_in_place(big, i - H, j - W, False)
            i, j = H, W
        self._offset = (i, j)
        if self.aim is not None:
            self.aim = (self.aim[0] - di, self.aim[1] - dj)

    def observe(self, grid: Grid, free_m: float, board_m: float = 0.0, half_base_m: float = 0.0
                ) -> None:
        """One sonar measurement from the grid's pose: its beam, from the board ``board_m``
        ahead of the reference point, was free up to ``free_m`` (short of the echo)."""
        if free_m <= board_m:
            return
        sector = beam_sector(grid, math.radians(self.config.search_sonar_half_angle_deg), free_m,
                             board_m, half_base_m)
        if sector is not None:
            (rows, cols), mask = sector
            self.observed[rows, cols] |= mask

    def on_move(self) -> None:
        """A move of ours was completed while searching."""
        if self.phase in ("turn", "explore"):
            self.moves += 1
            self.moves_since_scan += 1

    def decide(self, grid: Grid, blocked: np.ndarray, now: float) -> SearchStep:
        cfg = self.config
        if self.phase == "not_found":
            return SearchStep("not_found", self._summary("searched the room"))
        if self.moves >= cfg.search_max_moves:
            self.phase = "not_found"
            return SearchStep("not_found", self._summary(
                f"search budget of {cfg.search_max_moves} moves spent"))
        if self.phase == "idle":
            self._begin_scan(now)
        if self.phase == "head_scan":
            waited = now - self.scan_started
            if waited < cfg.search_head_scan_s:
                return SearchStep("wait", f"searching: head scan {waited:.1f} of "
                                  f"{cfg.search_head_scan_s:.1f} s")
            self._mark_scan(grid)
            self.rechoose = True  # what is frontier has changed: rank again
            if not self.turned and cfg.search_turn_moves > 0:
                self.phase, self.turns_left, self.turned = "turn", cfg.search_turn_moves, True
            else:
                self.phase = "explore"
        if self.phase == "turn":
            if self.turns_left > 0:
                self.turns_left -= 1
                return SearchStep("move", f"searching: body turn, {self.turns_left} turns left",
                                  move="left")
            self._begin_scan(now)
            return SearchStep("wait", "searching: head scan after the body turn")
        # explore
        if self.moves_since_scan >= cfg.search_scan_every_moves:
            self._begin_scan(now)
            return SearchStep("wait", "searching: head scan on the way")
        frontier = self.frontier(grid, blocked)
        if frontier is None:
            self.phase = "not_found"
            return SearchStep("not_found", self._summary("no reachable unsearched space left"))
        cells = int(frontier.sum())
        return SearchStep("goal", f"searching: exploring toward a frontier of {cells} cells",
                          goal=frontier)

    def give_up_frontier(self, goal: np.ndarray) -> None:
        """The field found no move toward this frontier: count it as searched."""
        self.searched |= goal
        self.aim = None

    def _begin_scan(self, now: float) -> None:
        self.phase = "head_scan"
        self.scan_started = now
        self.moves_since_scan = 0

    def _mark_scan(self, grid: Grid) -> None:
        cfg = self.config
        raw = (grid.occupancy >= cfg.occupancy_threshold) | grid.border
        self.searched |= view_sector(grid, raw,
                                     math.radians(cfg.search_view_half_angle_deg),
                                     cfg.search_view_range_m, observed=self.observed,
                                     sure_m=cfg.search_sure_range_m,
                                     sure_half_angle=math.radians(cfg.search_sure_half_angle_deg),
                                     side_sure_m=self.geometry.bumper_offset_m)
        self.scans += 1

    def _summary(self, why: str) -> str:
        return (f"target not found: {why} ({self.scans} head scans, {self.moves} moves, "
                f"{int(self.searched.sum())} cells searched)")

    def frontier(self, grid: Grid, blocked: np.ndarray) -> np.ndarray | None:
        """The frontier worth most (``_best_cell``) as a goal mask, or None."""
        free = ~blocked
        reach = reachable(free, grid)
        if reach is None:
            return None
        self._drop_pockets(reach, grid.resolution)
        grown_searched = cv2.dilate(self.searched.astype(np.uint8), np.ones((3, 3), np.uint8))
        frontier = reach & ~self.searched & grown_searched.astype(bool)
        if not frontier.any():
            # all searched inside the map: what lies beyond its edge and was not searched
            # (the kept memory says) is unknown; the cells inside the border ring next to
            # it lead there (the map re-centres on the way, 10 m rooms)
            frontier = reach & self._beyond_edge()
            if not frontier.any():
                return None
        n, labels, stats, _ = cv2.connectedComponentsWithStats(
            frontier.astype(np.uint8), connectivity=8)
        big = stats[:, cv2.CC_STAT_AREA] >= self.config.search_frontier_min_cells
        big[0] = False  # the background label
        kept = None  # the frontier cell nearest the one headed for, if its cluster is left
        if self.aim is not None:
            ai, aj = self.aim
            i0, j0 = max(0, ai - 8), max(0, aj - 8)
            near = np.argwhere(labels[i0: ai + 9, j0: aj + 9] > 0)
            if len(near):
                d = np.hypot(near[:, 0] + i0 - ai, near[:, 1] + j0 - aj)
                cell = (int(near[np.argmin(d), 0]) + i0, int(near[np.argmin(d), 1]) + j0)
                if big[labels[cell]]:
                    kept = cell
            if kept is None:
                self.aim = None
        if kept is not None and not self.rechoose:  # between head scans: no dithering
            return self._goal_around(labels == labels[kept], kept, grid.resolution)
        candidates = big[labels]
        if not candidates.any():
            return None
        ranked = self._utilities(grid, reach, candidates)
        if ranked is None:
            return None
        cells, utility = ranked
        best = int(np.argmax(utility))
        if not math.isfinite(utility[best]):
            return None
        choice = (int(cells[best, 0]), int(cells[best, 1]))
        if kept is not None:
            # after a scan the frontier headed for is kept unless another is clearly worth
            # more: re-ranked after every scan, the choice swung from one side to the other
            # and the moves went into turning on the spot (5 m rooms)
            at = np.nonzero((cells[:, 0] == kept[0]) & (cells[:, 1] == kept[1]))[0]
            if len(at) and utility[at[0]] >= utility[best] - self.config.search_keep_aim_moves:
                choice = kept
        self.rechoose = False
        self.aim = choice
        return self._goal_around(labels == labels[choice], choice, grid.resolution)

    def _utilities(self, grid: Grid, reach: np.ndarray, candidates: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray] | None:
        """The candidate cells (N, 2) and the utility of each, in moves (-inf: no walk
        leads there). What a frontier cell is worth: the unsearched area it opens (information gain:
        the reachable unsearched m² within ``search_gain_radius_m``, worth
        ``search_gain_moves_per_m2`` moves each) less what reaching it costs in moves (the
        walk over the reachable cells in steps, and the turns to face it). Nearest-first
        (Yamauchi 1997) spent the move budget on the slivers along the walls of the start's
        side while the doorway to the unsearched half of the room waited (5 m rooms,
        narrow-door); the gain is what makes the doorway worth the walk."""
        cfg = self.config
        res = grid.resolution
        step, turn = self.geometry.step_m, self.geometry.turn_rad
        unsearched = (reach & ~self.searched).astype(np.float32)
        k = max(1, int(round(cfg.search_gain_radius_m / res)))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1)).astype(np.float32)
        gain_m2 = cv2.filter2D(unsearched, -1, disc, borderType=cv2.BORDER_CONSTANT) * res * res
        # the walk on a map of half the resolution (a quarter of the cells to rank; a
        # coarse cell is free when any of its cells is: optimistic, like unknown space)
        H, W = reach.shape
        f = 2
        coarse = np.zeros(((H + f - 1) // f, (W + f - 1) // f), dtype=bool)
        for a in range(f):
            for b in range(f):
                part = reach[a::f, b::f]
                coarse[:part.shape[0], :part.shape[1]] |= part
        r, c = grid.to_cell(grid.pose[0], grid.pose[1])
        ri, ci = min(int(r), H - 1) // f, min(int(c), W - 1) // f
        if not coarse[ri, ci]:
            pts = np.argwhere(coarse)
            if len(pts) == 0:
                return None
            ri, ci = (int(v) for v in pts[np.argmin(np.hypot(pts[:, 0] - ri, pts[:, 1] - ci))])
        walk = walk_distance(coarse, (ri, ci))
        cells = np.argwhere(candidates)
        walk_m = walk[cells[:, 0] // f, cells[:, 1] // f] * f * res
        bearing = np.arctan2(cells[:, 0] + 0.5 - r, cells[:, 1] + 0.5 - c) - grid.pose[2]
        bearing = np.abs((bearing + math.pi) % (2 * math.pi) - math.pi)
        cost = walk_m / step + bearing / turn
        utility = cfg.search_gain_moves_per_m2 * gain_m2[cells[:, 0], cells[:, 1]] - cost
        utility[~np.isfinite(walk_m)] = -math.inf
        return cells, utility

    def _goal_around(self, cluster: np.ndarray, cell: tuple[int, int], resolution: float
                     ) -> np.ndarray:
        """The part of a frontier cluster within ``search_goal_radius_m`` of its chosen cell:
        a ring of frontier round the searched space is one cluster, and the field pulls to
        its nearest cell, which was the sliver the ranking had just passed over."""
        k = int(math.ceil(self.config.search_goal_radius_m / resolution))
        i, j = cell
        H, W = cluster.shape
        goal = np.zeros_like(cluster)
        rows, cols = slice(max(0, i - k), min(H, i + k + 1)), slice(max(0, j - k), min(W, j + k + 1))
        ii, jj = np.mgrid[rows, cols]
        goal[rows, cols] = cluster[rows, cols] & ((ii - i) ** 2 + (jj - j) ** 2 <= k * k)
        return goal if goal.any() else cluster

    def _drop_pockets(self, reach: np.ndarray, resolution: float) -> None:
        """Unsearched pockets of the reachable space smaller than the ball's disc count as
        searched: the ball's centre (0.35 m from any obstacle in the generated rooms, so in
        free space) cannot sit in one without its body standing on searched cells, where
        the camera would have seen it. Between the fans the sonar observed, such slivers
        were what the robot went from one to the next for (5 m rooms, max_moves)."""
        ball_cells = math.pi * (self.config.ball_radius_m / resolution) ** 2
        unsearched = (reach & ~self.searched).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(unsearched, connectivity=4)
        small = stats[:, cv2.CC_STAT_AREA] < ball_cells
        small[0] = False  # the background label
        if small.any():
            self.searched |= small[labels]

    def _beyond_edge(self) -> np.ndarray:
        """Cells just inside the map's border ring whose neighbour beyond the map (in the
        kept memory) was never searched."""
        H, W = self.shape
        i, j = self._offset
        big = self._searched
        edge = np.zeros((H, W), dtype=bool)
        if i > 0:
            edge[1, :] = ~big[i - 1, j:j + W]
        if i + H < big.shape[0]:
            edge[H - 2, :] = ~big[i + H, j:j + W]
        if j > 0:
            edge[:, 1] |= ~big[i:i + H, j - 1]
        if j + W < big.shape[1]:
            edge[:, W - 2] |= ~big[i:i + H, j + W]
        edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = False
        return edge


def reachable(free: np.ndarray, grid: Grid) -> np.ndarray | None:
    """Free cells connected to the robot (from the nearest free cell when it stands in a
    grown obstacle), None when there is none nearby."""
    cell = grid.cell_of(grid.pose[0], grid.pose[1])
    if cell is None:
        return None
    i, j = cell
    if not free[i, j]:
        k = 15
        window = free[max(0, i - k): i + k + 1, max(0, j - k): j + k + 1]
        pts = np.argwhere(window)
        if len(pts) == 0:
            return None
        d = np.hypot(pts[:, 0] + max(0, i - k) - i, pts[:, 1] + max(0, j - k) - j)
        p = pts[int(np.argmin(d))]
        i, j = int(p[0]) + max(0, i - k), int(p[1]) + max(0, j - k)
    _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    return labels == labels[i, j]
