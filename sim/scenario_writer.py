"""Scenarios back to TOML, in the hand-written format ``sim.scenario`` reads (docs/scenarios.md).

Generated rooms are written out so that a failed benchmark room can be opened, run alone and
edited by hand. Only keys that differ from the loader's defaults are written.
"""

from __future__ import annotations

import math

import tomli_w

from .scenario import Scenario


def _r(v: float) -> float:
    return round(float(v), 4)


def scenario_table(scenario: Scenario) -> dict:
    s = scenario
    data: dict = {"name": s.name}
    if s.description:
        data["description"] = s.description
    if s.light != 1.0:
        data["light"] = s.light
    if s.temperature_k != 293.0:
        data["temperature_k"] = s.temperature_k
    data["room"] = {"width": _r(s.width), "height": _r(s.height)}
    data["robot"] = {"x": _r(s.start.x), "y": _r(s.start.y),
                     "theta_deg": _r(math.degrees(s.start.theta))}
    data["ball"] = {"x": _r(s.ball.x), "y": _r(s.ball.y), "radius": _r(s.ball.radius)}
    if s.walls:
        data["walls"] = [{"x0": _r(w.x0), "y0": _r(w.y0), "x1": _r(w.x1), "y1": _r(w.y1),
                          "thickness": _r(w.thickness), "height": _r(w.height)} for w in s.walls]
    if s.polygons:
        data["polygons"] = [{"points": [[_r(x), _r(y)] for x, y in p.points],
                             "height": _r(p.height)} for p in s.polygons]
    if s.circles:
        data["circles"] = [{"x": _r(c.x), "y": _r(c.y), "radius": _r(c.radius),
                            "height": _r(c.height)} for c in s.circles]
    moves = []
    for m in s.ball_moves:
        item = {"x": _r(m.x), "y": _r(m.y)}
        if m.at_s is not None:
            item["at_s"] = _r(m.at_s)
        if m.within_m is not None:
            item["within_m"] = _r(m.within_m)
        if m.delay_s:
            item["delay_s"] = _r(m.delay_s)
        moves.append(item)
    if moves:
        data["ball_moves"] = moves
    return data


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return tomli_w.dumps({"v": v})[4:].strip()
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as a TOML value")


def scenario_toml(scenario: Scenario, comment: str = "") -> str:
    """The scenario as TOML text laid out as the hand-written files are (scalars, then the
    [room], [robot], [ball] tables, then one [[walls]] / [[polygons]] / ... table per item),
    with an optional leading comment."""
    data = scenario_table(scenario)
    out = [f"# {line}" for line in comment.splitlines()] if comment else []
    tables, arrays = {}, {}
    for key, value in data.items():
        if isinstance(value, dict):
            tables[key] = value
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            arrays[key] = value
        else:
            out.append(f"{key} = {_value(value)}")
    for key, table in tables.items():
        out += ["", f"[{key}]"] + [f"{k} = {_value(v)}" for k, v in table.items()]
    for key, items in arrays.items():
        for item in items:
            out += ["", f"[[{key}]]"] + [f"{k} = {_value(v)}" for k, v in item.items()]
    return "\n".join(out) + "\n"
