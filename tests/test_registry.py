"""The registry is the one roster: every consumer reads it, and it tells the truth."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

from pneurob.agents.registry import peers, published_keys, registry
from pneurob.blackboard.agent import AgentRuntime, UndeclaredKeyError
from pneurob.blackboard.schemas import Health, MoveCommand
from pneurob.system.config import Config


def test_agents_json_lists_every_agent_with_its_keys() -> None:
    out = subprocess.run([sys.executable, "-m", "pneurob.supervisor.cli", "agents", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    agents = json.loads(out.stdout)["agents"]
    assert list(agents) == list(registry())
    assert "sonar/reading" in agents["fusion"]["inputs"]
    assert agents["fusion"]["outputs"] == ["fusion/estimate", "fusion/health"]
    assert agents["fusion"]["config"] == "fusion"
    for name, manifest in registry().items():
        assert agents[name]["inputs"] == list(manifest.inputs)
        assert agents[name]["outputs"] == list(manifest.outputs)
        assert agents[name]["entry"] == manifest.entry


def test_agents_table_is_human_lines() -> None:
    out = subprocess.run([sys.executable, "-m", "pneurob.supervisor.cli", "agents"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].split()[0] == "agent"
    assert [line.split()[0] for line in lines[1:]] == list(registry())


def test_every_manifest_entry_and_table_exist() -> None:
    tables = set(Config.__struct_fields__)
    for name, manifest in registry().items():
        assert importlib.util.find_spec(manifest.entry) is not None, name
        if manifest.config is not None:
            assert manifest.config in tables, name
        assert manifest.inputs[0] == "supervisor/heartbeat"  # the shared life cycle
        assert manifest.outputs[-1] == f"{name}/health"


def test_every_input_has_a_declared_publisher() -> None:
    publishers = published_keys()
    for manifest in (*registry().values(), *peers().values()):
        for key in manifest.inputs:
            assert key in publishers, f"{manifest.name} reads {key}, which nobody publishes"


def test_supervisor_defaults_cover_the_roster() -> None:
    assert list(Config().supervisor.agents) == list(registry())
    assert Config().supervisor.agents["motion"].nice == registry()["motion"].nice


def _runtime(name: str) -> AgentRuntime:
    rt = AgentRuntime.__new__(AgentRuntime)  # no bus: only the manifest check is exercised
    rt.manifest, rt.name = registry()[name], name
    return rt


def test_runtime_refuses_keys_the_manifest_does_not_declare() -> None:
    rt = _runtime("fusion")
    with pytest.raises(UndeclaredKeyError, match="planner/move"):
        rt.publish("planner/move", MoveCommand(seq=1, move="forward"))
    with pytest.raises(UndeclaredKeyError, match="operator/move"):
        rt.subscribe("operator/move", print)
    with pytest.raises(UndeclaredKeyError, match="motion/health"):
        rt.publish("motion/health", Health(agent="fusion", pid=1, seq=0))


def test_architecture_shows_the_registry_dataflow() -> None:
    from pathlib import Path

    from pneurob.agents.registry import markdown

    text = (Path(__file__).resolve().parents[1] / "ARCHITECTURE.md").read_text()
    section = text.split("<!-- registry:begin -->\n", 1)[1].split("<!-- registry:end -->", 1)[0]
    assert section == markdown(), "run `python -m pneurob.agents.registry --markdown` into ARCHITECTURE.md"


def test_an_agent_whose_link_drops_while_it_starts_tries_again(monkeypatch, tmp_path) -> None:
    """A link cut while fusion started made it exit 3 and the supervisor fail the whole
    start (fault campaign run023, docs/reliability.md): the session is tried again; only
    a bus that stays away ends the agent, with exit 3."""
    from pneurob.blackboard import agent as agent_module
    from pneurob.system.config import config_from_args

    tries: list[int] = []
    fails = {"first": agent_module.CONNECT_ATTEMPTS - 1}

    class FlakyBus:
        def __init__(self, *args, **kwargs) -> None:
            tries.append(1)
            if len(tries) <= fails["first"]:
                raise ConnectionError("cannot open a zenoh client: Timeout!")

    monkeypatch.setattr(agent_module, "Bus", FlakyBus)
    argv = ["--robot-id", "retry", "--config", str(tmp_path / "none.toml")]
    (tmp_path / "none.toml").write_text(f'[log]\ndir = "{tmp_path}"\n[bus]\nauth = false\n')
    rt = AgentRuntime(registry()["fusion"], config_from_args, argv)
    assert isinstance(rt.bus, FlakyBus) and len(tries) == agent_module.CONNECT_ATTEMPTS

    tries.clear()
    fails["first"] = 99  # the bus stays away
    monkeypatch.setattr(agent_module, "CONNECT_ATTEMPTS", 2)
    with pytest.raises(SystemExit) as stop:
        AgentRuntime(registry()["fusion"], config_from_args, argv)
    assert stop.value.code == 3 and len(tries) == 2
