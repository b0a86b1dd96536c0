"""Writing estimates into the grid: obstacles, the target, the robot's trail (thesis ch. 6).

An obstacle estimate is (d, σd, α, σα) relative to the robot's pose. Its belief is the
Gaussian of those σ in range and bearing, written into ``occupancy`` by maximum ("the
gauss-distribution on the map itself", ch. 6 "Interpretation"). Cells inside ``core_sigmas``
of the mean (and always the mean's own cell) reach the obstacle threshold; the grown mask then
adds the robot's radius plus the security distance around them (config.py explains the 22.5 cm).
"""

from __future__ import annotations

import math

import numpy as np

from .grid import Grid, dilate


def polar_to_world(
    pose: tuple[float, float, float], distance: float, angle: float
) -> tuple[float, float]:
    """A reading relative to the robot (angle positive to the left) in the odometry frame."""
    x, y, th = pose
    return x + distance * math.cos(th + angle), y + distance * math.sin(th + angle)


def stamp_obstacle(
    grid: Grid,
    distance: float,
    sigma_distance: float,
    angle: float,
    sigma_angle: float,
    *,
    growth_cells: float,
    core_sigmas: float,
    threshold: int,
) -> tuple[slice, slice] | None:
    """Stamp one obstacle estimate; returns the refreshed window, None if it is off the map."""
    x, y, th = grid.pose
    ox, oy = polar_to_world(grid.pose, distance, angle)
    res = grid.resolution
    H, W = grid.shape
    reach = 3.0 * sigma_distance + (distance + 3.0 * sigma_distance) * min(3.0 * sigma_angle,
                                                                             math.pi)
    half = int(math.ceil(reach / res)) + 1
    ci, cj = (oy - grid.origin[1]) / res, (ox - grid.origin[0]) / res
    r0, r1 = max(0, int(ci) - half), min(H, int(ci) + half + 1)
    c0, c1 = max(0, int(cj) - half), min(W, int(cj) + half + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    ii, jj = np.mgrid[r0:r1, c0:c1]
    px = grid.origin[0] + (jj + 0.5) * res - x
    py = grid.origin[1] + (ii + 0.5) * res - y
    rng = np.hypot(px, py)
    bearing = np.arctan2(py, px) - (th + angle)
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    m2 = ((rng - distance) / sigma_distance) ** 2 + (bearing / sigma_angle) ** 2
    belief = np.exp(-0.5 * m2)
    # cells inside the core ellipse are certain; outside, the Gaussian tail is kept as belief
    level = threshold + (255 - threshold) * np.clip(1.0 - np.sqrt(m2) / max(core_sigmas, 1e-9),
                                                    0.0, 1.0)
    value = np.where(m2 <= core_sigmas**2, level, belief * (threshold - 1))
    value = np.clip(np.rint(value), 0, 255).astype(np.uint8)
    mi, mj = int(math.floor(ci)), int(math.floor(cj))
    if r0 <= mi < r1 and c0 <= mj < c1:
        value[mi - r0, mj - c0] = 255
    win = grid.occupancy[r0:r1, c0:c1]
    np.maximum(win, value, out=win)
    rows, cols = slice(r0, r1), slice(c0, c1)
    g = int(math.ceil(growth_cells))
    rows = slice(max(0, r0 - g), min(H, r1 + g))
    cols = slice(max(0, c0 - g), min(W, c1 + g))
    grid.refresh_obstacles(rows, cols, growth_cells, threshold)
    return rows, cols


def stamp_goal(grid: Grid, x: float, y: float, radius_cells: float) -> None:
    """Replace the goal cells by a disk around (x, y) (the target moved or appeared)."""
    grid.goal[:] = False
    r, c = grid.to_cell(x, y)
    H, W = grid.shape
    k = max(1.0, radius_cells)
    half = int(math.ceil(k)) + 1
    i0, j0 = int(math.floor(r)), int(math.floor(c))
    ii, jj = np.mgrid[max(0, i0 - half) : min(H, i0 + half + 1),
                      max(0, j0 - half) : min(W, j0 + half + 1)]
    inside = (ii + 0.5 - r) ** 2 + (jj + 0.5 - c) ** 2 <= k * k
    grid.goal[ii[inside], jj[inside]] = True
    if 0 <= i0 < H and 0 <= j0 < W:
        grid.goal[i0, j0] = True
    grid.goal &= ~grid.border


def mark_visit(grid: Grid) -> None:
    """Count the robot's present cell in the trail (saturating at 255)."""
    cell = grid.cell_of(grid.pose[0], grid.pose[1])
    if cell is not None and grid.visits[cell] < 255:
        grid.visits[cell] += 1


def trail_mask(grid: Grid, radius_cells: float, clearance_cells: float) -> np.ndarray:
    """Repulsive cells of the robot's own trail ("the robot is an obstacle itself", ch. 6).

    Disks around visited cells, except near obstacles (a mark in a doorway would close it),
    near the present pose (the robot would stand inside its own obstacle) and on the goal.
    """
    visited = grid.visits > 0
    if not visited.any():
        return np.zeros(grid.shape, dtype=bool)
    trail = dilate(visited, radius_cells)
    trail &= ~dilate(grid.obstacle | grid.border, clearance_cells + radius_cells)
    cell = grid.cell_of(grid.pose[0], grid.pose[1])
    if cell is not None:
        i, j = cell
        k = int(math.ceil(2 * radius_cells)) + 2
        trail[max(0, i - k) : i + k + 1, max(0, j - k) : j + k + 1] = False
    trail &= ~dilate(grid.goal, radius_cells + 1)
    return trail


def decay_obstacles(grid: Grid, factor: float, growth_cells: float, threshold: int) -> None:
    """Fade every belief by ``factor`` (moving obstacles) and regrow the mask."""
    if factor >= 1.0:
        return
    np.multiply(grid.occupancy, factor, out=grid.occupancy, casting="unsafe")
    grid.rebuild(growth_cells, threshold)
