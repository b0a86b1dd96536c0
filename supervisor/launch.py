"""The ``pneurob-supervisor`` entry point: ``estop`` takes the minimal-import path
(``fast_estop.py``), every other command the full tool (``cli.py``)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["estop"]:
        from pneurob.supervisor.fast_estop import main as estop

        return estop(args[1:])
    from pneurob.supervisor.cli import main as full

    return full(args)


if __name__ == "__main__":
    sys.exit(main())
