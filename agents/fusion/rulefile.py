"""Rule bases as TOML files a user edits without touching code.

Layout of a rule file (see docs/fuzzy.md for a full example)::

    name = "fan"
    aggregation = "sum"          # or "max"
    resolution = 201             # points on each output universe
    include = ["terms.toml"]     # optional: files whose [sets] are shared (relative path)
    rules = [
      "IF temperature IS hot THEN fan IS fast",
      "IF temperature IS cold AND humidity IS low THEN fan IS slow WEIGHT 0.5",
    ]

    [sets.speed]                 # a reusable named term set
    slow = { triangle = [0, 0, 50] }
    fast = { trapezoid = [40, 80, inf, inf] }

    [inputs.temperature]
    universe = [0, 40]
    terms = { cold = { gaussian = [5, 4] }, hot = { piecewise = [[20, 0], [30, 1]] } }

    [outputs.fan]
    universe = [0, 100]
    terms = "speed"              # a set name instead of an inline table

Shapes: ``triangle = [a, b, c]``, ``trapezoid = [a, b, c, d]`` (±inf for open shoulders),
``gaussian = [mean, sigma]``, ``singleton = x``, ``piecewise = [[x, y], ...]``.
Every error is a :class:`FuzzyError` naming the file and the offending entry.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from .fuzzy import (
    FuzzyError,
    FuzzySystem,
    Gaussian,
    Membership,
    PiecewiseLinear,
    Singleton,
    Trapezoid,
    Triangle,
    Variable,
    parse_rule,
)

_TOP_KEYS = {"name", "aggregation", "resolution", "include", "rules", "sets", "inputs", "outputs"}
_SHAPES = ("triangle", "trapezoid", "gaussian", "singleton", "piecewise")


def _numbers(where: str, value: Any, n: int | None) -> list[float]:
    if not isinstance(value, list) or any(
        isinstance(v, bool) or not isinstance(v, int | float) for v in value
    ):
        raise FuzzyError(f"{where}: expected a list of numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise FuzzyError(f"{where}: expected {n} numbers, got {len(value)}")
    if any(math.isnan(v) for v in value):
        raise FuzzyError(f"{where}: NaN is not allowed")
    return [float(v) for v in value]


def membership_from_spec(where: str, spec: Any) -> Membership:
    """Build one membership function from ``{shape = params}``."""
    if not isinstance(spec, dict) or len(spec) != 1:
        raise FuzzyError(f"{where}: a term is one of {{{', '.join(_SHAPES)} = ...}}, got {spec!r}")
    (shape, params), = spec.items()
    try:
        if shape == "triangle":
            return Triangle(*_numbers(f"{where}.triangle", params, 3))
        if shape == "trapezoid":
            return Trapezoid(*_numbers(f"{where}.trapezoid", params, 4))
        if shape == "gaussian":
            return Gaussian(*_numbers(f"{where}.gaussian", params, 2))
        if shape == "singleton":
            return Singleton(_numbers(f"{where}.singleton", [params], 1)[0])
        if shape == "piecewise":
            if not isinstance(params, list) or not all(
                isinstance(p, list) and len(p) == 2 for p in params
            ):
                raise FuzzyError(f"{where}.piecewise: expected [[x, y], ...], got {params!r}")
            pts = [_numbers(f"{where}.piecewise", p, 2) for p in params]
            return PiecewiseLinear(tuple(p[0] for p in pts), tuple(p[1] for p in pts))
    except FuzzyError as e:
        if str(e).startswith(where):
            raise
        raise FuzzyError(f"{where}: {e}") from None
    raise FuzzyError(f"{where}: unknown shape {shape!r}; expected one of {list(_SHAPES)}")


def _term_table(where: str, table: Any) -> dict[str, Membership]:
    if not isinstance(table, dict) or not table:
        raise FuzzyError(f"{where}: expected a non-empty table of terms")
    return {t: membership_from_spec(f"{where}.{t}", spec) for t, spec in table.items()}


def _read(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise FuzzyError(f"rule file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise FuzzyError(f"rule file {str(path)!r} is not valid TOML: {e}") from None
    except UnicodeDecodeError as e:  # found by tests/test_fuzz.py: TOML is UTF-8
        raise FuzzyError(f"rule file {str(path)!r} is not UTF-8 text (byte {e.start})") from None


def load_sets(path: Path, seen: frozenset[Path] = frozenset()) -> dict[str, dict[str, Membership]]:
    """The [sets] of a file and of everything it includes (later definitions win)."""
    path = path.resolve()
    if path in seen:
        raise FuzzyError(f"rule file {str(path)!r} includes itself")
    doc = _read(path)
    return _sets(path, doc, seen | {path})


def _sets(
    path: Path, doc: dict[str, Any], seen: frozenset[Path]
) -> dict[str, dict[str, Membership]]:
    sets: dict[str, dict[str, Membership]] = {}
    include = doc.get("include", [])
    if not isinstance(include, list) or not all(isinstance(i, str) for i in include):
        raise FuzzyError(f"{path.name}: include must be a list of file names")
    for inc in include:
        sets.update(load_sets(path.parent / inc, seen))
    raw = doc.get("sets", {})
    if not isinstance(raw, dict):
        raise FuzzyError(f"{path.name}: [sets] must be a table")
    for sname, table in raw.items():
        sets[sname] = _term_table(f"{path.name}: sets.{sname}", table)
    return sets


def _variables(path: Path, doc: dict[str, Any], key: str, sets: dict) -> list[Variable]:
    raw = doc.get(key)
    if not isinstance(raw, dict) or not raw:
        raise FuzzyError(f"{path.name}: needs a non-empty [{key}] table")
    out = []
    for vname, spec in raw.items():
        where = f"{path.name}: {key}.{vname}"
        if not isinstance(spec, dict):
            raise FuzzyError(f"{where}: expected a table with universe and terms")
        extra = set(spec) - {"universe", "terms"}
        if extra:
            raise FuzzyError(f"{where}: unknown keys {sorted(extra)}")
        if "universe" not in spec or "terms" not in spec:
            raise FuzzyError(f"{where}: needs both universe = [lo, hi] and terms")
        lo, hi = _numbers(f"{where}.universe", spec["universe"], 2)
        terms = spec["terms"]
        if isinstance(terms, str):
            if terms not in sets:
                raise FuzzyError(f"{where}: unknown term set {terms!r}; sets are {sorted(sets)}")
            members = dict(sets[terms])
        else:
            members = _term_table(f"{where}.terms", terms)
        try:
            out.append(Variable(vname, (lo, hi), members))
        except FuzzyError as e:
            raise FuzzyError(f"{path.name}: {e}") from None
    return out


def load_system(path: str | Path, *, aggregation: str | None = None,
                resolution: int | None = None) -> FuzzySystem:
    """Read and validate one rule file; ``aggregation``/``resolution`` override the file's."""
    path = Path(path)
    doc = _read(path)
    extra = set(doc) - _TOP_KEYS
    if extra:
        raise FuzzyError(f"{path.name}: unknown top-level keys {sorted(extra)}; allowed are "
                         f"{sorted(_TOP_KEYS)}")
    sets = _sets(path.resolve(), doc, frozenset({path.resolve()}))
    inputs = _variables(path, doc, "inputs", sets)
    outputs = _variables(path, doc, "outputs", sets)
    rules_raw = doc.get("rules")
    if not isinstance(rules_raw, list) or not rules_raw or not all(
        isinstance(r, str) for r in rules_raw
    ):
        raise FuzzyError(
            f"{path.name}: rules must be a non-empty list of 'IF ... THEN ...' strings"
        )
    rules = []
    for i, text in enumerate(rules_raw, start=1):
        try:
            rules.append(parse_rule(text))
        except FuzzyError as e:
            raise FuzzyError(f"{path.name}: rule {i}: {e}") from None
    agg = aggregation if aggregation is not None else doc.get("aggregation", "sum")
    res = resolution if resolution is not None else doc.get("resolution", 201)
    name = doc.get("name", path.stem)
    try:
        return FuzzySystem(inputs, outputs, rules, aggregation=agg, resolution=res, name=str(name))
    except FuzzyError as e:
        raise FuzzyError(f"{path.name}: {e}") from None
