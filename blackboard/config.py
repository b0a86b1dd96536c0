"""The configuration machinery, and the blackboard's own tables (bus, clock, log).

Every part of the system declares its own table as a msgspec struct with its constraints
written on the fields (``Positive``, ``between(...)``, ``Literal`` ...): one declaration,
checked once when the file loads. This module composes nothing: it receives the tables
(``compose``) from the composition root (``pneurob.system.config``), which reads the agents'
registry. Errors are one line naming the key and the rule (``ConfigError``).
"""

from __future__ import annotations

import re
import sys
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin, get_type_hints

import msgspec

from pneurob.blackboard.session import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_ROBOT_ID, is_loopback

FLOAT_MAX = sys.float_info.max

# Constraint types. Every float carries at least finiteness: msgspec has no finite check, but
# NaN and infinity fail any bound, so each float type is bounded on both sides.
Finite = Annotated[float, msgspec.Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=FLOAT_MAX)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=FLOAT_MAX)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Count = Annotated[int, msgspec.Meta(ge=0)]
AtLeastOne = Annotated[int, msgspec.Meta(ge=1)]


def between(low: float, high: float, *, open_low: bool = False, open_high: bool = False) -> Any:
    """A float within [low, high]; ``open_low``/``open_high`` leave that end out."""
    bounds = {"gt" if open_low else "ge": low, "lt" if open_high else "le": high}
    return Annotated[float, msgspec.Meta(**bounds)]


def int_between(low: int, high: int) -> Any:
    return Annotated[int, msgspec.Meta(ge=low, le=high)]


class ConfigError(ValueError):
    """A configuration problem, phrased as one line naming the key."""


class Table(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Base of every configuration table: unknown keys are errors."""


RobotId = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


class TlsConfig(Table):
    """Mutual TLS for every link (docs/security.md): all five PEM files, or none."""

    ca: str = ""  # the CA that signs both certificates below; each end verifies the other
    router_certificate: str = ""  # the supervisor's router (its name/IP in subjectAltName)
    router_key: str = ""
    client_certificate: str = ""  # agents and tools
    client_key: str = ""

    @property
    def enabled(self) -> bool:
        return bool(self.ca)

    def files(self) -> dict[str, str]:
        return {name: getattr(self, name) for name in self.__struct_fields__}


class BusConfig(Table):
    robot_id: RobotId = DEFAULT_ROBOT_ID  # 1-64 letters, digits, '-' or '_' (key prefix, segments)
    # The supervisor's router listens here. Loopback unless [bus.tls] is configured: a
    # listener another machine can reach must authenticate both ends (docs/security.md).
    host: str = DEFAULT_HOST
    port: int_between(0, 65535) = DEFAULT_PORT
    connect_timeout_s: Positive = 5.0
    # Every session authenticates to the router with per-run credentials that `up` writes
    # under this directory (owner-only files), and the router allows each identity only
    # what its manifest declares (docs/security.md). Off only for tests that play a
    # compromised agent publishing on any key.
    auth: bool = True
    credentials_dir: str = "run/credentials"
    tls: TlsConfig = msgspec.field(default_factory=TlsConfig)

    def __post_init__(self) -> None:
        """Loopback, or mutual TLS with every file present."""
        files = self.tls.files()
        given = [name for name, path in files.items() if path]
        if given and len(given) != len(files):
            missing = ", ".join(f"bus.tls.{n}" for n in files if not files[n])
            raise ValueError(f"tls: mutual TLS needs all five files; missing {missing}")
        for name, path in files.items():
            if path and not Path(path).is_file():
                raise ValueError(f"tls.{name}: no such file: {path}")
        if not is_loopback(self.host) and not self.tls.enabled:
            raise ValueError(f"host: {self.host!r} is not a loopback address: a listener "
                             "beyond this machine needs mutual TLS ([bus.tls], docs/security.md)")


class ClockConfig(Table):
    time_scale: Positive = 1.0  # >1 runs the simulated robot faster than real time


class LogConfig(Table):
    level: Literal["debug", "info", "warning", "error", "critical"] = "info"
    dir: str = "run/logs"


# --- composition and loading ---------------------------------------------------------------

TableSpec = tuple[type, Callable[[], Any]]  # a table's struct type and its default factory


def compose(name: str, tables: Mapping[str, TableSpec]) -> type[Table]:
    """One struct with a field per table, in the given order (the full configuration)."""
    fields = [(key, kind, msgspec.field(default_factory=factory))
              for key, (kind, factory) in tables.items()]
    return msgspec.defstruct(name, fields, bases=(Table,), kw_only=True,
                             forbid_unknown_fields=True, module=__name__)


def merge_tables(base: dict, override: dict) -> dict:
    """Overlay one TOML table on another: sub-tables merge, everything else replaces."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_tables(merged[key], value)
        else:
            merged[key] = value
    return merged


_FINITE = re.compile(r"Expected `float` (?:<=|>=) -?1\.7976931348623157e\+308")
_RANGE = re.compile(r"Expected `(?:float|int)` (?P<rule>(?:<=|>=|<|>) \S+)")


def _phrase(exc: msgspec.ValidationError) -> str:
    """Turn msgspec's message into 'key.path: problem'."""
    text = str(exc)
    match = re.match(r"(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", text)
    msg, path = (match.group("msg"), match.group("path") or "") if match else (text, "")
    unknown = re.match(r"Object contains unknown field `(?P<f>[^`]+)`", msg)
    path = path.lstrip(".")
    if unknown:
        key = f"{path}.{unknown.group('f')}" if path else unknown.group("f")
        return f"unknown key {key!r}"
    msg = _FINITE.sub("must be a finite number", msg)  # our float bound stands for "finite"
    msg = _RANGE.sub(lambda m: f"must be {m.group('rule')}", msg)
    # A table's own cross-field check (its __post_init__) says "key: rule"; msgspec's path
    # stops at the table, so the key joins it.
    own = re.match(r"^(?P<key>[A-Za-z_][\w.\[\]]*): (?P<rule>.*)$", msg)
    if own and path:
        path, msg = f"{path}.{own.group('key')}", own.group("rule")
    return f"{path or '(top level)'}: {msg}"


def _parts(path: str) -> list[str | int]:
    return [name or int(index) for name, index in re.findall(r"\.(\w+)|\[(\d+)\]", path)]


def _bare(kind: Any) -> Any:
    while get_origin(kind) is Annotated:
        kind = get_args(kind)[0]
    return kind


def _type_at(root: type, parts: list[str | int]) -> Any:
    """The declared type at a path of field names and list indices."""
    kind: Any = root
    for part in parts:
        kind = _bare(kind)
        if isinstance(kind, type) and issubclass(kind, msgspec.Struct):
            kind = get_type_hints(kind, include_extras=True)[part]
        else:
            kind = get_args(kind)[-1]  # list item or dict value
    return _bare(kind)


def _name_dict_keys(merged: dict, exc: msgspec.ValidationError,
                    config_type: type) -> msgspec.ValidationError:
    """msgspec writes a dict key in an error path as ``[...]``: find the key and put it in.

    Each entry of the dict is converted alone against the dict's value type; the one that
    fails names the key. Only runs on the error path, so the cost does not matter.
    """
    match = re.search(r" - at `\$(?P<path>[^`]*)`$", str(exc))
    if not match or "[...]" not in match.group("path"):
        return exc
    head = match.group("path").partition("[...]")[0]
    parent: Any = merged
    for part in _parts(head):
        parent = parent[part]
    value_type = get_args(_type_at(config_type, _parts(head)))[-1]
    for key, value in parent.items():
        try:
            msgspec.convert(value, value_type)
        except msgspec.ValidationError as narrowed:
            text = str(narrowed)
            inner = re.search(r" - at `\$(?P<path>[^`]*)`$", text)
            where = f"{head}.{key}{inner.group('path') if inner else ''}"
            message = text[:inner.start()] if inner else text
            return msgspec.ValidationError(f"{message} - at `${where}`")
    return exc


def config_from_dict(data: dict, config_type: type, source: str = "pneurob.toml") -> Any:
    """Overlay ``data`` on the defaults and check every table (ConfigError on the first fault)."""
    merged = merge_tables(msgspec.to_builtins(config_type()), data)
    try:
        return msgspec.convert(merged, config_type)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {_phrase(_name_dict_keys(merged, exc, config_type))}") from None


def check_table(table: msgspec.Struct, key: str) -> Any:
    """A table built in code (not loaded) checked against its own constraints; the table.

    msgspec checks constraints when it converts, not when a struct is built directly, so a
    tool or test that builds ``SonarConfig(...)`` passes it through here: the same rules,
    the same one-line ConfigError naming ``key.field``.
    """
    return convert_table(msgspec.to_builtins(table), type(table), key)


def convert_table(data: object, kind: type, key: str) -> Any:
    """One table from plain data (a parsed ``[key]``), or ConfigError naming ``key.field``."""
    wrapper = msgspec.defstruct("Checked", [(key, kind)])
    try:
        return getattr(msgspec.convert({key: data}, wrapper), key)
    except msgspec.ValidationError as exc:
        raise ConfigError(_phrase(exc)) from None


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict, or ConfigError saying why not."""
    try:
        return tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # found by tests/test_fuzz.py: TOML is UTF-8
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}), so not TOML") from None


def load_config(config_type: type, path: str | Path | None = None, *, robot_id: str | None = None,
                port: int | None = None, time_scale: float | None = None) -> Any:
    """The defaults, overlaid by a user file, then by command-line overrides."""
    data: dict = read_toml(path) if path is not None else {}
    source = str(path) if path is not None else "pneurob.toml (default)"
    overrides = {("bus", "robot_id"): robot_id, ("bus", "port"): port,
                 ("clock", "time_scale"): time_scale}
    for (table, key), value in overrides.items():
        if value is None:
            continue
        section = data.setdefault(table, {})
        if not isinstance(section, dict):
            raise ConfigError(f"{source}: {table}: expected a table")
        section[key] = value
    return config_from_dict(data, config_type, source)


def to_toml(config: msgspec.Struct) -> str:
    return msgspec.toml.encode(config).decode()
