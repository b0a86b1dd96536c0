"""``pneurob faults``: a fault campaign from the command line (docs/reliability.md)."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from pneurob.faults.campaign import RunResult, campaign, default_keep, scenarios_with_rooms
from pneurob.faults.nemesis import NEMESES


def summary(results: list[RunResult]) -> dict:
    by_nemesis: dict[str, dict] = {}
    for r in results:
        for f in r.faults:
            entry = by_nemesis.setdefault(f.nemesis, {"faults": 0, "violations": 0})
            entry["faults"] += 1
        for v in r.violations:
            nemesis = v.fault.split(" ", 1)[0]
            by_nemesis.setdefault(nemesis, {"faults": 0, "violations": 0})["violations"] += 1
    recovery: dict[str, list[float]] = {}
    for r in results:
        for nemesis, values in r.recovery_s.items():
            recovery.setdefault(nemesis, []).extend(values)
    for nemesis, values in recovery.items():
        values.sort()
        by_nemesis.setdefault(nemesis, {"faults": 0, "violations": 0}).update(
            recover_s_p50=round(statistics.median(values), 3),
            recover_s_p99=round(values[min(len(values) - 1, int(0.99 * len(values)))], 3),
            recovered=len(values))
    return {
        "runs": len(results), "faults": sum(len(r.faults) for r in results),
        "faults_missed": sum(1 for r in results for f in r.faults
                             if f.detail.startswith(("not running", "not applied"))),
        "by_phase": by_phase(results),
        "violations": sum(len(r.violations) for r in results),
        "reached": sum(r.reached for r in results),
        "runs_with_contact": sum(1 for r in results if r.contacts),
        # the "under the kill nemesis runs still reach the ball": runs a kill hit
        "runs_with_kill": sum(1 for r in results if any(f.nemesis == "kill" for f in r.faults)),
        "reached_with_kill": sum(r.reached for r in results if any(f.nemesis == "kill" for f in r.faults)),
        # runs whose supervisor the nemesis killed and a new up carried on
        "carried_on": sum(1 for r in results if r.supervisors > 1),
        "by_scenario": {name: {"runs": sum(r.scenario == name for r in results),
                               "reached": sum(r.reached for r in results if r.scenario == name)}
                        for name in sorted({r.scenario for r in results})},
        "by_nemesis": by_nemesis,
        "violation_list": [{"run": v.run, "fault": v.fault, "invariant": v.invariant,
                            "evidence": v.evidence, "kept": r.kept}
                           for r in results for v in r.violations],
    }


def by_phase(results: list[RunResult]) -> dict[str, dict[str, int]]:
    """Kills and stops that hit an agent, by the cycle phase they landed in (faults/phase.py):
    how many, and how many of those were aimed at it."""
    out: dict[str, dict[str, int]] = {}
    for r in results:
        for f in r.faults:
            if f.nemesis in ("kill", "stop") and f.pid is not None and f.target != "supervisor":
                entry = out.setdefault(f.phase or "idle", {"faults": 0, "aimed": 0})
                entry["faults"] += 1
                entry["aimed"] += int(bool(f.aim) and f.phase == f.aim)
    return out


def parse_only(text: str | None, runs: int) -> set[int] | None:
    """``run016,19`` -> {16, 19}: runs of the campaign to play alone (same seed and --runs)."""
    if not text:
        return None
    indices = set()
    for item in (i.strip() for i in text.split(",") if i.strip()):
        digits = item.removeprefix("run")
        if not digits.isdigit():
            raise ValueError(f"{item!r} is no run (write run016 or 16)")
        if int(digits) >= runs:
            raise ValueError(f"{item} is beyond --runs {runs}")
        indices.add(int(digits))
    return indices


def cmd_faults(args: argparse.Namespace) -> int:
    nemeses = [n.strip() for n in args.nemesis.split(",") if n.strip()]
    unknown = [n for n in nemeses if n not in NEMESES]
    if unknown or not nemeses:
        print(f"pneurob faults: unknown nemesis {', '.join(unknown) or '(none)'} "
              f"(choose from {', '.join(NEMESES)})", file=sys.stderr)
        return 2
    if args.runs < 1:
        print("pneurob faults: --runs must be at least 1", file=sys.stderr)
        return 2
    if args.rooms < 0:
        print("pneurob faults: --rooms must be 0 or more", file=sys.stderr)
        return 2
    try:
        only = parse_only(args.only, args.runs)
    except ValueError as exc:
        print(f"pneurob faults: --only: {exc}", file=sys.stderr)
        return 2
    started = time.monotonic()
    scenarios = scenarios_with_rooms(args.scenario, args.seed, args.rooms,
                                     Path(args.keep) if args.keep else default_keep(args.seed))
    results = campaign(args.runs, args.seed, nemeses, faults_per_run=args.faults_per_run,
                       scenarios=tuple(scenarios), time_scale=args.time_scale or 10.0,
                       timeout_s=args.timeout, keep_dir=Path(args.keep) if args.keep else None,
                       cores=args.cores,
                       keep_all=args.keep_all, only=only)
    report = summary(results)
    report["wall_s"] = round(time.monotonic() - started, 1)
    if not args.json or sys.stdout.isatty():
        for r in results:
            faults = ", ".join(f.describe() for f in r.faults)
            mark = "ok " if not r.violations else "VIOLATION"
            print(f"{mark} {r.name} {Path(r.scenario).stem}: {r.state or '-'} in {r.wall_s:.0f} s, "
                  f"{r.contacts} contacts; faults: {faults}")
            for v in r.violations:
                print(f"    {v.invariant}: {v.evidence} (kept in {r.kept})")
        print(f"{report['runs']} runs, {report['faults']} faults, {report['violations']} violations, "
              f"{report['reached']} reached")
    if args.json:
        print(json.dumps(report))
    return 1 if report["violations"] else 0


def register(sub: argparse._SubParsersAction) -> None:
    from pneurob.blackboard.agent import common_arguments

    p = sub.add_parser("faults", help="kill, stop, starve, cut and break agents and devices during full runs")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--nemesis", default="kill,stop,starve,estop",
                   help=f"comma-separated, from {','.join(NEMESES)}")
    p.add_argument("--faults-per-run", type=int, default=4)
    p.add_argument("--scenario", default="thesis-room", help="scenario names, comma-separated")
    p.add_argument("--timeout", type=float, default=120.0, help="real seconds per run")
    p.add_argument("--keep", help="directory for the runs (default run/faults/seedS)")
    p.add_argument("--rooms", type=int, default=0,
                   help="add this many generated 5 m rooms (drawn from --seed) to the scenarios")
    p.add_argument("--keep-all", action="store_true",
                   help="keep every run's directory, not only those with a violation")
    p.add_argument("--cores", default="", help="pin the robot and the CPU hogs to these cores "
                   "(taskset -c list, e.g. 0,1)")
    p.add_argument("--only", help="play only these runs of the campaign (e.g. run016,run019), "
                   "with the faults the same --seed, --runs and --nemesis drew for them")
    p.add_argument("--json", action="store_true", help="last stdout line: one JSON object")
    common_arguments(p)
    p.set_defaults(handler=cmd_faults)
