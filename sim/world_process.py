"""The ``world`` process: integrates the mechanics against the simulated DAQ lines.

It reads the valve lines, writes the bumper line and the true pose into the simulated
board's shared memory (the simulated sensors read the pose there), and publishes
``sim/truth`` for tests and the console. No agent may decide anything from the truth.
"""

from __future__ import annotations

import math
import os
import sys
import time

import cv2
import numpy as np

from pneurob.blackboard import shm
from pneurob.blackboard.agent import AgentRuntime, serve
from pneurob.blackboard.schemas import BallTruth, Pose, Truth
from pneurob.sim import frame_segment
from pneurob.sim.frame_server import FrameServer
from pneurob.sim.mechanics import Mechanics, slip_model
from pneurob.sim.scenario import Ball, BallScript, ScenarioError, load_scenario
from pneurob.system.config import config_from_args
from pneurob.world.manifest import MANIFEST


class ValveReplay:
    """Valve writes from the simulated board's event ring, oldest first, each read once."""

    def __init__(self, segment: shm.Segment, read: int | None = None) -> None:
        self.events = segment["valve_events"]
        self.head = segment["event_head"]
        self.read = int(self.head[0]) if read is None else read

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


def advance_body(mech: Mechanics, valves, dt: float, step_m: float):
    """One mechanics step; a body stopped short of a solid while driving forward closes
    the bumper. The mechanics' own probe looks 2 % of a step ahead, less than one step of
    a loaded machine at a high time scale moves, which left the body pushing at a wall
    with the bumper open; here the probe is as long as this step's stroke. (The world
    process and the lock-step runner, system/lockstep.py, both integrate with it.)"""
    st = mech.step(valves, dt)
    v1, v2, v3, v4 = valves
    if v1 and v2 and not v3 and not v4 and not st.bumper and st.stroke < 1.0:
        rate = mech.slip.step_speed / mech.drive_time_s  # strokes per nominal second
        probe = min(1.0, rate * dt) * step_m
        c, s_ = math.cos(st.theta), math.sin(st.theta)
        if mech.contact(st.x + probe * c, st.y + probe * s_, st.theta)[0]:
            st.bumper = True
    return st


def followed(valves, lines) -> tuple[bool, ...]:
    """What the valves do with their lines commanding ``valves``: all of it, unless the
    fault campaign made one not follow (``shm.FAULT_VALVE_STUCK``: Vn stays closed). The
    board's lines keep the command; only the body sees the difference."""
    stuck = int(lines[shm.FAULT_VALVE_STUCK])
    if not 1 <= stuck <= shm.VALVE_LINES:
        return tuple(valves)
    return tuple(bool(v) and i != stuck - 1 for i, v in enumerate(valves))


class World:
    """The simulated robot's body in its room, integrated against the board's lines."""

    def __init__(self, rt: AgentRuntime) -> None:
        self.rt = rt
        cfg = rt.config
        self.scenario = load_scenario(cfg.world.scenario)
        self.segment = shm.attach_daq(cfg.bus.robot_id)
        self.mech = Mechanics(self.scenario, cfg.robot, drive_time(cfg),
                              np.random.default_rng(cfg.world.seed),
                              slip_model(cfg.world, self.scenario))
        truth = self.segment["truth"]
        if truth[shm.TRUTH_VALID] == 1.0:  # a restarted world continues from its last pose
            self.mech.state.x, self.mech.state.y, self.mech.state.theta = (
                float(v) for v in truth[shm.TRUTH_X:shm.TRUTH_THETA + 1])
        else:  # the start pose, before announcing itself: the simulated sensors wait for it
            st = self.mech.state
            self.segment.write_begin()
            truth[shm.TRUTH_X:shm.TRUTH_THETA + 1] = (st.x, st.y, st.theta)
            truth[shm.TRUTH_VALID] = 1.0
            self.segment.write_end()
        self.script = BallScript(self.scenario.ball_moves, done=int(truth[shm.TRUTH_BALL_MOVES]))
        if self.script.done:  # ... and from where it had put the ball
            self.scenario.ball = Ball(float(truth[shm.TRUTH_BALL_X]),
                                      float(truth[shm.TRUTH_BALL_Y]), self.scenario.ball.radius)

    def advance(self, valves, dt: float):
        return advance_body(self.mech, followed(valves, self.segment["lines"]), dt,
                            self.rt.config.robot.step_m)

    def run(self) -> None:
        rt, cfg, mech = self.rt, self.rt.config, self.mech
        server = None
        if frame_segment.frames_exist(cfg.bus.robot_id):  # the simulated camera's frame buffer
            st = mech.state
            server = FrameServer(self.scenario, cfg.robot,
                                 frame_segment.attach_frames(cfg.bus.robot_id),
                                 lambda: (st.x, st.y, st.theta), cfg.camera.hfov_deg,
                                 1.0 / cfg.camera.loop_hz / rt.clock.time_scale,
                                 seed=cfg.world.seed,
                                 frozen=lambda: bool(self.segment["lines"][shm.FAULT_FRAMES_FROZEN])
                                 ).start()
        try:
            self._integrate()
        finally:
            if server is not None:
                server.stop()

    def _integrate(self) -> None:
        """The physics loop; it idles at the truth rate while the valves are closed."""
        rt, cfg, mech, segment = self.rt, self.rt.config, self.mech, self.segment
        scenario, script = self.scenario, self.script
        lines, truth = segment["lines"], segment["truth"]
        rt.ready()
        period = 1.0 / cfg.world.physics_hz
        idle_period = 1.0 / cfg.world.truth_hz
        truth_period = 1.0 / cfg.world.truth_hz
        last, last_truth, sim_time = time.monotonic(), 0.0, float(truth[shm.TRUTH_TIME])
        valves = tuple(bool(v) for v in lines[0:shm.VALVE_LINES])
        mark = segment["world"]
        if mark[shm.WORLD_VALID] == 1.0:  # a world died here: what the valves did meanwhile
            replay = ValveReplay(segment, read=int(mark[shm.WORLD_EVENTS_READ]))
            last = min(float(mark[shm.WORLD_INTEGRATED_AT]), last)
            bits = int(mark[shm.WORLD_VALVES])
            valves = tuple(bool(bits >> i & 1) for i in range(shm.VALVE_LINES))
            rt.log.info("resuming the valve ring where the last world stopped",
                        behind_s=round(time.monotonic() - last, 3))
        else:
            replay = ValveReplay(segment)
        scale = rt.clock.time_scale
        pid = float(os.getpid())
        while not rt.stopping:
            rt.beat()
            now = time.monotonic()
            if shm.enforce_watchdog(segment, now):  # the board's own timer: motion stopped
                rt.log.warning("valve watchdog expired: valve lines driven safe by the board")
            events = replay.since()
            for at, new_valves in events:  # each valve phase for its true length
                at = min(max(at, last), now)
                self.advance(valves, (at - last) * scale)
                sim_time += (at - last) * scale
                last, valves = at, new_valves
            st = self.advance(valves, (now - last) * scale)
            sim_time += (now - last) * scale
            last = now
            lines[shm.BUMPER_LINE] = 1 if st.bumper or lines[shm.FAULT_BUMPER_STUCK] else 0
            moved = script.step(sim_time, (st.x, st.y), scenario.ball)
            if moved is not None:  # the simulated sensors read the ball from the segment
                scenario.ball = Ball(moved.x, moved.y, scenario.ball.radius)
                rt.log.info("ball moved", x=moved.x, y=moved.y, move=script.done)
            segment.write_begin()
            truth[shm.TRUTH_X:shm.TRUTH_TIME + 1] = (st.x, st.y, st.theta, sim_time)
            truth[shm.TRUTH_BALL_X] = scenario.ball.x
            truth[shm.TRUTH_BALL_Y] = scenario.ball.y
            truth[shm.TRUTH_BALL_MOVES] = float(script.done)
            truth[shm.TRUTH_VALID] = 1.0
            mark[:] = (replay.read, last, sum(1 << i for i, v in enumerate(valves) if v), 1.0, pid)
            segment.write_end()
            if now - last_truth >= truth_period:
                last_truth = now
                ball = scenario.ball
                rt.publish("sim/truth", Truth(
                    robot=Pose(st.x, st.y, st.theta), ball=BallTruth(ball.x, ball.y, ball.radius),
                    contacts=list(mech.contacts), pushes=mech.pushes, valves=list(valves),
                    stamp=time.time(),
                    phase="feet up" if st.feet_up else "feet down"))
            # with every valve closed and the feet down nothing can move (the valve ring
            # keeps the time of the next write, so a late wake-up loses nothing): idle
            idle = not events and not any(valves) and not st.feet_up
            time.sleep(idle_period if idle else period)


def main(argv: list[str] | None = None) -> int:
    # OpenCV's worker threads cost more CPU in hand-offs than they save on images this small,
    # on two cores shared by every agent (docs/benchmarks.md, CPU): one thread
    cv2.setNumThreads(1)
    return serve(MANIFEST, argv, World, (ScenarioError, shm.ShmLayoutError), load=config_from_args)


if __name__ == "__main__":
    sys.exit(main())
