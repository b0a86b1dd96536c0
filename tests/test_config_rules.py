"""Every table's rules are written on its fields and checked once, when the file loads.

The generated test walks the composed Config: each numeric key gets values outside its
declared range (and NaN for floats), and each must stop the load with one line naming
that key. A numeric key with no declared range fails the walk itself.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator

import msgspec
import msgspec.inspect as mi
import pytest
import tomli_w

from pneurob.blackboard.config import FLOAT_MAX
from pneurob.system.config import Config, ConfigError, config_from_dict, load_config

Path = tuple[str | int, ...]


def _numeric(kind: mi.Type) -> mi.Type | None:
    if isinstance(kind, mi.FloatType | mi.IntType):
        return kind
    if isinstance(kind, mi.UnionType):
        found = [t for t in kind.types if isinstance(t, mi.FloatType | mi.IntType)]
        return found[0] if found else None
    return None


def _walk(kind: mi.Type, value: object, path: Path) -> Iterator[tuple[Path, mi.Type]]:
    numeric = _numeric(kind)
    if numeric is not None:
        yield path, numeric
    elif isinstance(kind, mi.StructType):
        for f in kind.fields:
            yield from _walk(f.type, getattr(value, f.name), (*path, f.name))
    elif isinstance(kind, mi.DictType):
        for key, item in value.items():  # type: ignore[union-attr]
            yield from _walk(kind.value_type, item, (*path, key))
    elif isinstance(kind, mi.ListType) and value:
        yield from _walk(kind.item_type, value[0], (*path, 0))  # type: ignore[index]


def _outside(kind: mi.Type) -> list[object]:
    """Values just outside each declared bound (NaN too for a float)."""
    is_float = isinstance(kind, mi.FloatType)
    step = 1.0 if is_float else 1
    out: list[object] = []
    if kind.gt is not None:
        out.append(kind.gt)
    elif kind.ge is not None:
        out.append(-math.inf if kind.ge == -FLOAT_MAX else kind.ge - step)
    if kind.lt is not None:
        out.append(kind.lt)
    elif kind.le is not None:
        out.append(math.inf if kind.le == FLOAT_MAX else kind.le + step)
    if is_float:
        out.append(math.nan)
    return out


def _dotted(path: Path) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text


NUMERIC = list(_walk(mi.type_info(Config), Config(), ()))
CASES = [(path, bad) for path, kind in NUMERIC for bad in _outside(kind)]


def test_the_walk_finds_every_table() -> None:
    tables = {path[0] for path, _ in NUMERIC}
    assert {"bus", "clock", "supervisor", "robot", "world", "motion", "sonar", "camera",
            "fusion", "planner"} <= tables
    assert ("motion", "moves", "forward", 0, "duration_s") in [p for p, _ in NUMERIC]


@pytest.mark.parametrize("path, kind", NUMERIC, ids=[_dotted(p) for p, _ in NUMERIC])
def test_every_numeric_key_declares_a_range(path: Path, kind: mi.Type) -> None:
    bounds = (kind.gt, kind.ge, kind.lt, kind.le)
    assert any(b is not None for b in bounds), f"{_dotted(path)} has no declared range"
    if isinstance(kind, mi.FloatType):  # finite at least: both ends bounded
        assert (kind.gt, kind.ge) != (None, None) and (kind.lt, kind.le) != (None, None)


@pytest.mark.parametrize("path, bad", CASES, ids=[f"{_dotted(p)}={b}" for p, b in CASES])
def test_a_value_outside_the_range_names_the_key(path: Path, bad: object) -> None:
    data = msgspec.to_builtins(Config())
    target = data
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = bad
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, "test.toml")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"test.toml: {_dotted(path)}: "), message


# The values the review found accepted without a word (issue 12), each with its key.
ISSUE_VALUES = [
    ("motion", "deadman_s", math.inf), ("supervisor", "restart_intensity", -1),
    ("motion", "max_queue", 0), ("motion", "recovery_steps", -1),
    ("supervisor", "unresponsive_s", -1.0), ("supervisor", "backoff_s", -0.1),
    ("world", "physics_hz", 0.0), ("world", "physics_hz", -5.0), ("world", "truth_hz", 0.0),
    ("planner", "rows", -5), ("log", "level", "loud"),
]


@pytest.mark.parametrize("table, key, value", ISSUE_VALUES)
def test_the_reviewed_bad_values_stop_the_load(tmp_path, table, key, value) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps({table: {key: value}}))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert f"{table}.{key}: " in str(info.value)


@pytest.mark.parametrize("text, key", [
    ("[supervisor]\nbackoff_s = 1.0\nbackoff_max_s = 0.5\n", "supervisor.backoff_max_s"),
    ("[sonar]\nmin_range_m = 5.0\nmax_range_m = 4.0\n", "sonar.min_range_m"),
    ("[sonar]\nfire_order = [1, 1]\n", "sonar.fire_order"),
    ("[camera]\nmedian_ksize = 4\n", "camera.median_ksize"),
    ("[camera]\nhue_halfwidth = 30.0\n", "camera.hue_halfwidth"),
    ("[camera]\nsearch_pan_deg = [0.0, 120.0]\n", "camera.search_pan_deg"),
    ("[camera]\nsearch_pan_deg = []\n", "camera.search_pan_deg"),
    ("[[motion.moves.hop]]\nname = \"x\"\nvalves = [1]\nduration_s = 1.0\n", "motion.moves"),
    ("[bus]\nhost = \"10.0.0.1\"\n", "bus.host"),
])
def test_rules_between_fields_name_the_key(tmp_path, text, key) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=rf": {key}: "):
        load_config(path)


@pytest.mark.parametrize("command", [
    ["pneurob.supervisor.cli", "up"],
    ["pneurob.supervisor.cli", "run"],
    ["pneurob.sim.world_process"],
    ["pneurob.agents.motion.process"],
    ["pneurob.agents.camera.process"],
    ["pneurob.cli.main", "sonar", "measure", "--standalone"],
    ["pneurob.cli.main", "camera", "calibrate"],
    ["pneurob.cli.main", "plan", "x.map", "--start", "1,1", "--goal", "2,2"],
    ["pneurob.cli.main", "move", "forward"],
])
def test_up_run_agents_and_tools_stop_with_one_line(tmp_path, command) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[world]\ntruth_hz = 0.0\n")
    out = subprocess.run([sys.executable, "-m", *command, "--config", str(path),
                          "--robot-id", "rulecheck", "--port", "1"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "world.truth_hz: must be >= 0.01" in lines[0], lines
