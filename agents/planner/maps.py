"""Map files for stand-alone planning: MovingAI ``.map`` files, images, simulated rooms.

Every loader returns a boolean ``blocked`` array indexed [row, col] with (0, 0) the top-left
cell of the file (MovingAI: x = column, y = row). Images: dark (< 128 grey) is blocked.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

_PASSABLE = set(".GS")
_BLOCKED = set("@OTW")


class MapError(ValueError):
    """A file that is not a usable map; the message names the file and the problem."""


def parse_movingai(text: str, name: str = "map") -> np.ndarray:
    """Parse the MovingAI grid format (header: type, height, width, then ``map``)."""
    lines = text.splitlines()
    header: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].strip().lower() != "map":
        parts = lines[k].split()
        if len(parts) == 2:
            header[parts[0].lower()] = parts[1]
        elif parts:
            raise MapError(f"{name}: unexpected header line {k + 1}: {lines[k][:40]!r}")
        k += 1
    if k == len(lines):
        raise MapError(f"{name}: no 'map' line: not a MovingAI map")
    try:
        h, w = int(header["height"]), int(header["width"])
    except (KeyError, ValueError):
        raise MapError(f"{name}: header needs integer 'height' and 'width'") from None
    if h <= 0 or w <= 0:
        raise MapError(f"{name}: height and width must be positive, got {h} x {w}")
    rows = [ln.rstrip("\r\n") for ln in lines[k + 1 : k + 1 + h]]
    if len(rows) != h:
        raise MapError(f"{name}: {len(rows)} map rows, header says {h}")
    blocked = np.zeros((h, w), dtype=bool)
    for i, row in enumerate(rows):
        if len(row) < w:
            raise MapError(f"{name}: row {i} has {len(row)} cells, header says {w}")
        for j, ch in enumerate(row[:w]):
            if ch in _BLOCKED:
                blocked[i, j] = True
            elif ch not in _PASSABLE:
                raise MapError(f"{name}: unknown terrain {ch!r} at row {i}, column {j}")
    return blocked


def load_map(path: str | Path) -> np.ndarray:
    """A ``.map`` file or any image OpenCV reads (PNG, PGM, ...) as a blocked mask."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"{p}: no such file")
    if p.suffix.lower() == ".map":
        try:
            text = p.read_text(encoding="ascii")
        except UnicodeDecodeError:
            raise MapError(f"{p}: not a text file, so not a MovingAI map") from None
        return parse_movingai(text, str(p))
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MapError(f"{p}: neither a MovingAI .map file nor an image OpenCV can read")
    if min(img.shape) < 3:
        raise MapError(f"{p}: image too small for a map ({img.shape[1]} x {img.shape[0]})")
    return img < 128


def scale_map(blocked: np.ndarray, k: int) -> np.ndarray:
    """Each map cell becomes k x k grid cells."""
    if k < 1:
        raise MapError(f"scale must be >= 1, got {k}")
    return np.repeat(np.repeat(blocked, k, axis=0), k, axis=1)


def rasterise_scenario(scenario, resolution: float) -> np.ndarray:
    """A simulated room (sim.scenario.Scenario) as a blocked mask, row = y / resolution.

    Row 0 is y = 0 (the bottom of the room), unlike image files: this is the odometry-style
    frame the planner uses.
    """
    rows = int(round(scenario.height / resolution))
    cols = int(round(scenario.width / resolution))
    img = np.zeros((rows, cols), np.uint8)
    for points, _height in scenario.solid_polygons():
        pts = np.array([[x / resolution, y / resolution] for x, y in points])
        cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], 255, lineType=cv2.LINE_8,
                     shift=4)
    for c in scenario.circles:
        cv2.circle(img, (int(round(c.x / resolution * 16)), int(round(c.y / resolution * 16))),
                   int(round(c.radius / resolution * 16)), 255, -1, shift=4)
    blocked = img > 0
    blocked[0, :] = blocked[-1, :] = blocked[:, 0] = blocked[:, -1] = True
    return blocked


def serpentine(width: int, switchbacks: int, cols: int = 250, rows: int | None = None,
               ) -> tuple[np.ndarray, tuple[int, int], tuple[int, int]]:
    """A serpentine: ``switchbacks + 1`` corridors of ``width`` cells joined at alternate ends.

    Returns (blocked, start, goal): the goal at the far end of the first corridor, the start
    at the far end of the last, so the one path runs the whole serpentine. Why: the harmonic
    field along a corridor decays like exp(-pi L / w), so this is the map that takes a field
    below any fixed number range (docs/planner.md). ``rows`` None: the fewest rows with
    one-cell walls; else the walls share out what is left.
    """
    n = switchbacks + 1
    if width < 1 or switchbacks < 0 or cols < 3 * width + 2:
        raise MapError(f"serpentine: width {width} / {switchbacks} switchbacks do not fit "
                       f"{cols} columns")
    need = n * width + switchbacks + 2
    rows = need if rows is None else rows
    if rows < need:
        raise MapError(f"serpentine: {n} corridors of {width} cells need {need} rows, got {rows}")
    wall = 1 if switchbacks == 0 else (rows - 2 - n * width) // switchbacks
    blocked = np.ones((rows, cols), dtype=bool)
    top = 1
    for k in range(n):
        blocked[top : top + width, 1 : cols - 1] = False
        if k < switchbacks:  # the wall below, open at the right end after even corridors
            gap = slice(cols - 1 - width, cols - 1) if k % 2 == 0 else slice(1, 1 + width)
            blocked[top + width : top + width + wall, gap] = False
        top += width + wall
    last = top - wall - width
    goal = (1 + width // 2, 1 + width // 2)
    start_col = cols - 2 - width // 2 if switchbacks % 2 == 0 else 1 + width // 2
    return blocked, (last + width // 2, start_col), goal
