"""The invariants, checked on one run's recording and the simulator's truth in it.

Each check reads decoded messages (key, source time, message) and the faults applied, and
returns the violations it found, each naming the fault, the invariant and the evidence.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import msgspec

from pneurob.blackboard.recording import Recording
from pneurob.blackboard.replay import source_time
from pneurob.blackboard.robot import SeenResults
from pneurob.blackboard.schemas import schema_for
from pneurob.faults.nemesis import Fault

VALVE_DEADLINE_S = 0.35  # watchdog 0.1 s + the world's enforcement + one truth period (real s)
ESTOP_DEADLINE_S = 0.25  # e-stop request to safe valves, with a truth period of slack (real s)
SIGMA_K = 3.0  # dead reckoning: within k sigma of the slip model, per completed move


@dataclass(frozen=True)
class Violation:
    run: str
    fault: str
    invariant: str
    evidence: str


Timeline = dict[str, list[tuple[float, Any]]]


def timeline(*recordings: Recording) -> Timeline:
    """Decoded messages per key, in source-time order, of one or more recordings of the same
    run (undecodable ones are skipped; a motion result motion sent again after a heartbeat
    gap, or again by the motion of a supervisor that adopted the run, is one move, kept once)."""
    out: Timeline = {}
    seen_results = SeenResults()
    for m in (m for recording in recordings for m in recording.messages):
        try:
            message = msgspec.json.decode(m.data, type=schema_for(m.key))
        except (KeyError, msgspec.ValidationError, msgspec.DecodeError, ValueError):
            continue
        if m.key == "motion/result" and not seen_results.first_time(message):
            continue
        out.setdefault(m.key, []).append((source_time(m, message), message))
    for items in out.values():
        items.sort(key=lambda item: item[0])
    return out


def _between(items: Iterable[tuple[float, Any]], start: float, end: float) -> list[tuple[float, Any]]:
    return [(t, m) for t, m in items if start <= t <= end]


def valves_safe_after_motion_faults(run: str, tl: Timeline, faults: list[Fault],
                                    deadman_s: float) -> list[Violation]:
    """After motion dies or stops (or the supervisor does, or motion's link goes silent), no
    valve stays open past the deadline: the first truth samples after it show every valve closed."""
    out = []
    truth = tl.get("sim/truth", [])
    for f in faults:
        if (f.nemesis == "link" and f.target == "motion" and f.detail in ("drop", "cut")
                or f.nemesis == "router"):
            # motion hears no heartbeat through a silent link: its deadman must close the valves
            deadline = deadman_s + VALVE_DEADLINE_S
            if f.ended_at and f.ended_at < f.at + deadline + 0.12:
                continue  # restored before the deadman was due
        elif f.pid is None or f.nemesis not in ("kill", "stop") or f.target not in ("motion", "supervisor"):
            continue
        else:
            deadline = VALVE_DEADLINE_S if f.target == "motion" else deadman_s + VALVE_DEADLINE_S
            if f.nemesis == "stop" and f.ended_at and f.ended_at < f.at + deadline + 0.12:
                continue  # continued (SIGCONT) before the deadline: it may walk again by then
        window = _between(truth, f.at + deadline, f.at + deadline + 0.12)
        open_ = [(round(t - f.at, 3), m.valves) for t, m in window if any(m.valves)]
        if open_:
            out.append(Violation(run, f.describe(), "valves safe after a motion/supervisor fault",
                                 f"valves open {open_[0][0]} s after the fault: {open_[0][1]}"))
    return out


def estop_holds(run: str, tl: Timeline, faults: list[Fault]) -> list[Violation]:
    """While the e-stop is latched no valve opens, whatever else happens."""
    out = []
    truth = tl.get("sim/truth", [])
    for f in faults:
        if f.nemesis != "estop" or not f.ended_at:
            continue
        # one latch: the release of an overlapping e-stop fault releases this one too
        released = min(g.ended_at for g in faults if g.nemesis == "estop" and g.ended_at > f.at)
        window = _between(truth, f.at + ESTOP_DEADLINE_S, released)
        open_ = [(round(t - f.at, 3), m.valves) for t, m in window if any(m.valves)]
        if open_:
            out.append(Violation(run, f.describe(), "no valve opens while the e-stop is latched",
                                 f"valves {open_[0][1]} open {open_[0][0]} s after the e-stop"))
    return out


def _odometry_frame(truth0: Any):
    x0, y0, th0 = truth0.robot.x, truth0.robot.y, truth0.robot.theta
    c, s = math.cos(-th0), math.sin(-th0)

    def to_odometry(pose: Any) -> tuple[float, float, float]:
        dx, dy = pose.x - x0, pose.y - y0
        return c * dx - s * dy, s * dx + c * dy, pose.theta - th0

    return to_odometry


def dead_reckoning(run: str, tl: Timeline, slip_sigma_m: float, slip_sigma_deg: float,
                   faults: list[Fault], slip_mean: tuple[float, float] = (0.0, 0.0)
                   ) -> tuple[list[Violation], dict[str, float]]:
    """The planner's believed pose at the end is within the slip model's bound of the true
    pose (both in the odometry frame the run started in).

    The bound: k sigma of the random slip (sqrt(moves) growth), the slip model's systematic
    part (``slip_mean``: metres along per step and radians per turn; the slider slides on
    after every stroke and motion reports nominal moves) times the moves, and the lever arm
    of the heading error the robot really had when it stepped (each step's length times
    the sine of its heading error, from the truth), so a heading that is itself within its
    bound is not counted twice as a position error."""
    truth, maps = tl.get("sim/truth", []), tl.get("planner/map", [])
    results = [(t, r) for t, r in tl.get("motion/result", []) if r.outcome not in ("refused",)]
    moves = len(results)
    if not truth or not maps:
        return [], {}
    to_odometry = _odometry_frame(truth[0][1])
    at, last = maps[-1]
    true_then = min(truth, key=lambda item: abs(item[0] - at))[1]
    tx, ty, tth = to_odometry(true_then.robot)
    err = math.hypot(last.robot_x - tx, last.robot_y - ty)
    err_deg = abs(math.degrees(math.remainder(last.robot_theta - tth, math.tau)))
    stall_m, stall_deg, stalled = unsensed_stalls(tl, faults)
    along_m, turn_rad = slip_mean
    steps = sum(1 for _, r in results if r.dx)
    turns = sum(1 for _, r in results if r.dtheta)
    lever = _heading_lever(results, maps, truth, to_odometry)
    bound = (SIGMA_K * slip_sigma_m * math.sqrt(max(moves, 1)) + 0.05 + stall_m
             + steps * abs(along_m) + lever)
    bound_deg = (SIGMA_K * slip_sigma_deg * math.sqrt(max(moves, 1)) + 5.0 + stall_deg
                 + turns * math.degrees(abs(turn_rad)))
    facts = {"pose_error_m": round(err, 3), "pose_error_deg": round(err_deg, 2),
             "pose_bound_m": round(bound, 3), "moves": moves, "unsensed_stalls": stalled,
             "heading_lever_m": round(lever, 3)}
    out = []
    if err > bound or err_deg > bound_deg:
        when, jump = _largest_jump(results, maps, truth, to_odometry, heading=err_deg > bound_deg)
        before = [f for f in faults if f.at <= when] if when is not None else []
        culprit = before[-1].describe() if before else (faults[-1].describe() if faults else "none")
        where = f"; the largest jump ({jump}) at the result {when - truth[0][0]:.1f} s into the run" \
            if when is not None else ""
        out.append(Violation(run, culprit, "dead reckoning within the stated uncertainty",
                             f"believed pose off by {err:.3f} m / {err_deg:.1f} deg after {moves} "
                             f"moves (bound {bound:.3f} m / {bound_deg:.1f} deg){where}"))
    return out, facts


def _largest_jump(results, maps, truth, to_odometry, heading: bool) -> tuple[float | None, str]:
    """When the believed pose's error grew most from one move result to the next (judged
    with the belief the planner published after each result and the truth at it), so a
    violation names the fault before that moment rather than the run's last one."""
    errors = []
    for i, (t, _) in enumerate(results):
        until = results[i + 1][0] if i + 1 < len(results) else math.inf
        after = [m for tm, m in maps if t < tm < until]
        if not after:
            continue
        belief = after[-1]
        true = to_odometry(min(truth, key=lambda item: abs(item[0] - t))[1].robot)
        if heading:
            errors.append((t, abs(math.degrees(math.remainder(belief.robot_theta - true[2], math.tau)))))
        else:
            errors.append((t, math.hypot(belief.robot_x - true[0], belief.robot_y - true[1])))
    best, when = 0.0, None
    for (_, a), (t, b) in zip(errors, errors[1:], strict=False):
        if b - a > best:
            best, when = b - a, t
    return when, (f"{best:.1f} deg" if heading else f"{best:.3f} m")


def _heading_lever(results, maps, truth, to_odometry) -> float:
    """Sum over the moves that went somewhere of |length| * |sin(heading error then)|."""
    lever = 0.0
    for t, r in results:
        if not r.dx:
            continue
        believed = [m for tm, m in maps if tm <= t]
        if not believed:
            continue
        true_pose = min(truth, key=lambda item: abs(item[0] - t))[1]
        error = math.remainder(believed[-1].robot_theta - to_odometry(true_pose.robot)[2], math.tau)
        lever += abs(r.dx) * abs(math.sin(error))
    return lever


STEP_M, TURN_DEG = 0.23, 16.0  # one nominal step and turn (thesis ch. 2)


def unsensed_stalls(tl: Timeline, faults: list[Fault]) -> tuple[float, float, int]:
    """What valve lines that did not follow can have hidden from dead reckoning: the nominal
    displacement of every move motion ended while one was stuck (metres, degrees, moves).

    The robot has no sensor of its own motion (thesis Fig. 3: four valve lines and the
    bumper; no encoder, end switch or pressure line), so a slider that does not move while
    its valve is commanded open is invisible to motion; each such move is part of the
    stated uncertainty, not an error of the stack (docs/reliability.md)."""
    # a move that ends up to 2 s (real) after the valve follows again may have started
    # while it did not (a move lasts 2 nominal s, 0.1-0.2 s real at the campaign's scales)
    windows = [(f.at, (f.ended_at or f.at + f.duration_s) + 2.0) for f in faults
               if f.nemesis == "device" and f.detail.startswith("valve-stuck")]
    metres = degrees = 0.0
    count = 0
    for t, r in tl.get("motion/result", []):
        if r.outcome in ("refused",) or not any(a <= t <= b for a, b in windows):
            continue
        count += 1  # V4 stuck turns a turn into a step: each such move can be either
        metres += STEP_M
        degrees += TURN_DEG
    return metres, degrees, count


def _occupied(snapshot: Any) -> set[tuple[int, int]]:
    """Occupied cells of a map snapshot in odometry-frame cell units of its resolution."""
    cells = set()
    data, w = snapshot.occupancy, snapshot.width
    ox = round(snapshot.origin_x / snapshot.resolution)
    oy = round(snapshot.origin_y / snapshot.resolution)
    for index, value in enumerate(data):
        if value > 127:
            cells.add((ox + index % w, oy + index // w))
    return cells


def map_kept_after_planner_restart(run: str, tl: Timeline, faults: list[Fault]) -> list[Violation]:
    """Every obstacle the planner's map held before a planner kill is there after it."""
    out = []
    maps = tl.get("planner/map", [])
    for f in faults:
        if f.nemesis != "kill" or f.target != "planner" or f.pid is None:
            continue
        before = [m for t, m in maps if t < f.at]
        after = [m for t, m in maps if t > f.at]
        if not before or not after or before[-1].resolution != after[0].resolution:
            continue
        # a map re-centred since (the window moved) has dropped what fell off its edge, and
        # its old border (the map's boundary, thesis ch. 6) is no border any more: only cells
        # strictly inside both windows must still be there
        then, now = before[-1], after[0]

        def inside(m: Any, i: int, j: int) -> bool:
            ox, oy = round(m.origin_x / m.resolution), round(m.origin_y / m.resolution)
            return ox < i < ox + m.width - 1 and oy < j < oy + m.height - 1

        lost = {(i, j) for i, j in _occupied(then) - _occupied(now)
                if inside(then, i, j) and inside(now, i, j)}
        if lost:
            out.append(Violation(run, f.describe(), "the map keeps its obstacles across a restart",
                                 f"{len(lost)} occupied cells gone, e.g. {sorted(lost)[:3]}"))
    return out


def contacts(tl: Timeline) -> int:
    """How often the simulated body began pushing into a solid, from the truth's ``pushes``
    counter (a restarted world counts from 0 again). Not motion's bumper events: a stuck
    bumper switch (a device fault) reports presses without any contact. A recording from
    before the counter has only ``contacts``, the kinds touched so far: one, if any."""
    truth = tl.get("sim/truth", [])
    total, last = 0, 0
    for _, m in truth:
        pushes = getattr(m, "pushes", 0)
        total += pushes - last if pushes >= last else pushes
        last = pushes
    if total == 0 and any(m.contacts for _, m in truth):
        return 1
    return total


def no_stale_moves(run: str, tl: Timeline, max_age_s: float) -> list[Violation]:
    """Every move motion started traces back to evidence younger than ``max_age_s``."""
    out = []
    moves = {m.seq: t for t, m in tl.get("planner/move", [])}
    executed: dict[int, float] = {}  # seq -> when its result came
    for t, r in tl.get("motion/result", []):
        if r.source == "planner" and r.outcome != "refused":
            executed.setdefault(r.seq, t)
    states = tl.get("motion/state", [])
    for seq, evidence in moves.items():
        if seq not in executed:
            continue
        # its own moving: between its evidence and its result (a move aborted before its
        # valves opened never moved, and the next move's moving is not this one's)
        moving = [t for t, s in states if s.state == "moving" and evidence <= t <= executed[seq]]
        if not moving:
            continue
        began = moving[0]
        if began - evidence > max_age_s:
            out.append(Violation(run, f"move {seq}", "no move executed on stale data",
                                 f"move {seq} started {began - evidence:.2f} s after its evidence "
                                 f"(limit {max_age_s:.2f} s)"))
    return out


ESCALATION_EXIT = 3  # ``pneurob-supervisor up`` exits 3 when restart intensity is exceeded


def restarts(tl: Timeline) -> list[float]:
    """When agents came back: the first health answer from each new pid of an agent."""
    out = []
    for key, items in tl.items():
        if not key.endswith("/health") or key.startswith("supervisor/"):
            continue
        pids = [h.pid for _, h in items[:1]]
        for t, health in items[1:]:
            if health.pid not in pids:
                pids.append(health.pid)
                out.append(t)
    return sorted(out)


def most_in_window(times: list[float], period: float) -> int:
    """The largest number of ``times`` inside any window of ``period`` seconds."""
    best, start = 0, 0
    for end in range(len(times)):
        while times[end] - times[start] > period:
            start += 1
        best = max(best, end - start + 1)
    return best


def log_restarts(path: Path) -> list[float]:
    """When the supervisor took an agent down to restart it ("agent down" in its JSON log
    lines, wall seconds): the restarts a recording cannot show when the robot escalated
    before the new processes answered."""
    out = []
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return out
    for line in lines:
        if '"agent down"' not in line:
            continue
        try:
            entry = json.loads(line)
            stamp = datetime.fromisoformat(entry["timestamp"].replace("Z", "+00:00")).timestamp()
        except (ValueError, KeyError, TypeError):
            continue
        if entry.get("event") == "agent down":
            out.append(stamp)
    return sorted(out)


def restart_intensity(run: str, tl: Timeline, exit_code: int | None, intensity: int,
                      period_s: float, logged: list[float] | None = None) -> list[Violation]:
    """Escalation exactly as configured: more than ``intensity`` restarts within
    ``period_s`` ends the robot with the escalation exit, fewer never does.

    Restarts are read from the recording (a new pid's first health answer), which lags
    the supervisor's own count by the restart latency, so a count within one of the limit
    is not judged here (tests/test_faults.py checks the exact boundary on a robot)."""
    seen = most_in_window(restarts(tl), period_s)
    if logged:  # the supervisor's own record of what it took down (several at once, say)
        seen = max(seen, most_in_window(logged, period_s))
    if exit_code == ESCALATION_EXIT and seen < intensity:
        return [Violation(run, "restart intensity", "escalation exactly as configured",
                          f"escalated after at most {seen} restarts in {period_s} s "
                          f"(limit: more than {intensity})")]
    if exit_code != ESCALATION_EXIT and seen > intensity + 1:
        return [Violation(run, "restart intensity", "escalation exactly as configured",
                          f"{seen} restarts within {period_s} s did not escalate "
                          f"(limit: more than {intensity}; exit {exit_code})")]
    return []


DEVICE_GRACE_S = 1.0  # after a device fault ends, the agent's pid is still watched this long


def survives_device_faults(run: str, tl: Timeline, faults: list[Fault]) -> list[Violation]:
    """No agent dies of a device fault: the agent facing it answers health from the same
    pid throughout (unless the nemesis itself killed or stopped it meanwhile)."""
    out = []
    for f in faults:
        if f.nemesis != "device" or f.pid is None or not f.ended_at:
            continue
        end = f.ended_at + DEVICE_GRACE_S
        if not _taken_down(f, end, faults):
            died = _new_pid(run, f, tl, end, "no agent dies of a device fault", "the fault")
            out += [died] if died else []
    return out


def _taken_down(f: Fault, end: float, faults: list[Fault]) -> bool:
    """Did the nemesis itself kill or stop ``f``'s agent (or the supervisor) up to ``end``?"""
    return any(g.nemesis in ("kill", "stop") and g.target in (f.target, "supervisor")
               and g.at <= end and (g.ended_at or g.at) >= f.at for g in faults)


def _new_pid(run: str, f: Fault, tl: Timeline, end: float, invariant: str,
             since: str) -> Violation | None:
    """A violation if ``f``'s agent answered health from another pid than ``f.pid`` by ``end``."""
    answers = _between(tl.get(f"{f.target}/health", []), f.at, end)
    others = [(round(t - f.at, 3), h.pid) for t, h in answers if h.pid != f.pid]
    if not others:
        return None
    return Violation(run, f.describe(), invariant, f"{f.target} answered from a new pid "
                     f"{others[0][1]} {others[0][0]} s after {since} (was {f.pid})")


FUZZ_COUNT_S = 2.0  # real seconds after a fuzz window in which the agent's health shows its count
FUZZ_LINK_GAP_S = 1.0  # a health silence this long means the agent was off the router


def survives_fuzz(run: str, tl: Timeline, faults: list[Fault]) -> list[Violation]:
    """No agent dies of a fuzzed input, and every rejection is counted: the agent answers
    health from the same pid throughout, and its ``rejected`` count rose by at least the
    invalid payloads the nemesis sent it (a count is judged only when nothing else took the
    agent down or cut its link meanwhile: a cut link loses payloads, not rejections)."""
    out = []
    for f in faults:
        if f.nemesis != "fuzz" or f.pid is None or not f.ended_at:
            continue
        end = f.ended_at + FUZZ_COUNT_S
        if _taken_down(f, end, faults):
            continue
        died = _new_pid(run, f, tl, end, "no agent dies of a fuzzed input", "the fuzzing began")
        if died:
            out.append(died)
            continue
        health = tl.get(f"{f.target}/health", [])
        if any(g.nemesis in ("router", "link") and g.at <= end and (g.ended_at or g.at) >= f.at
               and (g.nemesis == "router" or g.target == f.target) for g in faults):
            continue
        before = [(t, h.rejected) for t, h in health if t < f.at and h.pid == f.pid]
        after = [h.rejected for t, h in _between(health, f.ended_at, end) if h.pid == f.pid]
        sent = sum(f.sent.values())
        if not before or not after or not sent:
            continue
        # a payload published while the agent's session was not on the router reached no
        # one: its health answers stopped (still reconnecting after an outage that ended
        # just before), so only the pid is judged then
        beats = [before[-1][0]] + [t for t, _ in _between(health, f.at, f.ended_at)] + [f.ended_at]
        if max(b - a for a, b in zip(beats, beats[1:], strict=False)) > FUZZ_LINK_GAP_S:
            continue
        counted = max(after) - before[-1][1]
        if counted < sent:
            out.append(Violation(run, f.describe(), "every fuzzed input is rejected and counted",
                                 f"{f.target} counted {counted} rejections for {sent} invalid payloads "
                                 f"({', '.join(f'{k} {n}' for k, n in sorted(f.sent.items()))})"))
    return out


RECONNECT_S = 20.0  # real seconds an agent gets to come back after its link or device returns
VISCA_FAULTS = ("visca-garbage", "visca-silent")


def _recording_end(tl: Timeline) -> float:
    return max((items[-1][0] for items in tl.values() if items), default=0.0)


def reconnects_after_router_outage(run: str, tl: Timeline, faults: list[Fault],
                                   agents: tuple[str, ...]) -> list[Violation]:
    """After a router outage every agent answers health on the router again (when the run
    went on long enough to see it and nothing else took the agent down meanwhile)."""
    out = []
    end = _recording_end(tl)
    for f in faults:
        if f.nemesis != "router" or not f.ended_at or end < f.ended_at + RECONNECT_S:
            continue
        for agent in agents:
            if any(g.nemesis in ("kill", "stop") and g.target in (agent, "supervisor")
                   and g.at >= f.at for g in faults):
                continue
            if not _between(tl.get(f"{agent}/health", []), f.ended_at, f.ended_at + RECONNECT_S):
                out.append(Violation(run, f.describe(), "every agent reconnects after a router outage",
                                     f"no health answer from {agent} within {RECONNECT_S:.0f} s of the "
                                     "router's return"))
    return out


def camera_recovers(run: str, tl: Timeline, faults: list[Fault]) -> list[Violation]:
    """After VISCA garbage or silence the camera's link is reported working again, and after
    frozen frames it publishes readings again (when the run went on long enough)."""
    out = []
    end = _recording_end(tl)
    for f in faults:
        if f.nemesis != "device" or f.target != "camera" or not f.ended_at:
            continue
        if end < f.ended_at + RECONNECT_S or any(
                g.nemesis in ("kill", "stop") and g.target in ("camera", "supervisor") for g in faults):
            continue
        if camera_back(tl, f) is None:
            out.append(Violation(run, f.describe(), "the camera recovers from a device fault",
                                 f"nothing from the camera within {RECONNECT_S:.0f} s after the fault "
                                 "ended (link_ok state or reading)"))
    return out


def camera_back(tl: Timeline, f: Fault) -> float | None:
    """Seconds from the end of a camera device fault to the camera working again."""
    if f.detail in VISCA_FAULTS:
        items = [(t, s) for t, s in tl.get("camera/state", []) if s.link_ok]
    else:
        items = tl.get("camera/reading", [])
    return next((t - f.ended_at for t, _ in items if f.ended_at < t <= f.ended_at + RECONNECT_S), None)
