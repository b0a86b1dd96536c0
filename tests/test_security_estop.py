"""The fast e-stop command (issue 10): `pneurob-supervisor estop` on a minimal import path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import Robot

HEAVY = ("numpy", "msgspec", "numba", "structlog", "pneurob.blackboard.config",
         "pneurob.blackboard.bus", "pneurob.supervisor.cli")


def test_the_estop_path_imports_only_zenoh_and_the_standard_library() -> None:
    code = ("import sys; from pneurob.supervisor.launch import main; "
            "from pneurob.supervisor import fast_estop; "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_console_script_estop_engages_the_latch_and_closes_the_valves(robot_factory) -> None:
    r: Robot = robot_factory({"world": {"scenario": "empty"}})
    script = Path(sys.executable).with_name("pneurob-supervisor")
    out = subprocess.run([str(script), "estop", "--reason", "fast path", *r.args()], cwd=r.dir,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "e-stop engaged", out.stderr
    status = r.status()
    assert status["estop"] is True and status["estop_reason"] == "fast path"
    assert r.move("forward").outcome == "refused"
    assert not r.daq()["lines"][0:4].any()
    assert r.supervisor_cli("release").returncode == 0


def test_estop_without_a_supervisor_or_with_a_bad_config_is_one_line(tmp_path) -> None:
    r = Robot(tmp_path)  # never started
    script = Path(sys.executable).with_name("pneurob-supervisor")
    out = subprocess.run([str(script), "estop", *r.args()], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1 and "no pneurob supervisor is running" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus]\nport = 99999\n")
    out = subprocess.run([str(script), "estop", "--config", str(bad)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and "bus.port" in out.stderr and "Traceback" not in out.stderr
