"""Configuration of the sonar agent (the [sonar] table of pneurob.toml)."""

from __future__ import annotations

import msgspec


class SonarConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Every field has a default; cite the thesis section a constant comes from."""

    enabled: bool = True
