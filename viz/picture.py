"""One picture of the robot's display (thesis ch. 8, Fig. 63), drawn with OpenCV and numpy.

The panels are those of the shipped Foxglove layout: the camera video, the potential map
with the path, the readings table with the fuzzy weights, the behaviour and agent table, and
the fused distance and σ over time. OpenCV is already a runtime dependency (the camera and
the planner draw with it), so the snapshot needs nothing more at run time.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from pneurob.viz.mapgrid import map_colours
from pneurob.viz.scene import compose, inverse
from pneurob.viz.translate import ViewState

WIDTH, HEIGHT = 1600, 1000
# panel name -> (x, y, width, height); the test checks that each one is drawn
PANELS: dict[str, tuple[int, int, int, int]] = {
    "camera": (10, 50, 640, 480),
    "map": (660, 50, 480, 480),
    "behaviour": (1150, 50, 440, 480),
    "readings": (10, 540, 780, 450),
    "distance": (800, 540, 790, 220),
    "sigma": (800, 770, 790, 220),
}
BG = (32, 32, 32)
PANEL_BG = (48, 48, 48)
TEXT = (235, 235, 235)
DIM = (150, 150, 150)
TARGET = (0, 140, 255)  # BGR orange
OBSTACLE = (230, 200, 0)  # BGR cyan-ish
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _put(img: np.ndarray, words: str, x: int, y: int, scale: float = 0.5,
         colour: tuple[int, int, int] = TEXT, thick: int = 1) -> None:
    cv2.putText(img, words, (x, y), FONT, scale, colour, thick, cv2.LINE_AA)


def _panel(img: np.ndarray, name: str, title: str) -> tuple[int, int, int, int]:
    x, y, w, h = PANELS[name]
    cv2.rectangle(img, (x, y), (x + w, y + h), PANEL_BG, -1)
    _put(img, title, x + 8, y + 20, 0.55, DIM)
    return x, y, w, h


def _fit(src: np.ndarray, w: int, h: int) -> np.ndarray:
    scale = min(w / src.shape[1], h / src.shape[0])
    size = (max(1, int(src.shape[1] * scale)), max(1, int(src.shape[0] * scale)))
    return cv2.resize(src, size, interpolation=cv2.INTER_NEAREST if scale > 2 else cv2.INTER_AREA)


def _blit(img: np.ndarray, src: np.ndarray, x: int, y: int, w: int, h: int) -> tuple[int, int, float]:
    """Draw ``src`` centred in the box; its top-left corner and scale."""
    fitted = _fit(src, w, h)
    ox, oy = x + (w - fitted.shape[1]) // 2, y + (h - fitted.shape[0]) // 2
    img[oy:oy + fitted.shape[0], ox:ox + fitted.shape[1]] = fitted
    return ox, oy, fitted.shape[1] / src.shape[1]


def _camera(img: np.ndarray, s: ViewState) -> None:
    x, y, w, h = _panel(img, "camera", "camera")
    frame = None
    if s.frame is not None:
        frame = cv2.imdecode(np.frombuffer(s.frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
    if frame is None:
        _put(img, "no camera frame yet", x + 20, y + h // 2, 0.7, DIM)
        return
    _blit(img, frame, x + 4, y + 28, w - 8, h - 32)
    if s.camera_state is not None:
        cs = s.camera_state
        head = f"{cs.state}"
        if cs.pan is not None:
            head += f"  pan {math.degrees(cs.pan):+.0f} deg  tilt {math.degrees(cs.tilt or 0):+.0f} deg"
        _put(img, head, x + 90, y + 20, 0.5, TEXT)


def _map(img: np.ndarray, s: ViewState) -> None:
    x, y, w, h = _panel(img, "map", "log potential, path")
    legend = [("ball (belief)", "ring", TARGET), ("robot (true)", "ring", (200, 200, 200)),
              ("ball (true)", "cross", (60, 60, 255))]
    lx = x + 178
    for label, mark, colour in legend:
        if mark == "ring":
            cv2.circle(img, (lx, y + 15), 5, colour, 2, cv2.LINE_AA)
        else:
            cv2.drawMarker(img, (lx, y + 15), colour, cv2.MARKER_TILTED_CROSS, 11, 2)
        _put(img, label, lx + 10, y + 20, 0.42, DIM)
        lx += 20 + cv2.getTextSize(label, FONT, 0.42, 1)[0][0] + 14
    m = s.map
    if m is None:
        _put(img, "no planner map yet", x + 20, y + h // 2, 0.7, DIM)
        return
    rgba = map_colours(m)
    bgr = np.ascontiguousarray(rgba[::-1, :, 2::-1])  # rows along +y: flip so +y is up
    ox, oy, k = _blit(img, bgr, x + 4, y + 28, w - 8, h - 32)

    def px(px_x: float, px_y: float) -> tuple[int, int]:
        col = (px_x - m.origin_x) / m.resolution
        row = (px_y - m.origin_y) / m.resolution
        return int(round(ox + col * k)), int(round(oy + (m.height - row) * k))

    if len(s.trail) > 1:
        pts = np.array([px(*p) for p in s.trail], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, (40, 40, 230), 2, cv2.LINE_AA)
    if s.truth is not None and s.anchor is not None:  # the simulator's truth, for comparison
        to_odom = inverse(s.anchor)
        robot = compose(to_odom, (s.truth.robot.x, s.truth.robot.y, 0.0))
        ball = compose(to_odom, (s.truth.ball.x, s.truth.ball.y, 0.0))
        cv2.circle(img, px(robot[0], robot[1]), 6, (200, 200, 200), 2, cv2.LINE_AA)
        cv2.drawMarker(img, px(ball[0], ball[1]), (60, 60, 255), cv2.MARKER_TILTED_CROSS, 14, 2)
    if s.target_odom is not None:
        cv2.circle(img, px(*s.target_odom), 7, TARGET, 2, cv2.LINE_AA)
    rx, ry, rth = s.pose
    tip = (rx + 0.3 * math.cos(rth), ry + 0.3 * math.sin(rth))
    cv2.arrowedLine(img, px(rx, ry), px(*tip), (255, 255, 255), 2, cv2.LINE_AA, tipLength=0.35)
    cv2.rectangle(img, (x + 4, y + h - 24), (x + w - 4, y + h - 4), PANEL_BG, -1)
    _put(img, f"{m.width}x{m.height} cells of {m.resolution * 100:.0f} cm   "
              f"pose ({rx:+.2f}, {ry:+.2f}) m, {math.degrees(rth):+.0f} deg", x + 8, y + h - 9, 0.45)


def _fmt(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _readings(img: np.ndarray, s: ViewState, table) -> None:
    x, y, w, h = _panel(img, "readings", "abstract sensors and fused outputs (d, sigma_d, a, sigma_a)")
    cols = [("sensor", 0), ("status", 150), ("d [m]", 260), ("sd [m]", 355), ("a [deg]", 450),
            ("sa [deg]", 550), ("age [s]", 660)]
    row_y = y + 50
    for name, dx in cols:
        _put(img, name, x + 12 + dx, row_y, 0.5, DIM)
    for r in table.rows:
        row_y += 28
        colour = TEXT if r.valid else DIM
        values = [r.sensor, r.status, _fmt(r.distance_m), _fmt(r.sigma_distance_m),
                  _fmt(r.angle_deg, 1), _fmt(r.sigma_angle_deg, 1), _fmt(r.age_s, 1)]
        for (_, dx), v in zip(cols, values, strict=True):
            _put(img, v, x + 12 + dx, row_y, 0.5, colour)
    row_y += 44
    _put(img, "fuzzy weights K", x + 12, row_y, 0.55, DIM)
    wcols = [("quantity", 0), ("sonar", 220), ("camera", 330), ("pred. target", 440),
             ("pred. obstacle", 590)]
    row_y += 28
    for name, dx in wcols:
        _put(img, name, x + 12 + dx, row_y, 0.5, DIM)
    for wr in table.weights:
        row_y += 26
        values = [wr.quantity, _fmt(wr.sonar, 2), _fmt(wr.camera, 2), _fmt(wr.predicted_target, 2),
                  _fmt(wr.predicted_obstacle, 2)]
        for (_, dx), v in zip(wcols, values, strict=True):
            _put(img, v, x + 12 + dx, row_y, 0.5)
    if not table.weights:
        _put(img, "no fusion estimate yet", x + 12, row_y + 28, 0.5, DIM)
    if table.gate:
        gate = "  ".join(f"{k}={'yes' if v else 'no'}" for k, v in sorted(table.gate.items()))
        _put(img, f"gate: {gate}", x + 12, y + h - 12, 0.42, DIM)


def _behaviour(img: np.ndarray, s: ViewState, b) -> None:
    x, y, w, h = _panel(img, "behaviour", "behaviour and agents")
    lines = [
        ("planner", b.planner or "-"), ("behaviour", b.behaviour or "-"),
        ("best moves", b.best_sequence or "-"), ("motion", f"{b.motion or '-'} {b.move}"),
        ("camera", b.camera or "-"), ("e-stop", "ENGAGED" if b.estop else "released"),
    ]
    row_y = y + 50
    for label, value in lines:
        _put(img, label, x + 12, row_y, 0.5, DIM)
        _put(img, value, x + 130, row_y, 0.55, (80, 80, 255) if value == "ENGAGED" else TEXT)
        row_y += 28
    row_y += 14
    agents = s.agents
    _put(img, "agent      pid      state      restarts", x + 12, row_y, 0.5, DIM)
    if agents is None:
        _put(img, "no supervisor status", x + 12, row_y + 28, 0.5, DIM)
        return
    for a in agents.agents:
        row_y += 26
        colour = TEXT if a.state == "running" else (80, 80, 255)
        _put(img, f"{a.agent:<10} {a.pid or '-':>7}  {a.state:<10} {a.restarts:>4}", x + 12, row_y,
             0.5, colour)


def _plot(img: np.ndarray, name: str, title: str, series: list[tuple[float, list]],
          t0: float, t1: float) -> None:
    """Lines (and ±σ bands) of (time, [(value, sigma | None, colour, label)]) samples."""
    x, y, w, h = _panel(img, name, title)
    left, right, top, bottom = x + 60, x + w - 15, y + 32, y + h - 28
    cv2.rectangle(img, (left, top), (right, bottom), (90, 90, 90), 1)
    values = [v for _, items in series for v, sd, _, _ in items if v is not None]
    values += [v + sd for _, items in series for v, sd, _, _ in items if v is not None and sd]
    if not values:
        _put(img, "no fusion estimate yet", left + 20, (top + bottom) // 2, 0.6, DIM)
        return
    lo, hi = 0.0, max(max(values) * 1.1, 1e-3)
    span = max(t1 - t0, 1e-6)

    def pt(t: float, v: float) -> tuple[int, int]:
        return (int(left + (t - t0) / span * (right - left)),
                int(bottom - (v - lo) / (hi - lo) * (bottom - top)))

    for k in range(5):
        v = lo + (hi - lo) * k / 4
        _, py = pt(t0, v)
        cv2.line(img, (left, py), (right, py), (70, 70, 70), 1)
        _put(img, f"{v:.2f}", x + 8, py + 4, 0.4, DIM)
    _put(img, f"{span:.0f} s", right - 40, bottom + 20, 0.4, DIM)
    n_lines = max((len(items) for _, items in series), default=0)
    for i in range(n_lines):
        pts, band_hi, band_lo, colour, label = [], [], [], TEXT, ""
        for t, items in series:
            v, sd, colour, label = items[i]
            if v is None:
                continue
            pts.append(pt(t, v))
            if sd:
                band_hi.append(pt(t, v + sd))
                band_lo.append(pt(t, max(lo, v - sd)))
        if band_hi:
            poly = np.array(band_hi + band_lo[::-1], np.int32)
            overlay = img.copy()
            cv2.fillPoly(overlay, [poly], colour)
            cv2.addWeighted(overlay, 0.25, img, 0.75, 0, dst=img)
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 2, cv2.LINE_AA)
        elif pts:
            cv2.circle(img, pts[0], 3, colour, -1)
        _put(img, label, right - 260 + 130 * i, top + 16, 0.45, colour)


def draw(s: ViewState, readings, behaviour, title: str) -> np.ndarray:
    """The whole picture (BGR, HEIGHT x WIDTH)."""
    img = np.full((HEIGHT, WIDTH, 3), BG, np.uint8)
    _put(img, title, 12, 32, 0.75, TEXT, 2)
    _camera(img, s)
    _map(img, s)
    _behaviour(img, s, behaviour)
    _readings(img, s, readings)
    series = list(s.series)
    t1 = s.last_time
    t0 = series[0][0] if series else (s.first_time or t1)
    dist = [(t, [(p.target_distance, p.target_sigma_distance, TARGET, "target d +-sd"),
                 (p.obstacle_distance, p.obstacle_sigma_distance, OBSTACLE, "obstacle d +-sd")])
            for t, p in series]
    sigma = [(t, [(p.target_sigma_distance, None, TARGET, "target sd"),
                  (p.obstacle_sigma_distance, None, OBSTACLE, "obstacle sd")])
             for t, p in series]
    _plot(img, "distance", "fused distance [m] over time", dist, t0, t1)
    _plot(img, "sigma", "fused sigma_distance [m] over time", sigma, t0, t1)
    return img
