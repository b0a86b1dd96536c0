"""Semi-automatic labels for trackball.mp4: ball centre and radius in every frame.

How (independent of the tracker under test: RGB "redness", no HSV, no hue model, no shape
scoring): a person gives the ball's position in the first frame (KEYFRAMES) and wherever the
automatic step below went wrong; between those, each frame's label is the redness blob nearest
the previous label (at most MAX_JUMP px away). The centre and radius come from a threshold at 30 %
of the way from background to peak redness r - max(g, b) in a crop around it: centre = centroid of the blob,
radius = sqrt(area / pi). Every frame was then checked by eye on enlarged crop montages with
the label circle drawn (``--montage``); frames whose ball is not visible enough to label are
written with visible = 0.

    python tests/data/trackball/make_labels.py VIDEO labels.csv [--montage DIR]
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import cv2
import numpy as np

# frame -> (u, v) given by eye; None = the ball is not visible enough to label
KEYFRAMES: dict[int, tuple[float, float] | None] = {
    0: (199.5, 93.0),
    214: (442.5, 150.0),  # bounce off the purple ramp: the velocity prediction overshoots
    247: (330.0, 225.0),  # lands on the green ramp
    271: (510.0, 335.0),  # bounces up inside the purple cup
}
# frames where the ball is a motion streak, not a disc (by eye on the montages): labelled with
# the streak's centroid, flagged so that an evaluation can tell them apart
BLURRED = {*range(207, 214), *range(243, 247), *range(266, 270)}
MAX_JUMP = 12.0  # px from the constant-velocity prediction
# Fraction of the way from the crop's median to its 99th-percentile redness: 0.3 keeps the
# ball's shaded lower half (checked on enlarged crops: 0.5 put the centre ~1 px high).
LEVEL = 0.3
CROP = 20  # half side of the crop used for the refinement


def redness(img: np.ndarray) -> np.ndarray:
    f = img.astype(np.int16)
    return (f[..., 2] - np.maximum(f[..., 0], f[..., 1])).astype(np.float32)


def refine(img: np.ndarray, u: float, v: float, alt: tuple[float, float] | None = None,
           ) -> tuple[float, float, float] | None:
    """Centroid and equivalent radius of the thresholded redness blob nearest (u, v).

    ``alt`` is a second guess (the last position when (u, v) is a velocity prediction):
    the blob nearest either wins, so a bounce does not lose the ball.
    """
    h, w = img.shape[:2]
    x0, y0 = max(0, int(u) - CROP), max(0, int(v) - CROP)
    x1, y1 = min(w, int(u) + CROP + 1), min(h, int(v) + CROP + 1)
    red = redness(img[y0:y1, x0:x1])
    peak, floor = float(np.percentile(red, 99)), float(np.median(red))
    if peak - floor < 25:
        return None
    mask = (red >= floor + LEVEL * (peak - floor)).astype(np.uint8)
    n, lab, st, ce = cv2.connectedComponentsWithStats(mask, connectivity=8)
    best, best_d = -1, 1e9
    for k in range(1, n):
        d = math.hypot(ce[k][0] + x0 - u, ce[k][1] + y0 - v)
        if alt is not None:
            d = min(d, math.hypot(ce[k][0] + x0 - alt[0], ce[k][1] + y0 - alt[1]))
        if st[k][4] >= 8 and d < best_d:
            best, best_d = k, d
    if best < 0 or best_d > MAX_JUMP:
        return None
    return (float(ce[best][0] + x0 + 0.5), float(ce[best][1] + y0 + 0.5),
            math.sqrt(st[best][4] / math.pi))


def label(video: str) -> list[dict]:
    cap = cv2.VideoCapture(video)
    rows, last, prev, i = [], None, None, 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if i in KEYFRAMES:
            key = KEYFRAMES[i]
            got = None if key is None else refine(img, *key)
        elif last is not None:
            # constant velocity from the last two labels: the ball rolls up to ~20 px/frame
            du, dv = (last[0] - prev[0], last[1] - prev[1]) if prev else (0.0, 0.0)
            got = refine(img, last[0] + du, last[1] + dv, (last[0], last[1]))
        else:
            got = None
        prev, last = (last if got is not None else None), got
        rows.append({"frame": i, "visible": int(last is not None), "blurred": int(i in BLURRED),
                     "u": round(last[0], 2) if last else "", "v": round(last[1], 2) if last else "",
                     "radius": round(last[2], 2) if last else ""})
        i += 1
    cap.release()
    return rows


def montage(video: str, rows: list[dict], out: Path, per: int = 40) -> None:
    """Enlarged crops (x6) with the label circle, 40 frames a sheet, for checking by eye."""
    out.mkdir(parents=True, exist_ok=True)
    cap = cv2.VideoCapture(video)
    tiles = []
    for row in rows:
        ok, img = cap.read()
        if not ok:
            break
        s = 6
        if row["visible"]:
            u, v, r = row["u"], row["v"], row["radius"]
        else:
            u, v, r = 320, 240, 0
        big = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
        cu, cv_ = int(u * s), int(v * s)
        pad = cv2.copyMakeBorder(big, 120, 120, 120, 120, cv2.BORDER_CONSTANT)
        tile = pad[cv_:cv_ + 240, cu:cu + 240].copy()
        if r:
            cv2.circle(tile, (120, 120), int(r * s), (0, 255, 0), 1)
            cv2.drawMarker(tile, (120, 120), (0, 255, 0), cv2.MARKER_CROSS, 10, 1)
        cv2.putText(tile, str(row["frame"]), (4, 18), 0, 0.6, (0, 255, 255), 2)
        tiles.append(tile)
    for k in range(0, len(tiles), per):
        chunk = tiles[k:k + per]
        while len(chunk) % 8:
            chunk.append(np.zeros_like(tiles[0]))
        sheet = np.vstack([np.hstack(chunk[j:j + 8]) for j in range(0, len(chunk), 8)])
        cv2.imwrite(str(out / f"check_{k:03d}.png"), cv2.resize(sheet, None, fx=0.5, fy=0.5))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("video")
    ap.add_argument("out")
    ap.add_argument("--montage", type=Path)
    args = ap.parse_args()
    rows = label(args.video)
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, ["frame", "visible", "blurred", "u", "v", "radius"])
        w.writeheader()
        w.writerows(rows)
    if args.montage:
        montage(args.video, rows, args.montage)
    print(f"{len(rows)} frames, ball visible in {sum(r['visible'] for r in rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
