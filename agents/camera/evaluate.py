"""Score the tracker against hand-checked labels of a real clip (docs/camera.md, "Real footage").

A label row gives the ball's centre and radius in one frame (or says it is not visible). A
frame counts as *locked on the ball* when the tracker reports a lock whose centre lies within
``FALSE_LOCK_RADII`` label radii of the labelled centre; a lock farther away is a *false lock*
(on something that is not the ball). Errors are in label radii, so clips of any scale compare.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FALSE_LOCK_RADII = 2.0  # a locked centre farther than this from the labelled one is not the ball


class LabelError(ValueError):
    """A label file that cannot be read."""


@dataclass(frozen=True)
class Label:
    frame: int
    visible: bool
    u: float = math.nan
    v: float = math.nan
    radius: float = math.nan
    blurred: bool = False


def load_labels(path: str | Path) -> list[Label]:
    """Rows ``frame, visible, blurred, u, v, radius`` (blurred optional)."""
    out = []
    try:
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                flag = row["visible"].strip()
                if flag not in ("0", "1"):
                    raise ValueError(f"frame {row['frame']}: visible must be 0 or 1, got {flag!r}")
                vis = flag == "1"
                out.append(Label(int(row["frame"]), vis,
                                 float(row["u"]) if vis else math.nan,
                                 float(row["v"]) if vis else math.nan,
                                 float(row["radius"]) if vis else math.nan,
                                 row.get("blurred", "0").strip() == "1"))
    except (OSError, KeyError, ValueError) as exc:
        raise LabelError(f"cannot read labels {path}: {exc}") from None
    return out


@dataclass
class Score:
    frames: int = 0
    ball_frames: int = 0
    locked_on_ball: int = 0
    false_locks: int = 0
    longest_false_run: int = 0
    errors: list[float] = field(default_factory=list)  # radii, locked-on-ball frames
    false_frames: list[int] = field(default_factory=list)

    @property
    def locked_share(self) -> float:
        return self.locked_on_ball / self.ball_frames if self.ball_frames else math.nan

    @property
    def median_error(self) -> float:
        return float(np.median(self.errors)) if self.errors else math.nan

    @property
    def p95_error(self) -> float:
        return float(np.percentile(self.errors, 95)) if self.errors else math.nan

    def as_dict(self) -> dict:
        return {"frames": self.frames, "ball_frames": self.ball_frames,
                "locked_on_ball": self.locked_on_ball, "locked_share": self.locked_share,
                "median_error_radii": self.median_error, "p95_error_radii": self.p95_error,
                "false_lock_frames": self.false_locks,
                "longest_false_lock_run": self.longest_false_run}


def score(labels: list[Label], locks: Iterable[tuple[float, float] | None]) -> Score:
    """Compare per-frame lock centres (None = no lock) with the labels, frame by frame."""
    radii = [lab.radius for lab in labels if lab.visible and not lab.blurred]
    typical = float(np.median(radii)) if radii else math.nan
    s = Score()
    run = 0
    for lab, lock in zip(labels, locks, strict=False):
        s.frames += 1
        s.ball_frames += lab.visible
        false = False
        if lock is not None:
            if lab.visible:
                r = typical if lab.blurred else lab.radius
                err = math.hypot(lock[0] - lab.u, lock[1] - lab.v) / r
                if err <= FALSE_LOCK_RADII:
                    s.locked_on_ball += 1
                    s.errors.append(err)
                else:
                    false = True
            else:
                false = True
        if false:
            s.false_locks += 1
            s.false_frames.append(lab.frame)
            run += 1
            s.longest_false_run = max(s.longest_false_run, run)
        else:
            run = 0
    return s


def track_clip(path: str | Path, cfg=None, *, results: list | None = None,
               max_frames: int = 0) -> list[tuple[float, float] | None]:
    """Run a fresh fixed-camera tracker over a video; the locked centre per frame (or None).

    ``results``, when given, receives every frame's TrackResult (for annotated frames).
    """
    from .frames import OpenCVSource
    from .tracking import HueTracker

    source = OpenCVSource(str(path))
    fps = source.fps if source.fps > 0 else 25.0
    tracker = HueTracker(cfg, fixed=True)
    locks: list[tuple[float, float] | None] = []
    try:
        while not max_frames or len(locks) < max_frames:
            frame = source.read()
            if frame is None:
                break
            res = tracker.step(frame, 0.0, 0.0, now=len(locks) / fps)
            det = res.detection
            locks.append((det.u, det.v) if res.locked and det is not None else None)
            if results is not None:
                results.append(res)
    finally:
        source.close()
    return locks
