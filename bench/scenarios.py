"""Benchmark of generated rooms: the whole robot in lock-step, faster than real time.

Run: ``python -m bench.scenarios --rooms 100 --seed 1`` (options: ``--mode``, ``--size``,
``--planner``, ``--jobs``, ``--write-docs``; ``--help``). Every run is ``sim.lockstep`` on a
room from ``system.rooms.generate_room``: the same rooms for every mode and planner, so the
table compares like with like. The thesis's two rooms (``thesis-room``, ``narrow-door``) run
in every mode and with every planner too.

Reported per room size, mode and planner: success rate (the planner stopped at the ball,
truly near it), runs with a bumper contact, moves per run, path length over the shortest
path for the robot's footprint (A* on the room grown by the planner's obstacle growth, for
the reached runs), the cycle (robot seconds from the end of a move to the next move
command) and the compute time (fusion + planner, real ms per cycle) at p50 and p99, the wall
time and how much faster than the robot's own time it ran. ``--write-docs`` puts the table
and pictures of typical and failed runs into docs/scenarios.md and docs/scenarios/.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import platform
import re
import sys
import time
import tomllib
from collections import defaultdict
from pathlib import Path

import numpy as np

from pneurob.blackboard.config import ConfigError
from pneurob.sim.scenario import load_scenario
from pneurob.system.config import config_from_dict
from pneurob.system.lockstep import MODES, PLANNERS, LockstepRun
from pneurob.system.rooms import SIZES, generate_room, shortest_path_m

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PICTURES = DOCS / "scenarios"
RESULTS = ROOT / "run" / "bench"
THESIS_ROOMS = ("thesis-room", "narrow-door")
MARK = "<!-- bench:scenarios:{name}:{end} -->"
GOALS = {5.0: 0.98, 10.0: 0.95}


def room_seed(seed: int, index: int) -> int:
    return seed * 100_000 + index


def variant_of(index: int) -> str:
    """Every third room starts with the ball out of the camera's reach."""
    return "hidden" if index % 3 == 2 else "open"


def max_moves(size: float) -> int:
    return 150 if size <= 5 else 400


# --- one run (also in worker processes) ------------------------------------------------------


def overrides_config(settings: tuple[str, ...] | list[str]):
    """The default configuration with ``table.key=value`` settings over it (``--set``), so
    that two settings of the planner are compared on the same rooms from the command line;
    None without settings. A bad setting is a ConfigError naming it."""
    if not settings:
        return None
    data: dict[str, dict] = {}
    for item in settings:
        name, sep, raw = item.partition("=")
        table, dot, key = name.strip().partition(".")
        if not sep or not dot or not table or not key:
            raise ConfigError(f"--set {item!r}: expected table.key=value, e.g. "
                              "planner.sight_line=false")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word: a string
        data.setdefault(table, {})[key] = value
    return config_from_dict(data, source="--set")


def build_run(kind: str, key: str, size: float, mode: str, planner: str, index: int, seed: int,
              runner: type[LockstepRun] = LockstepRun,
              settings: tuple[str, ...] = ()) -> tuple[LockstepRun, dict]:
    """The run the benchmark makes of one task (a generated room, or a shipped one by name),
    and what the table needs to know about the room; bench.trace_room builds the same.
    ``settings``: ``table.key=value`` overrides of the default configuration."""
    if kind == "room":
        room = generate_room(room_seed(seed, index), size, variant_of(index))
        scenario, shortest = room.scenario, room.shortest_m
        variant, in_view = room.variant, room.ball_in_view
    else:
        scenario = load_scenario(key)
        s = scenario.start
        shortest = shortest_path_m(scenario, scenario.ball, (s.x, s.y))
        variant, in_view = "thesis", True
    run = runner(scenario, mode=mode, planner=planner, seed=seed * 7919 + index,
                 max_moves=max_moves(size), shortest_m=shortest,
                 config=overrides_config(settings))
    return run, dict(variant=variant, ball_in_view=in_view)


def _task(args: tuple) -> dict:
    kind, key, size, mode, planner, index, seed, settings = args
    run, room = build_run(kind, key, size, mode, planner, index, seed, settings=settings)
    result = run.run()
    out = result.summary()
    out.update(size=size, index=index, kind=kind, **room,
               cycles=result.cycle_s, compute=result.compute_ms, compute_cpu=result.compute_cpu_ms)
    out["_trace"] = result
    return out


def _warm_up() -> None:
    """Compile every numba kernel before anything is timed (each worker does this once)."""
    scenario = load_scenario("thesis-room")
    for planner in PLANNERS:
        LockstepRun(scenario, planner=planner, max_moves=3).run()


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _warm_up()


# --- aggregation -----------------------------------------------------------------------------


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def aggregate(rows: list[dict]) -> dict:
    n = len(rows)
    reached = [r for r in rows if r["reached"]]
    ratios = [r["path_length_m"] / r["shortest_m"] for r in reached
              if r["shortest_m"] and r["shortest_m"] > 0.05]
    cycles = [c for r in rows for c in r["cycles"]]
    compute = [c for r in rows for c in r["compute"]]
    compute_cpu = [c for r in rows for c in r["compute_cpu"]]
    robot = sum(r["robot_s"] for r in rows)
    wall = sum(r["wall_s"] for r in rows)
    cpu = sum(r["cpu_s"] for r in rows)
    states: dict[str, int] = defaultdict(int)
    for r in rows:
        if not r["reached"]:
            states[r["state"]] += 1
    return {
        "runs": n, "reached": len(reached), "success": len(reached) / n if n else math.nan,
        "contact_runs": sum(1 for r in rows if r["contacts"] > 0),
        "moves_mean": float(np.mean([r["moves"] for r in rows])) if rows else math.nan,
        "moves_p50": pct([r["moves"] for r in rows], 50),
        "path_ratio_p50": pct(ratios, 50), "path_ratio_p90": pct(ratios, 90),
        "cycle_p50": pct(cycles, 50), "cycle_p99": pct(cycles, 99),
        "compute_p50": pct(compute, 50), "compute_p99": pct(compute, 99),
        "compute_cpu_p50": pct(compute_cpu, 50), "compute_cpu_p99": pct(compute_cpu, 99),
        "robot_s": robot, "wall_s": wall, "cpu_s": cpu,
        "speedup": robot / wall if wall > 0 else math.nan,
        "speedup_cpu": robot / cpu if cpu > 0 else math.nan,
        "failures": dict(sorted(states.items(), key=lambda kv: -kv[1])),
    }


def fmt(v: float, spec: str) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def table(groups: dict[tuple, dict], title_key: str) -> list[str]:
    lines = [
        f"| {title_key} | mode | planner | runs | reached | contact runs | moves mean (p50) | "
        "path / shortest p50 (p90) | cycle s p50 / p99 | compute ms p50 / p99 (CPU ms) | "
        "wall s (CPU s) | × real time (per CPU s) | not reached: final state |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (label, mode, planner), a in groups.items():
        fails = ", ".join(f"{k} {v}" for k, v in a["failures"].items()) or "–"
        lines.append(
            f"| {label} | {mode} | {planner} | {a['runs']} | {a['reached']} "
            f"({fmt(100 * a['success'], '.1f')} %) | {a['contact_runs']} | "
            f"{fmt(a['moves_mean'], '.1f')} ({fmt(a['moves_p50'], '.0f')}) | "
            f"{fmt(a['path_ratio_p50'], '.2f')} ({fmt(a['path_ratio_p90'], '.2f')}) | "
            f"{fmt(a['cycle_p50'], '.2f')} / {fmt(a['cycle_p99'], '.2f')} | "
            f"{fmt(a['compute_p50'], '.1f')} / {fmt(a['compute_p99'], '.1f')} "
            f"({fmt(a['compute_cpu_p50'], '.1f')} / {fmt(a['compute_cpu_p99'], '.1f')}) | "
            f"{fmt(a['wall_s'], '.0f')} ({fmt(a['cpu_s'], '.0f')}) | "
            f"{fmt(a['speedup'], '.0f')} ({fmt(a['speedup_cpu'], '.0f')}) | {fails} |")
    return lines


def goal_lines(groups: dict[tuple, dict], thesis: dict[tuple, dict]) -> list[str]:
    out = ["| goal | measured (harmonic planner) | met |", "|---|---|---|"]
    for (label, mode, planner), a in groups.items():
        if planner != "harmonic":
            continue
        size = float(label.split()[0])
        goal = GOALS.get(size)
        if goal is not None:
            out.append(f"| ≥ {100 * goal:.0f} % of {label} reached ({mode}) | "
                       f"{fmt(100 * a['success'], '.1f')} % | "
                       f"{'yes' if a['success'] >= goal else 'no'} |")
        free = 1 - a["contact_runs"] / a["runs"]
        out.append(f"| no contact in ≥ 95 % of runs ({label}, {mode}) | {100 * free:.1f} % | "
                   f"{'yes' if free >= 0.95 else 'no'} |")
        out.append(f"| compute p99 ≤ 100 ms ({label}, {mode}) | {fmt(a['compute_p99'], '.1f')} ms "
                   f"real, {fmt(a['compute_cpu_p99'], '.1f')} ms CPU | "
                   f"{'yes' if a['compute_p99'] <= 100 else 'no'} (real) |")
        if mode == "automatic":
            out.append(f"| cycle ≤ 3 s robot time ({label}, automatic, p50 / p99) | "
                       f"{fmt(a['cycle_p50'], '.2f')} / {fmt(a['cycle_p99'], '.2f')} s | "
                       f"{'yes' if a['cycle_p50'] <= 3 else 'no'} (p50) |")
    for (name, mode, planner), a in thesis.items():
        if planner != "harmonic":
            continue
        ok = a["reached"] == a["runs"] and a["contact_runs"] == 0
        out.append(f"| {name} reached without contact ({mode}) | {a['reached']}/{a['runs']} "
                   f"reached, {a['contact_runs']} with contact | {'yes' if ok else 'no'} |")
    return out


# --- pictures --------------------------------------------------------------------------------


def pictures(rows: list[dict], seed: int, section: str = "main") -> list[str]:
    """One typical run per size (median moves among the reached) and up to three failures,
    harmonic planner, automatic mode first."""
    from bench.scenario_plot import plot_run

    out = []
    for size in sorted({r["size"] for r in rows if r["kind"] == "room"}):
        pool = [r for r in rows if r["kind"] == "room" and r["size"] == size
                and r["planner"] == "harmonic"]
        pool.sort(key=lambda r: MODES.index(r["mode"]))
        ok = [r for r in pool if r["reached"] and r["mode"] == pool[0]["mode"]]
        chosen: list[tuple[str, dict]] = []
        if ok:
            ok.sort(key=lambda r: r["moves"])
            chosen.append(("typical", ok[len(ok) // 2]))
        bad = [r for r in pool if not r["reached"]]
        seen_states: set[str] = set()
        for r in bad:
            if len([c for c in chosen if c[0] == "failed"]) >= 3:
                break
            if r["state"] in seen_states and len(bad) > 3:
                continue
            seen_states.add(r["state"])
            chosen.append(("failed", r))
        contact = [r for r in pool if r["reached"] and r["contacts"] > 0]
        if contact:
            chosen.append(("contact", contact[0]))
        for what, r in chosen:
            room = generate_room(room_seed(seed, r["index"]), size, variant_of(r["index"]))
            name = f"{section}-{int(size)}m-{what}-{r['mode']}-{r['index']}.png"
            reason = "reached" if r["reached"] else f"{r['state']}: {r['detail']}"
            title = (f"{r['scenario']} ({r['variant']}), {r['mode']}, {r['planner']}: "
                     f"{r['moves']} moves, {r['contacts']} contacts, {reason[:160]}")
            plot_run(room.scenario, r["_trace"], PICTURES / name, title)
            out.append(f"![{what} {size:g} m run](scenarios/{name})\n\n*{what}: {title}*\n")
    return out


# --- main ------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m bench.scenarios", description=__doc__.split("\n")[0])
    p.add_argument("--rooms", type=int, default=100, help="generated rooms per size (default 100)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mode", action="append", choices=MODES,
                   help="operation mode (repeatable; default: all three)")
    p.add_argument("--size", action="append", type=float, choices=SIZES,
                   help="room size in m (repeatable; default: 5 and 10)")
    p.add_argument("--planner", action="append", choices=PLANNERS,
                   help="planner (repeatable; default: harmonic, thesis, khatib)")
    p.add_argument("--baseline-modes", action="append", choices=MODES,
                   help="modes the baselines (thesis, khatib) run in (default: every --mode)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--budget-s", type=float, default=0.0,
                   help="stop starting runs after this many wall seconds and report what ran")
    p.add_argument("--no-thesis-rooms", action="store_true")
    p.add_argument("--write-docs", action="store_true",
                   help="write the table and pictures into docs/scenarios.md")
    p.add_argument("--section", default="main",
                   help="which marked section of docs/scenarios.md to replace (default main)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON last")
    p.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                   help="override one configuration value for every run (repeatable), e.g. "
                        "--set planner.sight_line=false")
    args = p.parse_args(argv)
    if args.rooms < 1:
        p.error("--rooms must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    modes = args.mode or list(MODES)
    sizes = args.size or list(SIZES)
    planners = args.planner or list(PLANNERS)
    baseline_modes = args.baseline_modes or modes
    settings = tuple(args.set or ())
    try:
        overrides_config(settings)  # a bad setting stops here, in one line, before any run
    except ConfigError as exc:
        print(f"bench.scenarios: {exc}", file=sys.stderr)
        return 2
    command = "python -m bench.scenarios " + " ".join(sys.argv[1:] if argv is None else argv)
    tasks = []
    combos = [(size, mode, planner) for size in sizes for mode in modes for planner in planners
              if planner == "harmonic" or mode in baseline_modes]
    if not args.no_thesis_rooms:
        for name in THESIS_ROOMS:
            for _size, mode, planner in combos:
                if _size == sizes[0]:
                    tasks.append(("thesis", name, 5.0, mode, planner, 0, args.seed, settings))
    # room by room, so that a run cut short by --budget-s has every combination alike
    for i in range(args.rooms):
        for size, mode, planner in combos:
            tasks.append(("room", f"{size:g} m rooms", size, mode, planner, i, args.seed,
                          settings))
    load0 = os.getloadavg()[0]
    print(f"{len(tasks)} runs, {args.jobs} job(s), load {load0:.1f}", flush=True)
    t0 = time.perf_counter()
    rows: list[dict] = []
    RESULTS.mkdir(parents=True, exist_ok=True)
    dump = RESULTS / f"scenarios-{args.section}-seed{args.seed}.jsonl"
    cut = False
    with dump.open("w") as sink:
        if args.jobs > 1:
            ctx = multiprocessing.get_context("fork")
            with ctx.Pool(args.jobs, initializer=_init_worker) as pool:
                for k, row in enumerate(pool.imap(_task, tasks, chunksize=1)):
                    _keep(rows, row, sink, k, len(tasks), t0)
                    if args.budget_s and time.perf_counter() - t0 > args.budget_s:
                        cut = True
                        break
        else:
            _init_worker()
            for k, task in enumerate(tasks):
                _keep(rows, _task(task), sink, k, len(tasks), t0)
                if args.budget_s and time.perf_counter() - t0 > args.budget_s:
                    cut = True
                    break
    elapsed = time.perf_counter() - t0
    groups: dict[tuple, dict] = {}
    thesis: dict[tuple, dict] = {}
    order = {(m, p): (MODES.index(m), PLANNERS.index(p)) for m in MODES for p in PLANNERS}
    buckets: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        label = f"{r['size']:g} m rooms" if r["kind"] == "room" else r["scenario"]
        buckets[(r["kind"], label, r["mode"], r["planner"])].append(r)
    for kind, label, mode, planner in sorted(buckets, key=lambda k: (k[0], k[1],
                                                                     order[(k[2], k[3])])):
        agg = aggregate(buckets[(kind, label, mode, planner)])
        (groups if kind == "room" else thesis)[(label, mode, planner)] = agg
    load1 = os.getloadavg()[0]
    note = (f" **Cut by --budget-s after {len(rows)} of {len(tasks)} runs** (rooms in order, so "
            "every combination has about the same rooms)." if cut else "")
    lines = [
        f"Command: `{command}` — {len(rows)} runs in {elapsed:.0f} s wall "
        f"({args.jobs} job(s)), Python {platform.python_version()}, {platform.machine()}, "
        f"load average {load0:.1f} at the start and {load1:.1f} at the end (2 cores, shared)."
        + note,
        "",
        *table(groups, "rooms"),
        "",
    ]
    if thesis:
        lines += ["The thesis's rooms (one run each):", "", *table(thesis, "room"), ""]
    lines += ["Goals (issue 9):", "", *goal_lines(groups, thesis), ""]
    text = "\n".join(lines)
    print()
    print(text)
    print(f"per-run results: {dump.relative_to(ROOT)}")
    if args.write_docs:
        pics = pictures(rows, args.seed, args.section)
        _write_docs(text + "\n" + "\n".join(pics), args.section)
        print(f"wrote docs/scenarios.md and {len(pics)} pictures in docs/scenarios/")
    if args.json:
        print(json.dumps({f"{k[0]}|{k[1]}|{k[2]}": v for k, v in {**groups, **thesis}.items()}))
    return 0


def _keep(rows: list[dict], row: dict, sink, k: int, n: int, t0: float) -> None:
    """Keep a finished run and write it to the per-run file at once (a cut run keeps it)."""
    rows.append(row)
    sink.write(json.dumps({key: v for key, v in row.items()
                           if key not in ("_trace", "cycles", "compute", "compute_cpu")}) + "\n")
    sink.flush()
    _progress(k, n, row, t0)


def _progress(k: int, n: int, row: dict, t0: float) -> None:
    if sys.stdout.isatty() or (k + 1) % 5 == 0 or k + 1 == n:
        print(f"[{k + 1}/{n}] {time.perf_counter() - t0:6.0f} s  {row['scenario']} {row['mode']} "
              f"{row['planner']}: {'reached' if row['reached'] else row['state']} in "
              f"{row['moves']} moves", flush=True)


def _write_docs(section: str, name: str) -> None:
    path = DOCS / "scenarios.md"
    begin, end = MARK.format(name=name, end="begin"), MARK.format(name=name, end="end")
    text = path.read_text() if path.exists() else "# Scenarios\n"
    block = f"{begin}\n{section}\n{end}"
    if begin in text and end in text:
        text = re.sub(re.escape(begin) + r".*?" + re.escape(end), lambda _m: block, text,
                      flags=re.S)
    else:
        text += "\n" + block + "\n"
    path.write_text(text)


if __name__ == "__main__":
    sys.exit(main())
