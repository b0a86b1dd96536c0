"""Configuration of the camera agent (the [camera] table of pneurob.toml)."""

from __future__ import annotations

import msgspec


class CameraConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Every field has a default; cite the thesis section a constant comes from."""

    enabled: bool = True
