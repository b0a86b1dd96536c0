"""Short-lived bus clients for the command-line tools."""

from __future__ import annotations

import sys
from typing import Any

import msgspec

from pneurob.blackboard.bus import Bus
from pneurob.blackboard.config import ConfigError


class NoSupervisorError(RuntimeError):
    """Nothing is listening on the configured port."""


def connect(config: Any, timeout_s: float = 2.0) -> Bus:
    bus_config = msgspec.structs.replace(config.bus, connect_timeout_s=timeout_s)
    try:
        return Bus(bus_config, mode="client")
    except ConnectionError:
        raise NoSupervisorError(
            f"no pneurob supervisor is running for robot {config.bus.robot_id!r} on "
            f"tcp/{config.bus.host}:{config.bus.port} (start one with: pneurob-supervisor up)"
        ) from None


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
