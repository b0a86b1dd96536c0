"""Regenerate the shipped default ``pneurob.toml`` from the configuration schemas."""

from __future__ import annotations

from pathlib import Path

from pneurob.blackboard.config import Config, to_toml

HEADER = (
    "# pneurob default configuration: every key with its default value.\n"
    "# Generated from blackboard/config.py and agents/*/config.py by\n"
    "# `python -m pneurob.blackboard.defaults`. Copy only the keys you change into your own file.\n\n"
)


def render() -> str:
    return HEADER + to_toml(Config())


if __name__ == "__main__":
    Path(__file__).with_name("pneurob.toml").write_text(render())
