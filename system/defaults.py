"""Regenerate the shipped default ``pneurob.toml`` from the configuration schemas."""

from __future__ import annotations

from pathlib import Path

from pneurob.system.config import Config, to_toml

HEADER = (
    "# pneurob default configuration: every key with its default value.\n"
    "# Generated from the tables the registry composes (system/config.py) by\n"
    "# `python -m pneurob.system.defaults --write`. Copy only the keys you change into your own file.\n\n"
)


def render() -> str:
    return HEADER + to_toml(Config())


def main(argv: list[str] | None = None) -> int:
    """Print the defaults; ``--write`` regenerates the shipped file in the source tree."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m pneurob.system.defaults")
    parser.add_argument("--write", action="store_true",
                        help="rewrite system/pneurob.toml (for developers)")
    args = parser.parse_args(argv)
    if args.write:
        Path(__file__).with_name("pneurob.toml").write_text(render())
    else:
        print(render(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
