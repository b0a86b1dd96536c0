"""``pneurob``: the operator's tools (move, echo, keys, record, view, snapshot) and the agents'
stand-alone commands."""

from __future__ import annotations

import argparse
import importlib
import sys

from pneurob.cli.client import run_handler
from pneurob.cli.operator import register as register_operator
from pneurob.cli.recording import register as register_recording
from pneurob.cli.snapshot import register as register_snapshot
from pneurob.cli.view import register as register_view

# Agent command groups register themselves if their module is present.
_AGENT_CLIS = ("pneurob.agents.sonar.cli", "pneurob.agents.camera.cli", "pneurob.agents.planner.cli")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pneurob", description="pneurob robot tools")
    sub = parser.add_subparsers(dest="command", required=True)
    register_operator(sub)
    register_recording(sub)
    register_view(sub)
    register_snapshot(sub)
    for module_name in _AGENT_CLIS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler = getattr(args, "handler", None) or args.func
    return run_handler("pneurob", handler, args)


if __name__ == "__main__":
    sys.exit(main())
