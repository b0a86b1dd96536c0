"""Operator commands on a running robot: ``move``, ``echo``, ``keys``.

``move`` is the thesis GUI's buttons: it publishes on ``operator/move`` and waits for the
motion agent's result, so the exit code tells whether the robot really moved.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time

import msgspec

from pneurob.blackboard.agent import common_arguments
from pneurob.blackboard.bus import decode
from pneurob.blackboard.schemas import MOVES, MoveCommand, MoveResult, has_schema
from pneurob.cli.client import OBSERVER, connect, fail
from pneurob.system.config import config_from_args


def cmd_move(args: argparse.Namespace) -> int:
    if args.move not in MOVES:
        return fail(f"pneurob move: unknown move {args.move!r}; use one of {', '.join(MOVES)}", 2)
    if args.count < 1:
        return fail("pneurob move: --count must be at least 1", 2)
    config = config_from_args(args)
    bus = connect(config)
    results: queue.Queue[MoveResult] = queue.Queue()
    try:
        if "motion" not in bus.alive_agents(timeout=1.0):
            return fail("pneurob move: the motion agent is not running")
        motion_lost = threading.Event()
        bus.watch_alive(lambda agent, alive: motion_lost.set()
                        if agent == "motion" and not alive else None)
        bus.subscribe("motion/result", results.put)
        time.sleep(0.1)  # let the subscription reach the router before publishing
        base = int(time.time() * 1000) % 1_000_000_000
        step_time = config.robot.move_time_s / config.clock.time_scale
        for i in range(args.count):
            seq = base + i
            bus.publish("operator/move", MoveCommand(seq=seq, move=args.move, source="operator",
                                                     stamp=time.time()))
            deadline = time.monotonic() + 10 * step_time * (config.motion.recovery_steps + 2) + 5
            while True:
                if motion_lost.is_set():
                    return fail(f"pneurob move: the motion agent went down during move {i + 1}; "
                                "the supervisor drives the valves safe and restarts it")
                try:
                    result = results.get(timeout=min(0.1, max(0.0, deadline - time.monotonic())))
                except queue.Empty:
                    if time.monotonic() >= deadline:
                        return fail(f"pneurob move: no result for move {i + 1} in time")
                    continue
                if result.seq == seq and result.source == "operator":
                    break
            line = f"{args.move} {i + 1}/{args.count}: {result.outcome}"
            if result.detail:
                line += f" ({result.detail})"
            print(line, flush=True)
            if result.outcome in ("refused", "aborted"):
                return 1
        return 0
    finally:
        bus.close()


def _render(key: str, payload: bytes, as_json: bool) -> str | None:
    if not has_schema(key):
        return json.dumps({"key": key, "raw": payload[:200].decode(errors="replace")}) \
            if as_json else f"{key}: <{len(payload)} bytes, no schema>"
    try:
        message = decode(key, payload)
    except (msgspec.ValidationError, msgspec.DecodeError, ValueError) as exc:
        return json.dumps({"key": key, "error": str(exc)}) if as_json \
            else f"{key}: INVALID ({exc})"
    data = msgspec.to_builtins(message)
    if "jpeg" in data:
        data["jpeg"] = f"<{len(message.jpeg)} bytes>"  # type: ignore[attr-defined]
    if as_json:
        return json.dumps(data, separators=(",", ":"))
    return f"{key}: {json.dumps(data)}"


def cmd_echo(args: argparse.Namespace) -> int:
    if not any(ch in args.key for ch in "*$") and not has_schema(args.key):
        from pneurob.agents.registry import published_keys

        print(f"pneurob echo: warning: no schema is registered for {args.key!r}; known keys: "
              f"{', '.join(sorted(published_keys()))}", file=sys.stderr)
    config = config_from_args(args)
    bus = connect(config, identity=OBSERVER)
    lines: queue.Queue[str] = queue.Queue()

    def on_raw(key: str, payload: bytes) -> None:
        text = _render(key, payload, args.json)
        if text is not None:
            lines.put(text)

    try:
        bus.subscribe_raw(args.key, on_raw)
        printed = 0
        deadline = time.monotonic() + args.timeout if args.timeout else None
        while args.count is None or printed < args.count:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return 0 if printed else fail(f"pneurob echo: nothing on {args.key} in time")
            try:
                text = lines.get(timeout=0.2 if remaining is None else min(0.2, remaining))
            except queue.Empty:
                continue
            print(text, flush=True)
            printed += 1
        return 0
    finally:
        bus.close()


def cmd_keys(args: argparse.Namespace) -> int:
    """Every key the registry declares, with its publisher and the rate heard; then strays."""
    from pneurob.agents.registry import published_keys

    config = config_from_args(args)
    bus = connect(config, identity=OBSERVER)
    seen: dict[str, int] = {}
    lock = threading.Lock()

    def on_raw(key: str, _payload: bytes) -> None:
        with lock:
            seen[key] = seen.get(key, 0) + 1

    try:
        agents = bus.alive_agents(timeout=1.0)
        bus.subscribe_raw("**", on_raw)
        time.sleep(args.listen)
    finally:
        bus.close()
    declared = published_keys()
    print("agents: " + (", ".join(agents) if agents else "(none)"))
    print(f"keys heard in {args.listen:g} s:")
    for key, publisher in declared.items():
        print(f"  {key:<24} {publisher:<10} {seen.get(key, 0) / args.listen:7.1f} /s")
    for key in sorted(set(seen) - set(declared)):
        print(f"  {key:<24} {'(undeclared)':<10} {seen[key] / args.listen:7.1f} /s")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    move = sub.add_parser("move", help="an operator move: forward, backward, left, right")
    move.add_argument("move", help="forward | backward | left | right")
    move.add_argument("--count", type=int, default=1)
    move.set_defaults(handler=cmd_move)
    echo = sub.add_parser("echo", help="print what is published on a key (relative to the robot)")
    echo.add_argument("key", help="e.g. sim/truth, motion/*, **")
    echo.add_argument("--count", type=int, default=None)
    echo.add_argument("--json", action="store_true", help="one JSON object per line")
    echo.add_argument("--timeout", type=float, default=None, help="give up after this many s")
    echo.set_defaults(handler=cmd_echo)
    keys = sub.add_parser("keys", help="live agents and every declared key with its rate")
    keys.add_argument("--listen", type=float, default=1.0)
    keys.set_defaults(handler=cmd_keys)
    for p in (move, echo, keys):
        common_arguments(p)
