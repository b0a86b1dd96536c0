"""The picture of a run, like thesis Fig. 59: the final field with the paths on it.

Drawn in the room's frame (metres, y up): the planner's last map snapshot (potential on its
log colour scale, mapped obstacles black) placed through the start pose (the planner's
odometry frame starts there), the room's true solids as thin grey outlines, the true path
(red), the believed path (dead reckoning, white), the start and the ball.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from pneurob.blackboard.schemas import PlannerMap
from pneurob.sim.scenario import Scenario

PX_PER_M = 120


def _room_to_px(x: float, y: float, height_m: float, margin: int) -> tuple[int, int]:
    return int(round(margin + x * PX_PER_M)), int(round(margin + (height_m - y) * PX_PER_M))


def render_run(scenario: Scenario, snapshot: PlannerMap | None,
               true_path: list[tuple[float, float]], believed: list[tuple[float, float]],
               ball: tuple[float, float] | None, title: str = "") -> np.ndarray:
    margin = 30
    W, H = scenario.width, scenario.height
    size = (int(H * PX_PER_M) + 2 * margin, int(W * PX_PER_M) + 2 * margin)
    img = np.full((*size, 3), 40, np.uint8)
    s = scenario.start
    if snapshot is not None and snapshot.width and snapshot.height:
        pot = np.frombuffer(snapshot.potential, np.uint8).reshape(snapshot.height, snapshot.width)
        occ = np.frombuffer(snapshot.occupancy, np.uint8).reshape(snapshot.height, snapshot.width)
        colour = cv2.applyColorMap(pot, cv2.COLORMAP_VIRIDIS)
        colour[occ >= 128] = (0, 0, 0)
        # every room pixel looks up its map cell: room -> odometry frame (start pose inverse)
        ys, xs = np.mgrid[0:size[0], 0:size[1]]
        rx = (xs - margin) / PX_PER_M
        ry = H - (ys - margin) / PX_PER_M
        c, si = math.cos(s.theta), math.sin(s.theta)
        ox = c * (rx - s.x) + si * (ry - s.y)
        oy = -si * (rx - s.x) + c * (ry - s.y)
        j = np.floor((ox - snapshot.origin_x) / snapshot.resolution).astype(int)
        i = np.floor((oy - snapshot.origin_y) / snapshot.resolution).astype(int)
        inside = (i >= 0) & (i < snapshot.height) & (j >= 0) & (j < snapshot.width)
        img[inside] = colour[i[inside], j[inside]]
    for points, _height in scenario.solid_polygons():
        pts = np.array([_room_to_px(x, y, H, margin) for x, y in points], np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], True, (160, 160, 160), 1, cv2.LINE_AA)
    for circle in scenario.circles:
        cv2.circle(img, _room_to_px(circle.x, circle.y, H, margin),
                   int(circle.radius * PX_PER_M), (160, 160, 160), 1, cv2.LINE_AA)
    for path, colour in ((believed, (255, 255, 255)), (true_path, (40, 40, 255))):
        if len(path) > 1:
            pts = np.array([_room_to_px(x, y, H, margin) for x, y in path], np.int32)
            cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
    cv2.circle(img, _room_to_px(s.x, s.y, H, margin), 6, (255, 255, 255), -1)
    if ball is not None:
        cv2.circle(img, _room_to_px(*ball, H, margin), int(scenario.ball.radius * PX_PER_M),
                   (30, 35, 220), -1, cv2.LINE_AA)
    legend = "red: true path  white: believed path  black: mapped obstacles  grey: the room"
    cv2.putText(img, title, (margin, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    cv2.putText(img, legend, (margin, size[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                (220, 220, 220), 1)
    return img


def write_picture(path: Path, scenario: Scenario, snapshot: PlannerMap | None,
                  true_path: list[tuple[float, float]], believed: list[tuple[float, float]],
                  ball: tuple[float, float] | None, title: str = "") -> None:
    img = render_run(scenario, snapshot, true_path, believed, ball, title)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
