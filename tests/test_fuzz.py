"""Input fuzzing (issue 11): random and mutated payloads and files, property-based.

Payloads go through the bus's own subscriber path (``Bus.subscribe``'s validation), for
every key some agent of the registry subscribes to: each one is either a valid message of
the key's schema handed to the agent's callback, or a counted rejection; nothing raises.
Files go through every reader (configuration, scenario, rule base, map, recording): a
mutated file loads, or fails with the reader's own one-line error type, never anything else.
Kept small (max_examples) so the file runs in seconds.
"""

from __future__ import annotations

import os
import shutil
import threading
from importlib import resources
from pathlib import Path

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pneurob.agents.fusion.fuzzy import FuzzyError
from pneurob.agents.fusion.rulefile import load_system
from pneurob.agents.planner.maps import MapError, load_map
from pneurob.agents.registry import registry
from pneurob.blackboard.bus import Bus, encode
from pneurob.blackboard.config import ConfigError
from pneurob.blackboard.log import get_logger
from pneurob.blackboard.recording import Recorder, RecordingError, read_recording
from pneurob.blackboard.rejects import RejectLog
from pneurob.blackboard.schemas import Heartbeat, schema_for
from pneurob.sim.scenario import ScenarioError, load_scenario
from pneurob.system.config import load_config

DATA = Path(__file__).parent / "data"
# PNEUROB_FUZZ_EXAMPLES=500 for a longer hunt; the default keeps the file to seconds
FUZZ = settings(max_examples=int(os.environ.get("PNEUROB_FUZZ_EXAMPLES", "30")), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

SUBSCRIBED = sorted({key for m in registry().values() for key in m.inputs})


# --- the bus's subscriber path, without a zenoh session ---------------------------------------

class _Payload:
    """Stands in for zenoh's ZBytes: its length (the bus's size cap) and its bytes."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    def __len__(self) -> int:
        return len(self.data)

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


class _Session:
    """Catches the callback ``Bus.subscribe`` hands zenoh, so samples can be fed to it."""

    def __init__(self) -> None:
        self.handlers: dict[str, object] = {}

    def declare_subscriber(self, key: str, handler):
        self.handlers[key] = handler
        return handler


def _bus() -> Bus:
    bus = Bus.__new__(Bus)  # the real class and methods; only the session is ours
    bus.prefix, bus.rejected, bus.log = "pneurob/fuzz", 0, get_logger(component="bus")
    bus.rejects = RejectLog(bus.log)  # the rate-limited rejection log, as Bus.__init__ makes it
    bus._lock, bus._publishers, bus._handles = threading.Lock(), {}, []
    bus.session = _Session()
    return bus


def test_every_subscribed_key_has_a_schema():
    assert SUBSCRIBED, "the registry declares no inputs"
    for key in SUBSCRIBED:
        assert schema_for(key)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)


@st.composite
def payloads(draw, key: str) -> bytes:
    """Raw bytes, JSON of any shape, or an object with the schema's own fields set at random."""
    fields = [f.encode_name for f in msgspec.structs.fields(schema_for(key))]
    kind = draw(st.sampled_from(("bytes", "json", "fields", "flipped")))
    if kind == "bytes":
        return draw(st.binary(max_size=64))
    if kind == "json":
        return msgspec.json.encode(draw(json_values))
    doc = draw(st.dictionaries(st.sampled_from(fields) if fields else st.text(max_size=4),
                               json_values, max_size=len(fields) + 1))
    data = msgspec.json.encode(doc)
    if kind == "flipped" and data:
        at = draw(st.integers(0, len(data) - 1))
        data = data[:at] + bytes([draw(st.integers(0, 255))]) + data[at + 1:]
    return data


@pytest.mark.parametrize("key", SUBSCRIBED)
@FUZZ
@given(data=st.data())
def test_fuzzed_payloads_are_valid_messages_or_counted_rejections(key: str, data) -> None:
    bus, seen = _bus(), []
    bus.subscribe(key, seen.append)
    handler = bus.session.handlers[bus.key(key)]
    payload = data.draw(payloads(key))
    handler(_Sample(payload))  # must not raise
    schema = schema_for(key)
    assert (bus.rejected, len(seen)) in ((1, 0), (0, 1))
    if seen:
        assert type(seen[0]) is schema
        assert msgspec.json.decode(encode(seen[0]), type=schema) == seen[0]


def test_a_failing_handler_is_contained():
    bus = _bus()
    bus.subscribe("supervisor/heartbeat", lambda m: 1 / 0)
    bus.session.handlers[bus.key("supervisor/heartbeat")](_Sample(encode(Heartbeat(seq=1, stamp=1.0))))
    assert bus.rejected == 0  # a valid message, whose handler's exception stayed inside


# --- mutated files through every reader ------------------------------------------------------

@st.composite
def mutated(draw, original: bytes) -> bytes:
    """A file cut short, with bytes replaced, inserted or deleted, or lines shuffled."""
    data = bytearray(original)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("cut", "replace", "insert", "delete", "line")))
        at = draw(st.integers(0, max(0, len(data) - 1)))
        if op == "cut":
            del data[at:]
        elif op == "replace" and data:
            data[at] = draw(st.integers(0, 255))
        elif op == "insert":
            data[at:at] = draw(st.sampled_from((b"=", b"[", b"]", b'"', b"\n", b"-1e999", b"nan", b"\xff",
                                                 b"0", b"[x]\n", b"@")))
        elif op == "delete" and data:
            del data[at:at + draw(st.integers(1, 16))]
        else:
            lines = bytes(data).split(b"\n")
            i, j = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
            data = bytearray(b"\n".join(lines))
    return bytes(data)


def _one_line(exc: Exception) -> None:
    text = str(exc)
    assert text and "\n" not in text.strip() and "Traceback" not in text, text


def _shipped_config() -> bytes:
    return (resources.files("pneurob.system") / "pneurob.toml").read_bytes()


@FUZZ
@given(data=st.data())
def test_mutated_configuration(tmp_path: Path, data) -> None:
    path = tmp_path / "pneurob.toml"
    path.write_bytes(data.draw(mutated(_shipped_config())))
    try:
        load_config(path)
    except ConfigError as exc:
        _one_line(exc)


@FUZZ
@given(data=st.data())
def test_mutated_scenario(tmp_path: Path, data) -> None:
    original = (resources.files("pneurob.sim") / "scenarios" / "thesis-room.toml").read_bytes()
    path = tmp_path / "room.toml"
    path.write_bytes(data.draw(mutated(original)))
    try:
        load_scenario(path)
    except ScenarioError as exc:
        _one_line(exc)


@FUZZ
@given(data=st.data(), name=st.sampled_from(("target_distance.toml", "terms.toml", "obstacle_angle.toml")))
def test_mutated_rule_base(tmp_path: Path, data, name: str) -> None:
    rules = Path(str(resources.files("pneurob.agents.fusion") / "rules"))
    copy = tmp_path / "rules"
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(rules, copy)
    (copy / name).write_bytes(data.draw(mutated((rules / name).read_bytes())))
    target = copy / ("target_distance.toml" if name == "terms.toml" else name)
    try:
        load_system(target)
    except FuzzyError as exc:
        _one_line(exc)


@FUZZ
@given(data=st.data())
def test_mutated_map(tmp_path: Path, data) -> None:
    path = tmp_path / "m.map"
    path.write_bytes(data.draw(mutated((DATA / "maps" / "random-32-32-10.map").read_bytes())))
    try:
        load_map(path)
    except MapError as exc:
        _one_line(exc)


@pytest.fixture(scope="module")
def recording_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("rec") / "r.mcap"
    rec = Recorder(path)
    for i in range(20):
        rec.add("supervisor/heartbeat", encode(Heartbeat(seq=i, stamp=float(i))), i * 1_000_000)
    rec.add_metadata("fuzz", {"robot": "fuzz"})
    rec.finish()
    return path.read_bytes()


@FUZZ
@given(data=st.data())
def test_mutated_recording(tmp_path: Path, recording_bytes: bytes, data) -> None:
    path = tmp_path / "r.mcap"
    path.write_bytes(data.draw(mutated(recording_bytes)))
    try:
        read_recording(path)
    except RecordingError as exc:
        _one_line(exc)


# --- regressions found by the fuzzing above ---------------------------------------------------

def test_non_utf8_files_are_one_line_errors(tmp_path: Path) -> None:
    """A byte 0x80 at the start of a TOML file raised UnicodeDecodeError from three readers."""
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\x80" + _shipped_config())
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(bad)
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(bad)
    with pytest.raises(FuzzyError, match="not UTF-8"):
        load_system(bad)
