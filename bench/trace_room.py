"""Trace one room in the lock-step runner, cycle by cycle: where a failed benchmark run went wrong.

Run: ``python -m bench.trace_room --room 3 --size 5`` (a generated room, built exactly as
``python -m bench.scenarios --seed 1`` builds room 3) or ``python -m bench.trace_room
--scenario narrow-door`` (a shipped room or a TOML file); ``--mode``, ``--planner``,
``--max-moves``, ``--picture FILE`` (the room, what the robot mapped and searched, both
paths), ``--waits`` (also the cycles of a head-scan wait), ``--json`` (one JSON object per
cycle instead of the human lines). The benchmark says *that* a room failed; the failure
causes in docs/scenarios.md were found by reading per cycle the true pose against the
believed one, the planner's state and detail, the move chosen and the bumper.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from bench.scenarios import build_run
from pneurob.system.lockstep import MODES, PLANNERS, LockstepRun, RunResult
from pneurob.system.rooms import SIZES


@dataclass
class Cycle:
    """One plan of the run: the poses before it, what the planner said, and the move's end."""

    t: float  # robot seconds at the plan
    true: tuple[float, float, float]  # world frame, theta in degrees
    believed: tuple[float, float, float]  # the planner's pose carried into the world frame
    error_m: float  # believed against true position
    state: str
    detail: str
    phase: str  # the search's phase (idle unless searching)
    move: str | None = None  # the command, None for a wait
    outcome: str = ""  # the executor's outcome of that move
    bumper: int = 0  # bumper events in that move
    contacts: int = 0  # contacts of the run so far

    def line(self) -> str:
        tx, ty, tth = self.true
        return (f"{self.t:7.1f} T({tx:5.2f},{ty:5.2f},{tth:5.0f}) err {self.error_m:4.2f} "
                f"{self.state:13s} {self.phase:9s} {self.move or '-':8s} "
                f"{(self.outcome + (f' bump {self.bumper}' if self.bumper else '')):20s} "
                f"c{self.contacts} {self.detail[:110]}")


def _degrees(pose: tuple[float, float, float]) -> tuple[float, float, float]:
    return round(pose[0], 3), round(pose[1], 3), round(math.degrees(pose[2]), 1)


class TracedRun(LockstepRun):
    """A lock-step run that keeps a ``Cycle`` per plan (the run itself is unchanged)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.cycles: list[Cycle] = []

    def _think(self):
        true = self.true_pose()
        believed = self.to_world(*self.planner.grid.pose)
        command, state, ms = super()._think()
        search = getattr(self.planner, "search", None)
        self.cycles.append(Cycle(
            t=round(self.clock.now(), 2), true=_degrees(true), believed=_degrees(believed),
            error_m=round(math.dist(true[:2], believed[:2]), 3), state=state.state,
            detail=state.detail, phase=search.phase if search is not None else "",
            move=command.move if command is not None else None, contacts=self.io.contacts))
        return command, state, ms

    def _move(self, command):
        result = super()._move(command)
        cycle = self.cycles[-1]
        cycle.outcome, cycle.bumper, cycle.contacts = (result.outcome, result.bumper_events,
                                                       self.io.contacts)
        return result


def trace(*, room: int | None = None, scenario: str | None = None, size: float = 5.0,
          seed: int = 1, mode: str = "automatic", planner: str = "harmonic",
          max_moves: int | None = None,
          settings: tuple[str, ...] = ()) -> tuple[TracedRun, RunResult]:
    """Run one room as the benchmark does (generated ``room`` index, or a shipped
    ``scenario``), keeping every cycle; ``max_moves`` overrides the benchmark's limit,
    ``settings`` (``table.key=value``) the configuration, as the benchmark's ``--set``."""
    if (room is None) == (scenario is None):
        raise ValueError("trace: give a generated room index or a scenario, not both")
    if room is not None:
        run, _ = build_run("room", "", size, mode, planner, room, seed, runner=TracedRun,
                           settings=settings)
    else:
        run, _ = build_run("thesis", scenario, 5.0, mode, planner, 0, seed, runner=TracedRun,
                           settings=settings)
    assert isinstance(run, TracedRun)
    if max_moves is not None:
        run.max_moves = max_moves
        run.max_cycles = 4 * max_moves
    return run, run.run()


def draw(run: TracedRun, result: RunResult, path: Path) -> None:
    """The benchmark's picture of the run, plus the cells the search counted as searched."""
    from bench.scenario_plot import plot_run

    layers = {}
    search = getattr(run.planner, "search", None)
    if search is not None:
        layers["searched (camera)"] = _world_cells(run, search.searched)
    title = (f"{run.scenario.name}, {run.mode}, {run.planner_kind}: {result.moves} moves, "
             f"{result.contacts} contacts, {result.state}: {result.detail[:120]}")
    plot_run(run.scenario, result, path, title, layers=layers)


def _world_cells(run: LockstepRun, mask, every: int = 3):
    """World x, y of every ``every``-th cell of a map-sized mask (for a picture)."""
    import numpy as np

    grid = run.planner.grid
    cells = np.argwhere(mask[::every, ::every]) * every
    px = grid.origin[0] + (cells[:, 1] + 0.5) * grid.resolution
    py = grid.origin[1] + (cells[:, 0] + 0.5) * grid.resolution
    ox, oy, oth = run.origin
    c, s = math.cos(oth), math.sin(oth)
    return np.stack([ox + c * px - s * py, oy + s * px + c * py], axis=1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.trace_room",
                                description=__doc__.split("\n")[0])
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--room", type=int, help="index of a generated room (as the benchmark's)")
    what.add_argument("--scenario", help="a shipped scenario's name or a TOML file")
    p.add_argument("--size", type=float, choices=SIZES, default=5.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mode", choices=MODES, default="automatic")
    p.add_argument("--planner", choices=PLANNERS, default="harmonic")
    p.add_argument("--max-moves", type=int, help="override the benchmark's move limit")
    p.add_argument("--picture", type=Path, help="write the run's picture (PNG) here")
    p.add_argument("--waits", action="store_true", help="also print head-scan waits")
    p.add_argument("--json", action="store_true", help="one JSON object per cycle, then the result")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one configuration value (repeatable), as bench.scenarios --set")
    args = p.parse_args(argv)
    if args.room is not None and args.room < 0:
        p.error("--room must be >= 0")
    if args.max_moves is not None and args.max_moves < 1:
        p.error("--max-moves must be >= 1")
    try:
        run, result = trace(room=args.room, scenario=args.scenario, size=args.size,
                            seed=args.seed, mode=args.mode, planner=args.planner,
                            max_moves=args.max_moves, settings=tuple(args.set))
    except (OSError, ValueError) as exc:  # a missing or malformed scenario file
        print(f"trace_room: {exc}", file=sys.stderr)
        return 2
    for cycle in run.cycles:
        if args.json:
            print(json.dumps(asdict(cycle)))
        elif args.waits or cycle.move is not None or "head scan" not in cycle.detail:
            print(cycle.line())
    sc = run.scenario
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{sc.name}: start ({sc.start.x:.2f}, {sc.start.y:.2f}, "
              f"{math.degrees(sc.start.theta):.0f}°), ball ({sc.ball.x:.2f}, {sc.ball.y:.2f}) -> "
              f"{result.state}, reached {result.reached}, {result.moves} moves, "
              f"{result.contacts} contacts, {result.final_distance_m:.2f} m from the ball: "
              f"{result.detail}")
    if args.picture is not None:
        draw(run, result, args.picture)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
