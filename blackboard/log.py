"""structlog set-up: JSON lines per agent, readable console output on a terminal.

Every line carries the agent name and pid; bus helpers add the key. The JSON file is
``<log_dir>/<agent>.jsonl`` so that one agent's history can be read alone after a run.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import structlog

_configured = False


def setup_logging(agent: str, log_dir: str | None = None, level: str = "info",
                  robot_id: str | None = None) -> None:
    """Configure structlog once per process; every record names the agent, pid and robot."""
    global _configured
    numeric = logging.getLevelName(level.upper())
    if not isinstance(numeric, int):
        numeric = logging.INFO
    handlers: list[logging.Handler] = []
    stream = logging.StreamHandler(sys.stderr)
    console = sys.stderr.isatty()
    stream.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            processor=structlog.dev.ConsoleRenderer(colors=console)
            if console
            else structlog.processors.JSONRenderer(),
            foreign_pre_chain=_shared_processors(),
        )
    )
    handlers.append(stream)
    if log_dir:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        file_handler = logging.FileHandler(Path(log_dir) / f"{agent}.jsonl")
        file_handler.setFormatter(
            structlog.stdlib.ProcessorFormatter(
                processor=structlog.processors.JSONRenderer(),
                foreign_pre_chain=_shared_processors(),
            )
        )
        handlers.append(file_handler)
    root = logging.getLogger()
    root.handlers = handlers
    root.setLevel(numeric)
    identity: dict[str, object] = {"agent": agent, "pid": os.getpid()}
    if robot_id:
        identity["robot"] = robot_id

    def add_identity(_logger: object, _method: str, event_dict: dict) -> dict:
        # Not contextvars alone: zenoh calls back on its own threads, whose context is empty,
        # and a rejected payload logged there must still say which agent rejected it.
        for key, value in identity.items():
            event_dict.setdefault(key, value)
        return event_dict

    structlog.configure(
        processors=[*_shared_processors(), add_identity,
                    structlog.stdlib.ProcessorFormatter.wrap_for_formatter],
        logger_factory=structlog.stdlib.LoggerFactory(),
        wrapper_class=structlog.stdlib.BoundLogger,
        cache_logger_on_first_use=False,
    )
    structlog.contextvars.clear_contextvars()
    structlog.contextvars.bind_contextvars(agent=agent, pid=os.getpid())
    _configured = True


def _shared_processors() -> list:
    return [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]


def get_logger(**context: object) -> structlog.stdlib.BoundLogger:
    return structlog.get_logger().bind(**context)
