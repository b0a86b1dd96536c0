"""The shipped Foxglove layout: regenerated from viz/layout.py, and every topic and field it
names is one the view and the recordings really carry."""

from __future__ import annotations

import json
import re
from pathlib import Path

from pneurob.viz.layout import layout_json
from pneurob.viz.messages import schema_bytes
from pneurob.viz.translate import VIZ_TOPICS

LAYOUT = Path(__file__).parent.parent / "docs" / "foxglove-layout.json"


def test_docs_layout_is_the_generated_one():
    assert LAYOUT.read_text() == layout_json(), \
        "regenerate: python -m pneurob.viz.layout docs/foxglove-layout.json"


def _strings(node):
    if isinstance(node, dict):
        for key, value in node.items():
            yield key
            yield from _strings(value)
    elif isinstance(node, list):
        for value in node:
            yield from _strings(value)
    elif isinstance(node, str):
        yield node


def test_every_path_in_the_layout_exists():
    layout = json.loads(LAYOUT.read_text())
    panels = [s for s in _strings(layout) if s in ("Image", "ThreeDee", "Table", "Plot",
                                                    "StateTransitions", "Indicator")]
    assert len(set(panels)) == 6  # video, map, tables, plots, behaviour, e-stop
    paths = {s for s in _strings(layout) if s.startswith("/")}
    assert paths
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in VIZ_TOPICS, path
        if field:
            schema = json.loads(schema_bytes(VIZ_TOPICS[topic]))
            definition = schema["$defs"][schema["$ref"].rsplit("/", 1)[-1]] if "$ref" in schema else schema
            assert re.fullmatch(r"\w+", field) and field in definition["properties"], path
    for needed in ("/viz/camera", "/viz/map", "/viz/scene", "/viz/readings.rows",
                   "/viz/fused.target_distance", "/viz/fused.target_sigma_distance",
                   "/viz/behaviour.behaviour"):
        assert needed in paths, needed
