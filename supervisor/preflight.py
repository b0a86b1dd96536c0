"""Check each agent's configuration before any process starts.

A value an agent would refuse at start-up (a fusion rule file with an unknown term, say)
would otherwise show only as
"agent exited with code 4" and a line in its stderr file. Here it becomes the one-line
error of ``pneurob-supervisor up``, naming the key.
"""

from __future__ import annotations

from typing import Any


def preflight(config: Any, agents: set[str]) -> str | None:
    """The first configuration problem of an enabled agent, or None."""
    # every table's own rules were checked when the configuration loaded; what is left is
    # what only the agent's code can tell (fusion's rule files)
    checks = {"fusion": lambda: _fusion(config)}
    for name, check in checks.items():
        if name not in agents:
            continue
        try:
            check()
        except Exception as exc:  # each agent has its own error type; all are config errors here
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            return f"[{name}]: {text}"
    return None


def _fusion(config: Any) -> None:
    from pneurob.agents.fusion.fusion import Fusion

    Fusion(config.fusion)  # loads and validates the four rule bases
