# TEMPORARY shim until the architecture branch lands (not committed)
from dataclasses import dataclass
@dataclass
class M:
    name: str; inputs: tuple; outputs: tuple; entry: str
_R = {"fusion": M("fusion", ("supervisor/heartbeat","sonar/reading","camera/reading","motion/result","motion/state"), ("fusion/estimate","fusion/health"), "pneurob.agents.fusion.process"),
      "planner": M("planner", ("supervisor/heartbeat","fusion/estimate","motion/result"), ("planner/state","planner/move","planner/map","planner/health"), "pneurob.agents.planner.process")}
def registry(): return _R
