"""The sonar agent process: the two Polaroid channels as one abstract sensor on the bus.

It measures with the Fig. 26 procedure (``procedure.py``) and publishes ``sonar/reading``
and every ping on ``sonar/raw``. By default it measures while the robot stands still and
drops a reading during which a move started or ended: a reading taken mid-step mixes two
positions. On the simulated board the echo times come from the world's true pose, read
from the simulated DAQ segment (the simulated hardware, not the agent's logic, sees it);
the simulator is imported only when ``sonar.backend`` is "sim".
"""

from __future__ import annotations

import sys
import threading
import time

import msgspec

from pneurob.agents.sonar.daq import make_daq
from pneurob.agents.sonar.errors import SonarDaqError, SonarError
from pneurob.agents.sonar.manifest import MANIFEST
from pneurob.agents.sonar.procedure import SonarProcedure
from pneurob.blackboard import shm
from pneurob.blackboard.agent import AgentRuntime, serve
from pneurob.blackboard.schemas import Cycle, MotionState, MoveResult
from pneurob.system.config import config_from_args


def simulated_world(rt: AgentRuntime) -> tuple[object, object]:
    """The room and the true pose the simulated echoes come from (sim only)."""
    from pneurob.sim.scenario import ScenarioError
    from pneurob.sim.true_pose import POSE_WAIT_S
    from pneurob.sim.true_pose import simulated_world as world

    try:
        world = world(rt.config.world.scenario, rt.config.bus.robot_id)
    except (ScenarioError, shm.ShmLayoutError) as exc:
        raise SonarDaqError(f"sonar: simulated backend: {exc}") from None
    # the agents start together: wait (bounded, state "waiting") for the world's first pose
    rt.wait_for("the world process's robot pose", world[1].published, POSE_WAIT_S)
    return world


class SonarAgent:
    def __init__(self, rt: AgentRuntime) -> None:
        self.rt = rt
        cfg = rt.config
        self.config = cfg.sonar
        scenario, pose = simulated_world(rt) if self.config.backend == "sim" else (None, None)
        scale = rt.clock.time_scale

        def now() -> float:  # nominal robot seconds
            return time.monotonic() * scale

        def sleep(nominal: float) -> None:
            # a reading is ~50 pings of 50 ms: keep answering the heartbeat through it
            rt.beat()
            rt.clock.sleep(nominal)

        self.daq = make_daq(self.config, pose=pose, scenario=scenario, geometry=cfg.robot,
                            now=now, sleep=sleep)
        self.procedure = SonarProcedure.from_daq(self.config, self.daq, cfg.robot, now=now,
                                                 sleep=sleep)
        self.moving = False
        self.moves_seen = 0
        self.cycle_request = threading.Event()
        self.cycle_seq = -1

    def on_motion_state(self, state: MotionState) -> None:
        self.moving = state.state in ("moving", "reflex", "recovering")

    def on_result(self, _result: MoveResult) -> None:
        self.moves_seen += 1
        self.moving = False

    def on_cycle(self, cycle: Cycle) -> None:
        self.cycle_seq = cycle.seq
        self.cycle_request.set()

    def wanted(self) -> bool:
        mode = self.config.mode
        if mode == "continuous":
            return True
        if mode == "cycle":
            if self.cycle_request.is_set():
                self.cycle_request.clear()
                return True
            return False
        return not self.moving

    def close(self) -> None:
        self.daq.close()

    def run(self) -> None:
        rt = self.rt
        rt.subscribe("motion/state", self.on_motion_state)
        rt.subscribe("motion/result", self.on_result)
        rt.subscribe("supervisor/cycle", self.on_cycle)
        rt.ready()
        while not rt.stopping:
            rt.beat()
            if not self.wanted():
                rt.wait(0.01)
                continue
            moves_before = self.moves_seen
            result = self.procedure.measure(cycle_seq=self.cycle_seq)
            rt.beat()
            if self.config.mode == "stationary" and (self.moving or self.moves_seen != moves_before):
                continue  # the robot moved while we measured: the reading mixes two places
            stamp = time.time()  # the procedure's clock is nominal; the bus wants wall clock
            for ping in result.pings:
                if ping.sensor in (0, 1):
                    rt.publish("sonar/raw", msgspec.structs.replace(ping, stamp=stamp))
            rt.publish("sonar/reading", msgspec.structs.replace(result.reading, stamp=stamp))
            if result.error:
                rt.set_state("degraded", result.error)
            elif rt.state != "running":
                rt.set_state("running")


def main(argv: list[str] | None = None) -> int:
    return serve(MANIFEST, argv, SonarAgent, (SonarError,), load=config_from_args)


if __name__ == "__main__":
    sys.exit(main())
