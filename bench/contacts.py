"""Where the bumper contacts of generated rooms come from: every contact classified.

Run: ``python -m bench.contacts --rooms 40 --seed 7 [--jobs 2] [--set planner.key=value]``.
Each room runs as ``bench.scenarios`` runs it (lock-step, automatic mode, harmonic planner).
At the moment the bumper closes, the point of the bumper nearest a solid is carried into the
planner's map through the pose the planner believed at the move's start: was an obstacle
mapped within 6 (20) cm of it, had the sonar's beam seen the point free, which move was it,
how far was the believed pose off. The table counts first contacts (one per run: what the
contact-free share is made of) and all contacts. docs/scenarios.md reads it.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
from collections import Counter
from dataclasses import asdict, dataclass

from bench.scenarios import build_run
from bench.trace_room import TracedRun

Pose = tuple[float, float, float]
NEAR_CM = (6, 20)  # "mapped" radii of the table


def compose(a: Pose, b: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]


def inverse(a: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    return -(c * a[0] + s * a[1]), s * a[0] - c * a[1], -a[2]


@dataclass
class Contact:
    move: str  # the move during which the bumper closed
    what: str  # ball or obstacle (the simulator's truth)
    across_m: float  # where along the bumper, left positive (the corners are +-0.17)
    mapped_cm: int | None  # smallest of NEAR_CM within which the map held an obstacle
    seen_free: bool | None  # the sonar's beam had seen that cell free (None: off the map)
    pose_error_m: float  # believed against true position at the move's start
    state: str  # the planner's state when it chose the move

    def kind(self) -> str:
        mapped = f"mapped within {self.mapped_cm} cm" if self.mapped_cm else "unmapped"
        seen = "seen free" if self.seen_free else "not seen"
        drift = ", pose off > 0.1 m" if self.pose_error_m > 0.1 else ""
        return f"{self.move}: {mapped}, {seen}{drift}"


class ContactRun(TracedRun):
    """A traced run that also records every bumper contact (the run itself is unchanged)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.found: list[Contact] = []

    def _move(self, command):
        io, mech, planner = self.io, self.mech, self.planner
        true0, believed0 = self.true_pose(), planner.grid.pose
        mapped = planner.grid.occupancy >= planner.config.occupancy_threshold
        observed = planner.search.observed.copy() if hasattr(planner, "search") else None
        state = self.cycles[-1].state if self.cycles else ""
        advance, hits = io._advance, []

        def watched() -> None:
            before = io.contacts
            advance()
            if io.contacts > before and not hits:
                st = mech.state
                point = min(mech.bumper_points(st.x, st.y, st.theta),
                            key=lambda p: mech._clearance(*p)[0])
                hits.append(((st.x, st.y, st.theta), point, mech._clearance(*point)[1]))

        io._advance = watched
        try:
            result = super()._move(command)
        finally:
            io._advance = advance
        if hits:
            self.found.append(self._classify(command.move, hits[0], true0, believed0, mapped,
                                             observed, state))
        return result

    def _classify(self, move, hit, true0, believed0, mapped, observed, state) -> Contact:
        pose, point, what = hit
        body = compose(inverse(pose), (point[0], point[1], 0.0))
        believed = compose(believed0, compose(inverse(true0), pose))
        px, py, _ = compose(believed, (body[0], body[1], 0.0))
        grid = self.planner.grid
        cell = grid.cell_of(px, py)
        near, seen = None, None
        if cell is not None:
            i, j = cell
            for cm in NEAR_CM:
                r = int(round(cm / 100 / grid.resolution))
                if mapped[max(0, i - r): i + r + 1, max(0, j - r): j + r + 1].any():
                    near = cm
                    break
            seen = None if observed is None else bool(observed[i, j])
        error = math.dist(true0[:2], self.to_world(*believed0)[:2])
        return Contact(move=move, what=what, across_m=round(body[1], 3), mapped_cm=near,
                       seen_free=seen, pose_error_m=round(error, 3), state=state)


def run_room(task: tuple) -> dict:
    seed, index, size, settings = task
    run, _ = build_run("room", "", size, "automatic", "harmonic", index, seed,
                       runner=ContactRun, settings=settings)
    result = run.run()
    return dict(index=index, reached=result.reached, state=result.state, moves=result.moves,
                contacts=[asdict(c) | {"kind": c.kind()} for c in run.found])


def summary(rows: list[dict]) -> list[str]:
    first, every = Counter(), Counter()
    for row in rows:
        for k, c in enumerate(row["contacts"]):
            every[c["kind"]] += 1
            if k == 0:
                first[c["kind"]] += 1
    runs = len(rows)
    lines = [f"{runs} rooms: {sum(r['reached'] for r in rows)} reached, "
             f"{sum(bool(r['contacts']) for r in rows)} with a contact", "",
             "| contact | first contacts (runs) | all contacts |", "|---|---|---|"]
    for kind, n in sorted(every.items(), key=lambda kv: (-first[kv[0]], -kv[1])):
        lines.append(f"| {kind} | {first[kind]} | {n} |")
    corners = sum(1 for r in rows if r["contacts"] and abs(r["contacts"][0]["across_m"]) > 0.15)
    lines += ["", f"first contacts at a bumper corner (> 15 cm off the axis): {corners}"]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.contacts", description=__doc__.split("\n")[0])
    p.add_argument("--rooms", type=int, default=40)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--size", type=float, choices=(5.0, 10.0), default=5.0)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE")
    p.add_argument("--json", action="store_true", help="one JSON object per room, then the table")
    args = p.parse_args(argv)
    if args.rooms < 1 or args.jobs < 1:
        p.error("--rooms and --jobs must be >= 1")
    tasks = [(args.seed, i, args.size, tuple(args.set)) for i in range(args.rooms)]
    try:
        if args.jobs > 1:
            with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
                rows = pool.map(run_room, tasks, chunksize=1)
        else:
            rows = [run_room(t) for t in tasks]
    except ValueError as exc:  # a bad --set
        print(f"bench.contacts: {exc}", file=sys.stderr)
        return 2
    if args.json:
        for row in rows:
            print(json.dumps(row))
    print(f"Command: `python -m bench.contacts {' '.join(sys.argv[1:] if argv is None else argv)}`")
    print("\n".join(summary(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
