"""Foxglove well-known messages as JSON objects, and the schemas they are written with.

The view and the recorder send these JSON-encoded (``message_encoding = "json"``) with
Foxglove's published JSON schemas (``viz/schemas/``, see SOURCE.md there), so a live view and
a recording carry the same bytes and a test can validate both against the same schema. Bytes
fields (image data, grid cells) are base64, as those schemas say.
"""

from __future__ import annotations

import base64
import math
from functools import cache
from importlib import resources
from typing import Any

import msgspec

Json = dict[str, Any]
FOXGLOVE_SCHEMAS = ("foxglove.CompressedImage", "foxglove.Grid", "foxglove.SceneUpdate",
                    "foxglove.FrameTransform")
UINT8 = 1  # foxglove.NumericType
LINE_STRIP, LINE_LIST = 0, 2  # foxglove.LineType


@cache
def schema_bytes(name: str) -> bytes:
    """The JSON schema of a Foxglove type (shipped copy) or of a pneurob viz type."""
    if name in FOXGLOVE_SCHEMAS:
        return (resources.files("pneurob.viz") / "schemas" / f"{name}.json").read_bytes()
    from pneurob.viz.tables import TABLE_SCHEMAS

    return msgspec.json.encode(msgspec.json.schema(TABLE_SCHEMAS[name]))


def time_of(seconds: float) -> Json:
    """Foxglove time {sec, nsec} of a wall-clock time in seconds (>= 0)."""
    ns = max(0, int(round(seconds * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def vec3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Json:
    return {"x": float(x), "y": float(y), "z": float(z)}


def yaw(theta: float) -> Json:
    """Quaternion of a rotation by ``theta`` about +z (counter-clockwise, the robot's angles)."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, theta: float = 0.0) -> Json:
    return {"position": vec3(x, y, z), "orientation": yaw(theta)}


def color(r: float, g: float, b: float, a: float = 1.0) -> Json:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def compressed_image(stamp: float, frame_id: str, jpeg: bytes) -> Json:
    return {"timestamp": time_of(stamp), "frame_id": frame_id, "data": b64(jpeg), "format": "jpeg"}


def frame_transform(stamp: float, parent: str, child: str, x: float, y: float, theta: float,
                    z: float = 0.0, pitch: float = 0.0) -> Json:
    """A planar transform (yaw ``theta``), optionally pitched about the child's y axis."""
    rotation = yaw(theta)
    if pitch:
        # q = q_yaw * q_pitch (pitch about y after the yaw)
        cy, sy = rotation["w"], rotation["z"]
        cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
        rotation = {"x": -sy * sp, "y": cy * sp, "z": sy * cp, "w": cy * cp}
    return {"timestamp": time_of(stamp), "parent_frame_id": parent, "child_frame_id": child,
            "translation": vec3(x, y, z), "rotation": rotation}


def grid(stamp: float, frame_id: str, origin: tuple[float, float], resolution: float,
         columns: int, fields: list[tuple[str, int]], cells: bytes) -> Json:
    """A foxglove.Grid of uint8 fields packed per cell, rows along +y from ``origin``."""
    stride = len(fields)
    return {
        "timestamp": time_of(stamp), "frame_id": frame_id,
        "pose": pose(origin[0], origin[1]),
        "column_count": int(columns),
        "cell_size": {"x": float(resolution), "y": float(resolution)},
        "row_stride": int(columns * stride), "cell_stride": stride,
        "fields": [{"name": name, "offset": offset, "type": kind}
                   for offset, (name, kind) in enumerate(fields)],
        "data": b64(cells),
    }


def _primitives() -> Json:
    return {"arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
            "triangles": [], "texts": [], "models": []}


def entity(stamp: float, frame_id: str, entity_id: str, **primitives: list[Json]) -> Json:
    """A SceneEntity that stays until replaced (lifetime zero), every array present."""
    body = _primitives()
    for kind, items in primitives.items():
        if kind not in body:
            raise ValueError(f"unknown scene primitive {kind!r}")
        body[kind] = items
    return {"timestamp": time_of(stamp), "frame_id": frame_id, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [], **body}


def scene_update(entities: list[Json], deletions: list[Json] | None = None) -> Json:
    return {"deletions": deletions or [], "entities": entities}


def cube(x: float, y: float, z: float, theta: float, size: tuple[float, float, float],
         rgba: Json) -> Json:
    return {"pose": pose(x, y, z, theta), "size": vec3(*size), "color": rgba}


def sphere(x: float, y: float, z: float, diameter: float, rgba: Json) -> Json:
    return {"pose": pose(x, y, z), "size": vec3(diameter, diameter, diameter), "color": rgba}


def disc(x: float, y: float, z: float, radius: float, height: float, rgba: Json) -> Json:
    return {"pose": pose(x, y, z), "size": vec3(2 * radius, 2 * radius, height),
            "bottom_scale": 1.0, "top_scale": 1.0, "color": rgba}


def line(points: list[tuple[float, float, float]], rgba: Json, thickness: float = 0.02,
         kind: int = LINE_STRIP) -> Json:
    return {"type": kind, "pose": pose(), "thickness": float(thickness), "scale_invariant": False,
            "points": [vec3(*p) for p in points], "color": rgba, "colors": [], "indices": []}


def arrow(x: float, y: float, z: float, theta: float, length: float, rgba: Json) -> Json:
    return {"pose": pose(x, y, z, theta), "shaft_length": 0.7 * length,
            "shaft_diameter": 0.04, "head_length": 0.3 * length, "head_diameter": 0.1,
            "color": rgba}


def text(x: float, y: float, z: float, words: str, rgba: Json, size: float = 14.0) -> Json:
    return {"pose": pose(x, y, z), "billboard": True, "font_size": float(size),
            "scale_invariant": True, "color": rgba, "text": words}
