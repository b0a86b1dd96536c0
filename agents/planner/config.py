"""Configuration of the planner agent (the [planner] table of pneurob.toml)."""

from __future__ import annotations

import msgspec


class PlannerConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Every field has a default; cite the thesis section a constant comes from."""

    enabled: bool = True
