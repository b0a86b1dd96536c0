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

# The agents' own tools. One convention for every command of pneurob and pneurob-supervisor:
# each sub-command sets ``handler`` (args -> exit code) and takes the common options
# (--config, --robot-id, --port, --time-scale); run_handler turns a ConfigError into one
# line and exit code 2.
_AGENT_CLIS = ("pneurob.agents.sonar.cli", "pneurob.agents.camera.cli", "pneurob.agents.planner.cli",
               "pneurob.faults.cli")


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
    return run_handler("pneurob", args.handler, args)


if __name__ == "__main__":
    sys.exit(main())
