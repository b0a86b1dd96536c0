"""The ``world`` process: integrates the mechanics against the simulated DAQ lines.

It reads the valve lines, writes the bumper line and the true pose into the simulated
board's shared memory (the simulated sensors read the pose there), and publishes
``sim/truth`` for tests and the console. No agent may decide anything from the truth.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from pneurob.agents.daq import BUMPER_LINE, enforce_watchdog
from pneurob.blackboard import shm
from pneurob.blackboard.agent import AgentRuntime, run_agent
from pneurob.blackboard.schemas import BallTruth, Pose, Truth
from pneurob.sim.mechanics import Mechanics
from pneurob.sim.scenario import ScenarioError, load_scenario


class ValveReplay:
    """Valve writes from the simulated board's event ring, oldest first, each read once."""

    def __init__(self, segment: shm.Segment) -> None:
        self.events = segment["valve_events"]
        self.head = segment["event_head"]
        self.read = int(self.head[0])

    def since(self) -> list[tuple[float, tuple[bool, ...]]]:
        head = int(self.head[0])
        start = max(self.read, head - shm.VALVE_EVENTS)  # an overrun loses the oldest
        out = []
        for n in range(start, head):
            slot = n % shm.VALVE_EVENTS
            bits = int(self.events[2 * slot + 1])
            out.append((float(self.events[2 * slot]), tuple(bool(bits >> i & 1) for i in range(4))))
        self.read = head
        return out


def drive_time(config) -> float:
    """Nominal drive-phase time of a step, from the motion table (the mechanics' rate)."""
    phases = config.motion.moves["forward"]
    drives = [p.duration_s for p in phases if p.drive]
    return drives[0] if drives else 1.2


def body(rt: AgentRuntime) -> None:
    cfg = rt.config
    try:
        scenario = load_scenario(cfg.world.scenario)
    except ScenarioError as exc:
        rt.log.error("bad scenario", error=str(exc))
        raise SystemExit(5) from None
    segment = shm.attach_daq(cfg.bus.robot_id)
    lines, truth = segment["lines"], segment["truth"]
    mech = Mechanics(scenario, cfg.robot, drive_time(cfg), np.random.default_rng(cfg.world.seed),
                     cfg.world.slip_sigma_m, math.radians(cfg.world.slip_sigma_deg))
    if truth[7] == 1.0:  # a restarted world continues from the pose it had written
        mech.state.x, mech.state.y, mech.state.theta = (float(v) for v in truth[0:3])
    else:  # the start pose, before announcing itself: the simulated sensors wait for it
        segment.write_begin()
        truth[0:3] = (mech.state.x, mech.state.y, mech.state.theta)
        truth[7] = 1.0
        segment.write_end()
    rt.ready()
    period = 1.0 / cfg.world.physics_hz
    truth_period = 1.0 / cfg.world.truth_hz
    last, last_truth, sim_time = time.monotonic(), 0.0, float(truth[3])
    replay = ValveReplay(segment)
    valves = tuple(bool(v) for v in lines[0:4])
    scale = rt.clock.time_scale
    while not rt.stopping:
        rt.beat()
        now = time.monotonic()
        if enforce_watchdog(segment, now):  # the board's own timer: motion stopped feeding it
            rt.log.warning("valve watchdog expired: valve lines driven safe by the board")
        for at, new_valves in replay.since():  # each valve phase for its true length
            at = min(max(at, last), now)
            mech.step(valves, (at - last) * scale)  # type: ignore[arg-type]
            sim_time += (at - last) * scale
            last, valves = at, new_valves
        st = mech.step(valves, (now - last) * scale)  # type: ignore[arg-type]
        sim_time += (now - last) * scale
        last = now
        lines[BUMPER_LINE] = 1 if st.bumper else 0
        segment.write_begin()
        truth[0:4] = (st.x, st.y, st.theta, sim_time)
        truth[7] = 1.0
        segment.write_end()
        if now - last_truth >= truth_period:
            last_truth = now
            ball = scenario.ball
            rt.publish("sim/truth", Truth(
                robot=Pose(st.x, st.y, st.theta), ball=BallTruth(ball.x, ball.y, ball.radius),
                contacts=list(mech.contacts), valves=list(valves), stamp=time.time(),
                phase="feet up" if st.feet_up else "feet down"))
        time.sleep(period)


def main(argv: list[str] | None = None) -> int:
    return run_agent(AgentRuntime("world", argv), body)


if __name__ == "__main__":
    sys.exit(main())
