"""Short-lived bus clients for the command-line tools."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import msgspec

from pneurob.blackboard.bus import Bus
from pneurob.blackboard.config import ConfigError
from pneurob.blackboard.session import Identity, read_identity


class NoSupervisorError(RuntimeError):
    """Nothing is listening on the configured port."""


OPERATOR = "operator"  # moves, release, down (supervisor/access.py)
OBSERVER = "observer"  # reads everything, may request an e-stop


def identity_for(config: Any, name: str) -> tuple[Identity | None, str]:
    """The per-run credentials ``up`` wrote for ``name``, and where they were looked for."""
    if not config.bus.auth:
        return None, ""
    path = Path(config.bus.credentials_dir).absolute() / config.bus.robot_id / f"{name}.secret"
    try:
        return read_identity(path), str(path)
    except ConnectionError as exc:
        raise NoSupervisorError(str(exc)) from None


def connect(config: Any, timeout_s: float = 2.0, identity: str = OPERATOR) -> Bus:
    """A client session as ``identity`` (operator or observer, supervisor/access.py)."""
    bus_config = msgspec.structs.replace(config.bus, connect_timeout_s=timeout_s)
    credentials, path = identity_for(config, identity)
    try:
        return Bus(bus_config, mode="client", identity=credentials)
    except ConnectionError:
        hint = f"; no {identity} credentials at {path}" if path and credentials is None else ""
        raise NoSupervisorError(
            f"no pneurob supervisor is running for robot {config.bus.robot_id!r} on "
            f"tcp/{config.bus.host}:{config.bus.port} (start one with: pneurob-supervisor up)"
            f"{hint}") from None


def fail(message: str, code: int = 1) -> int:
    print(message, file=sys.stderr)
    return code


def run_handler(prog: str, handler, args) -> int:
    """Run a command handler with the tools' shared exit codes and one-line errors."""
    try:
        return int(handler(args) or 0)
    except ConfigError as exc:
        return fail(f"{prog}: {exc}", 2)
    except NoSupervisorError as exc:
        return fail(f"{prog}: {exc}", 1)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `status | head`: the reader left, nothing to report
        sys.stderr.close()
        return 0
