"""The composition root: the one ``Config`` of the whole system, composed from the registry.

The blackboard's own tables (bus, clock, log, robot), the supervisor's, and one table per
agent manifest (``agents/registry.py``), in that order. Nothing below this module composes
anything; every process and tool loads its configuration here.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pneurob.agents.registry import registry
from pneurob.blackboard import config as machinery
from pneurob.blackboard.config import BusConfig, ClockConfig, ConfigError, LogConfig, TableSpec
from pneurob.blackboard.robot import RobotGeometry
from pneurob.supervisor.config import SupervisorConfig

__all__ = ["Config", "ConfigError", "config_from_args", "config_from_dict", "load_config",
           "to_toml"]


def _tables() -> dict[str, TableSpec]:
    tables: dict[str, TableSpec] = {
        "bus": (BusConfig, BusConfig), "clock": (ClockConfig, ClockConfig),
        "supervisor": (SupervisorConfig, SupervisorConfig),
        "robot": (RobotGeometry, RobotGeometry), "log": (LogConfig, LogConfig)}
    for manifest in registry().values():
        if manifest.config is not None and manifest.config_type is not None:
            tables[manifest.config] = (manifest.config_type, manifest.default_table)
    return tables


Config: Any = machinery.compose("Config", _tables())


def config_from_dict(data: dict, source: str = "pneurob.toml") -> Any:
    """``data`` overlaid on the defaults, every table checked (ConfigError on a fault)."""
    return machinery.config_from_dict(data, Config, source)


def load_config(path: str | Path | None = None, *, robot_id: str | None = None,
                port: int | None = None, time_scale: float | None = None) -> Any:
    """The default configuration, overlaid by a user file, then by command-line overrides."""
    return machinery.load_config(Config, path, robot_id=robot_id, port=port,
                                 time_scale=time_scale)


def config_from_args(args: argparse.Namespace) -> Any:
    """The configuration the common options (blackboard.agent.common_arguments) select."""
    return load_config(args.config, robot_id=args.robot_id, port=args.port,
                       time_scale=args.time_scale)


def to_toml(config: Any) -> str:
    return machinery.to_toml(config)
