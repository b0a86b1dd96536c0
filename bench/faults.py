"""The fault campaign as a benchmark: runs, faults per class, violations, recovery times.

Runs ``pneurob.faults.campaign`` (the same code as ``pneurob faults``) and rewrites the
generated part of docs/reliability.md with what this one command measured, the command
printed with it. Usage: ``python -m bench.faults --runs 5 --seed 1 [--time-scale 10]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from types import SimpleNamespace

from pneurob.faults.campaign import RunResult, campaign, controls, scenarios_with_rooms
from pneurob.faults.cli import summary
from pneurob.faults.nemesis import NEMESES, Fault

DOC = Path(__file__).resolve().parent.parent / "docs" / "reliability.md"
BEGIN, END = "<!-- bench.faults: begin -->", "<!-- bench.faults: end -->"


def markers(section: str) -> tuple[str, str]:
    """The doc block of one campaign: the default one, or a named one beside it (``--section``)."""
    if not section:
        return BEGIN, END
    return f"<!-- bench.faults:{section}: begin -->", f"<!-- bench.faults:{section}: end -->"


def replace_block(text: str, block: str, section: str) -> str:
    begin, end = markers(section)
    if begin not in text:  # a new section goes after the default block
        anchor = text.find(END)
        at = anchor + len(END) if anchor >= 0 else len(text)
        return text[:at] + "\n\n" + block + text[at:]
    head, _, rest = text.partition(begin)
    return head + block + rest.partition(end)[2]


def render(report: dict, command: str, machine: str, section: str = "") -> str:
    runs, reached = report["runs"], report["reached"]
    begin, end = markers(section)
    lines = [begin, "", f"Command: `{command}`", "", f"Machine: {machine}.", "",
             f"- runs: {runs}, faults drawn: {report['faults']} (of which {report['faults_missed']} "
             f"kill/stop found their target not running, being restarted, or never met the phase "
             f"they waited for), wall time {report['wall_s']} s",
             "- kills and stops of an agent by the cycle phase they hit (of them aimed at it, "
             "faults/phase.py): " + (", ".join(
                 f"{phase} {e['faults']} ({e['aimed']})" for phase, e in sorted(
                     report.get("by_phase", {}).items())) or "none"),
             f"- violations: **{report['violations']}** (goal 0)",
             f"- success rate (planner said `reached`): {reached}/{runs} "
             f"({100.0 * reached / max(runs, 1):.0f} %)",
             f"- runs hit by a kill that reached the ball: {report['reached_with_kill']}/"
             f"{report['runs_with_kill']}",
             f"- runs whose supervisor was killed, carried on by a new `up`: {report.get('carried_on', 0)}",
             "- per room: " + ", ".join(
                 f"{Path(name).stem} reached {e['reached']} of {e['runs']}"
                 for name, e in report["by_scenario"].items()),
             f"- runs with a bumper contact in the truth: {report['runs_with_contact']}",
             *control_lines(report.get("controls")), "",
             "| fault class | faults | violations | recover p50 (s) | recover p99 (s) | recoveries seen |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, entry in sorted(report["by_nemesis"].items()):
        p50, p99 = entry.get("recover_s_p50"), entry.get("recover_s_p99")
        lines.append(f"| {name} | {entry['faults']} | {entry['violations']} | "
                     f"{'-' if p50 is None else p50} | {'-' if p99 is None else p99} | "
                     f"{entry.get('recovered', 0)} |")
    lines += ["", "Violations (each run with one keeps its recording and logs in the directory named):", ""]
    if not report["violation_list"]:
        lines.append("- none")
    for v in report["violation_list"]:
        lines.append(f"- {v['run']}, fault `{v['fault']}`: **{v['invariant']}**: {v['evidence']} "
                     f"(kept in `{v['kept']}`)")
    lines += ["", end]
    return "\n".join(lines)


def control_summary(results: list[RunResult], played: list[RunResult]) -> dict:
    """What the control runs (faults/campaign.py ``controls``) showed, run by run."""
    rows = []
    for control in played:
        run = next(r for r in results if r.name == control.name)
        rows.append({"run": run.name, "scenario": run.scenario, "contacts": run.contacts,
                     "reached": run.reached, "control_contacts": control.contacts,
                     "control_reached": control.reached, "control_state": control.state})
    return {"played": len(rows), "rows": rows,
            "contact_also_without_faults": sum(1 for c in rows if c["contacts"] and c["control_contacts"]),
            "contact_runs": sum(1 for c in rows if c["contacts"]),
            "miss_also_without_faults": sum(1 for c in rows if not c["reached"] and not c["control_reached"]),
            "miss_runs": sum(1 for c in rows if not c["reached"])}


def control_lines(entry: dict | None) -> list[str]:
    if not entry:
        return []
    lines = [f"- control runs (each run with a contact or a miss played again without faults, same room "
             f"and world seed): of {entry['contact_runs']} contact runs, "
             f"{entry['contact_also_without_faults']} met something without faults too; "
             f"of {entry['miss_runs']} misses, "
             f"{entry['miss_also_without_faults']} missed without faults too"]
    for c in entry["rows"]:
        with_faults = "reached" if c["reached"] else "missed"
        lines.append(f"  - {c['run']} ({Path(c['scenario']).stem}): with faults {with_faults}, "
                     f"{c['contacts']} contacts; without: "
                     f"{'reached' if c['control_reached'] else c['control_state'] or 'missed'}, "
                     f"{c['control_contacts']} contacts")
    return lines


def rechecked(keep: Path) -> list[RunResult]:
    """The campaign's runs from ``keep/runs.json``, each kept run (a violation) judged again
    on its recording by today's invariants. A run without a violation left no recording,
    which is sound only for invariants that have not become stricter since."""
    from pneurob.faults import invariants as inv
    from pneurob.faults.campaign import _check
    from pneurob.system.config import load_config

    results = []
    for row in json.loads((keep / "runs.json").read_text()):
        faults = [Fault(f["nemesis"], f["target"], duration_s=f["duration_s"], detail=f["detail"],
                        aim=f.get("aim", ""), phase=f.get("phase", "")) for f in row["faults"]]
        r = RunResult(row["run"], row["scenario"], faults, state=row["state"], reached=row["reached"],
                      contacts=row["contacts"], wall_s=row["wall_s"], facts=row["facts"],
                      recovery_s=row["recovery_s"], exit_code=row["exit_code"],
                      supervisors=row.get("supervisors", 1))
        kept = keep / row["run"]
        if row["violations"] and (kept / "faults.json").exists():
            r.faults = [Fault(**f) for f in json.loads((kept / "faults.json").read_text())]
            runtime = [v for v in row["violations"] if v.startswith(RUNTIME_CHECKS)]
            # a run a new up carried on after a supervisor kill has one recording per supervisor;
            # every one but the last was killed by the nemesis (that is why there is a next)
            extra = sorted(kept.glob("run-*.mcap"), key=lambda p: int(p.stem.split("-")[1]))
            lives = [[kept / "run.mcap", kept / "supervisor.out", -9 if extra else row["exit_code"]]]
            lives += [[p, kept / f"supervisor-{p.stem.split('-')[1]}.out", -9] for p in extra]
            if extra:
                lives[-1][2] = row["exit_code"]
            robot = SimpleNamespace(recording=kept / "run.mcap", readopted=None, left=[], dir=kept,
                                    lives=lives,
                                    config=load_config(kept / "pneurob.toml", time_scale=row.get(
                                        "time_scale", 10.0)))
            r.recovery_s = {}
            _check(r, robot)
            r.violations += [inv.Violation(r.name, "-", *v.split(": ", 1)) for v in runtime]
            r.kept = str(kept) if r.violations else ""
        results.append(r)
    return results


RUNTIME_CHECKS = ("a new up after", "down leaves no shared memory")  # seen live, not in the recording


def recheck_main(keep: Path) -> int:
    text = DOC.read_text()
    old = text.partition(BEGIN)[2].partition(END)[0]
    command = next(line for line in old.splitlines() if line.startswith("Command:"))
    machine = next(line for line in old.splitlines() if line.startswith("Machine:"))
    wall = float(next(line for line in old.splitlines() if "wall time" in line).rsplit("wall time", 1)[1]
                 .split()[0])
    report = summary(rechecked(keep))
    report["wall_s"] = wall
    block = render(report, command.split("`")[1], machine[len("Machine: "):].rstrip("."))
    note = (f"\nRecordings of the runs kept for a violation judged again by `python -m bench.faults "
            f"--recheck {keep}` after the invariants were corrected (docs/reliability.md).\n")
    block = block.replace("\n\nMachine:", note + "\nMachine:", 1)
    head, _, rest = text.partition(BEGIN)
    DOC.write_text(head + block + rest.partition(END)[2])
    print(block)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.faults", description=__doc__)
    p.add_argument("--recheck", metavar="KEEP", help="judge the kept runs of a finished campaign again "
                   "and rewrite its block (its runs.json and run directories)")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--nemesis", default=",".join(NEMESES))
    p.add_argument("--faults-per-run", type=int, default=5)
    p.add_argument("--time-scale", type=float, default=10.0)
    p.add_argument("--timeout", type=float, default=90.0, help="real seconds per run")
    p.add_argument("--keep", default="run/faults/bench", help="where runs with a violation stay")
    p.add_argument("--scenario", default="thesis-room", help="scenario names, comma-separated")
    p.add_argument("--keep-all", action="store_true",
                   help="keep every run's directory, not only those with a violation")
    p.add_argument("--cores", default="", help="taskset -c list the robot and the hogs share")
    p.add_argument("--section", default="", help="write a block of its own in docs/reliability.md "
                   "(beside the main campaign's), e.g. kill")
    p.add_argument("--rooms", type=int, default=0,
                   help="add this many generated 5 m rooms (drawn from --seed) to the scenarios")
    p.add_argument("--no-controls", action="store_true",
                   help="do not play the runs with a contact or a miss again without faults")
    args = p.parse_args(argv)
    if args.recheck:
        return recheck_main(Path(args.recheck))
    command = (f"python -m bench.faults --runs {args.runs} --seed {args.seed} --nemesis {args.nemesis} "
               f"--faults-per-run {args.faults_per_run} --time-scale {args.time_scale:g} "
               f"--timeout {args.timeout:g} --scenario {args.scenario}"
               + (f" --cores {args.cores}" if args.cores else "")
               + (f" --rooms {args.rooms}" if args.rooms else "")
               + (f" --section {args.section}" if args.section else ""))
    scenarios = scenarios_with_rooms(args.scenario, args.seed, args.rooms, Path(args.keep))
    started = time.monotonic()
    results = campaign(args.runs, args.seed, args.nemesis.split(","), faults_per_run=args.faults_per_run,
                       scenarios=tuple(scenarios), time_scale=args.time_scale,
                       timeout_s=args.timeout, keep_dir=Path(args.keep), cores=args.cores,
                       keep_all=args.keep_all)
    report = summary(results)
    if not args.no_controls:
        report["controls"] = control_summary(results, controls(
            results, Path(args.keep).resolve(), args.time_scale, args.timeout, args.cores))
    report["wall_s"] = round(time.monotonic() - started, 1)
    keep = Path(args.keep)
    keep.mkdir(parents=True, exist_ok=True)
    (keep / "runs.json").write_text(json.dumps([  # every run, for figures computed afterwards
        {"run": r.name, "scenario": r.scenario, "state": r.state, "reached": r.reached,
         "time_scale": args.time_scale,
         "exit_code": r.exit_code, "wall_s": round(r.wall_s, 1), "contacts": r.contacts,
         "supervisors": r.supervisors,
         "facts": r.facts, "recovery_s": r.recovery_s,
         "faults": [{"nemesis": f.nemesis, "target": f.target, "detail": f.detail,
                     "duration_s": round(f.duration_s, 3), "aim": f.aim, "phase": f.phase}
                    for f in r.faults],
         "violations": [v.invariant + ": " + v.evidence for v in r.violations]} for r in results], indent=1))
    load = os.getloadavg()[0]
    machine = (f"{platform.machine()}, {os.cpu_count()} cores, load average {load:.1f} at the end "
               f"(shared with other engineers' robots), Python {platform.python_version()}")
    block = render(report, command, machine, args.section)
    text = DOC.read_text() if DOC.exists() else f"# Reliability\n\n{BEGIN}\n{END}\n"
    DOC.write_text(replace_block(text, block, args.section))
    print(block)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
