"""The ``make run`` job: bring the simulated robot up, let it walk, report, bring it down.

With the planner running, the robot seeks the ball on its own; without it (a configuration
that disables the planner) it walks a fixed operator sequence. Either way the true path
from ``sim/truth`` is printed.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time

import msgspec

from pneurob.blackboard.schemas import MoveCommand, MoveResult, PlannerState, Truth
from pneurob.cli.client import connect
from pneurob.system.config import config_from_args

DEFAULT_TIME_SCALE = 5.0  # make run: five times real time, a walk takes a minute or two
TERMINAL = ("reached", "unreachable", "boxed_in")
FIXED_SEQUENCE = ("forward", "forward", "left", "forward", "right", "forward", "backward")


def _args_for(args: argparse.Namespace) -> list[str]:
    out = []
    for flag, value in (("--config", args.config), ("--robot-id", args.robot_id),
                        ("--port", args.port), ("--time-scale", args.time_scale)):
        if value is not None:
            out += [flag, str(value)]
    return out


def run_demo(args: argparse.Namespace) -> int:
    if args.time_scale is None:
        args.time_scale = DEFAULT_TIME_SCALE
    config = config_from_args(args)
    print(f"pneurob: starting the simulated robot (scenario {config.world.scenario}, "
          f"time scale {config.clock.time_scale:g})", flush=True)
    sup = subprocess.Popen([sys.executable, "-m", "pneurob.supervisor.cli", "up", *_args_for(args)])
    try:
        return _drive(args, config, sup)
    finally:
        subprocess.run([sys.executable, "-m", "pneurob.supervisor.cli", "down",
                        *_args_for(args)], check=False, capture_output=True, timeout=60)
        try:
            sup.wait(timeout=30)
        except subprocess.TimeoutExpired:
            sup.kill()
            sup.wait()
        print("pneurob: robot down, no process or shared memory left", flush=True)


def _drive(args: argparse.Namespace, config, sup: subprocess.Popen) -> int:
    deadline = time.monotonic() + 120
    bus = None
    enabled = {name for name, spec in config.supervisor.agents.items() if spec.enabled}
    while time.monotonic() < deadline and sup.poll() is None:
        try:
            bus = connect(config, timeout_s=1.0)
            if enabled <= set(bus.alive_agents(timeout=0.5)):
                break
            bus.close()
            bus = None
        except Exception:
            pass
        time.sleep(0.5)
    if bus is None:
        print("pneurob: the robot did not come up", file=sys.stderr)
        return 1
    truths: list[Truth] = []
    results: list[MoveResult] = []
    states: list[PlannerState] = []
    bus.subscribe("sim/truth", truths.append)
    bus.subscribe("motion/result", results.append)
    bus.subscribe("planner/state", states.append)
    time.sleep(0.5)
    autonomous = "planner" in enabled
    path: list[tuple[float, float, float]] = []
    try:
        if autonomous:
            print("pneurob: the planner is running: the robot seeks the ball on its own", flush=True)
            end = time.monotonic() + args.max_moves * config.robot.move_time_s / \
                config.clock.time_scale * 1.5 + 30
            if truths:
                path.append(_pose(truths[-1]))
            recorded = 0
            while time.monotonic() < end and sup.poll() is None:
                if states and states[-1].state in TERMINAL:
                    break
                if len(results) >= args.max_moves:
                    break
                time.sleep(0.05)
                if len(results) > recorded and truths:
                    recorded = len(results)
                    time.sleep(0.1)  # let the world publish the pose after the move
                    path.append(_pose(truths[-1]))
        else:
            print("pneurob: no planner configured: walking a fixed operator sequence", flush=True)
            for i, move in enumerate(FIXED_SEQUENCE):
                before = len(results)
                bus.publish("operator/move", MoveCommand(seq=i, move=move, source="operator",
                                                         stamp=time.time()))
                wait_end = time.monotonic() + 30
                while len(results) == before and time.monotonic() < wait_end:
                    time.sleep(0.02)
                time.sleep(0.1)
                if truths:
                    path.append(_pose(truths[-1]))
        time.sleep(0.2)
        _report(results, states, truths, path)
        if sup.poll() is not None:
            print(f"pneurob: the supervisor stopped on its own (exit code {sup.returncode}); "
                  "its reason is printed above", flush=True)
            return 1
    finally:
        bus.close()
    return 0


def _pose(t: Truth) -> tuple[float, float, float]:
    return (round(t.robot.x, 3), round(t.robot.y, 3), round(math.degrees(t.robot.theta), 1))


def _report(results, states, truths, path) -> None:
    print("\nmoves:")
    for r in results:
        extra = f" - {r.detail}" if r.detail else ""
        print(f"  {r.source:>8} {r.move:<8} {r.outcome}{extra}")
    print("\ntrue path (x m, y m, heading deg):")
    for p in path:
        print(f"  {p[0]:6.3f} {p[1]:6.3f} {p[2]:7.1f}")
    if truths:
        t = truths[-1]
        d = math.hypot(t.ball.x - t.robot.x, t.ball.y - t.robot.y)
        print(f"\nfinal: robot at ({t.robot.x:.3f}, {t.robot.y:.3f}), "
              f"{d:.2f} m from the ball at ({t.ball.x:.2f}, {t.ball.y:.2f})")
    if states:
        print(f"planner: {states[-1].state} {states[-1].detail}")
    print(msgspec.json.encode({"moves": len(results)}).decode())
