"""Who may import whom: the base layer knows no part, the simulator sits behind the drivers.

- blackboard/ imports nothing of agents/, sim/, supervisor/, system/ or cli/;
- sim/ never imports agents/ (the VISCA units and the board's line layout it shares with
  the drivers live in blackboard/); only the world's process entry loads the composed
  configuration (system/);
- an agent process on real hardware loads no simulator code: only the world's declaration
  (sim/manifest.py, sim/config.py), which the composed configuration needs.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIM_DECLARATIONS = {"pneurob.sim", "pneurob.sim.manifest", "pneurob.sim.config"}


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _package_imports(folder: str) -> dict[str, set[str]]:
    return {str(p.relative_to(ROOT)): _imports(p) for p in sorted((ROOT / folder).rglob("*.py"))}


def test_the_blackboard_knows_no_part() -> None:
    above = ("pneurob.agents", "pneurob.sim", "pneurob.supervisor", "pneurob.system", "pneurob.cli")
    for path, names in _package_imports("blackboard").items():
        bad = sorted(n for n in names if n.startswith(above))
        assert not bad, f"{path} imports {bad}"


def test_the_simulator_never_imports_the_agents() -> None:
    for path, names in _package_imports("sim").items():
        bad = sorted(n for n in names if n.startswith("pneurob.agents"))
        assert not bad, f"{path} imports {bad}"
        if path != "sim/world_process.py":
            assert not any(n.startswith("pneurob.system") for n in names), path


_PROBE = r"""
import json, sys
from pneurob.agents.camera.config import CameraConfig
from pneurob.agents.camera.loop import RigError, open_rig
from pneurob.agents.motion.config import DaqConfig
from pneurob.agents.motion.daq import DaqError, open_digital_io
from pneurob.agents.sonar.config import SonarConfig
from pneurob.agents.sonar.daq import make_daq
from pneurob.agents.sonar.errors import SonarDaqError
import pneurob.agents.camera.process, pneurob.agents.fusion.process
import pneurob.agents.motion.process, pneurob.agents.planner.process
import pneurob.agents.sonar.process
from pneurob.system.config import load_config
load_config()
opened = {}
for name, attempt, errors in (
    ("motion", lambda: open_digital_io(DaqConfig(backend="nidaqmx"), "r"), (DaqError,)),
    ("sonar", lambda: make_daq(SonarConfig(backend="nidaqmx"), robot_id="r"), (SonarDaqError,)),
    ("camera", lambda: open_rig(CameraConfig(serial_url="loop://", frame_source="/nonexistent.avi",
                                             completion_timeout_s=0.1, ack_timeout_s=0.1,
                                             inquiry_timeout_s=0.1),
                                robot_id="r", scenario_name="thesis-room", now=lambda: 0.0,
                                io_now=lambda: 0.0), (RigError,)),
):
    try:
        attempt().close()
        opened[name] = "opened"
    except errors as exc:
        opened[name] = str(exc)
print(json.dumps({"opened": opened, "sim": sorted(m for m in sys.modules if m.startswith("pneurob.sim"))}))
"""


def test_real_backends_load_no_simulator() -> None:
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(result["opened"]) == {"motion", "sonar", "camera"}  # each driver was tried
    assert set(result["sim"]) <= SIM_DECLARATIONS, result["sim"]
