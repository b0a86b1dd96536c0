"""The camera agent process: tracks the ball continuously, in parallel with everything else.

This is the thesis's one blackboard process (ch. 3 "Used architecture"): the camera keeps
the ball centred while the robot moves, senses or thinks, and publishes the abstract
reading on ``camera/reading``, its state on ``camera/state`` and a low-rate annotated JPEG
on ``camera/frame``. The robot's own turns (from ``motion/result``) are fed to the tracker
so that they are not taken for target motion.
"""

from __future__ import annotations

import sys
import threading
import time

import msgspec

from pneurob.agents.camera.config import CameraConfigError
from pneurob.agents.camera.loop import CameraRig
from pneurob.agents.camera.visca import ViscaError
from pneurob.blackboard import shm
from pneurob.blackboard.agent import AgentRuntime, run_agent
from pneurob.blackboard.schemas import MoveResult
from pneurob.sim.scenario import ScenarioError, load_scenario
from pneurob.sim.true_pose import POSE_WAIT_S, TruePose


class TurnAccumulator:
    """Robot rotation reported by motion since the tracker last asked."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.pending = 0.0

    def on_result(self, result: MoveResult) -> None:
        with self.lock:
            self.pending += result.dtheta

    def __call__(self) -> float:
        with self.lock:
            turn, self.pending = self.pending, 0.0
        return turn


def body(rt: AgentRuntime) -> None:
    cfg = rt.config
    camera_cfg = cfg.camera
    try:
        camera_cfg.validate()
    except CameraConfigError as exc:
        print(f"camera: {exc}", file=sys.stderr)
        raise SystemExit(4) from None
    scale = rt.clock.time_scale

    def now() -> float:  # nominal robot seconds: the emulated head moves on robot time
        return time.monotonic() * scale

    scenario, pose = None, None
    if camera_cfg.frame_source == "sim":
        try:
            scenario = load_scenario(cfg.world.scenario)
            pose = TruePose(cfg.bus.robot_id)
        except (ScenarioError, shm.ShmLayoutError) as exc:
            print(f"camera: {exc}", file=sys.stderr)
            raise SystemExit(4) from None
        rt.wait_for("the world process's robot pose", pose.published, POSE_WAIT_S)
    turns = TurnAccumulator()
    rt.subscribe("motion/result", turns.on_result)
    try:
        # driver time-outs guard real serial I/O: real time, whatever the time scale
        rig = CameraRig(camera_cfg, scenario=scenario, pose=pose, now=now,
                        io_now=time.monotonic).__enter__()
    except (ViscaError, OSError, ValueError) as exc:
        print(f"camera: {exc}", file=sys.stderr)
        raise SystemExit(4) from None
    try:
        loop = rig.loop(robot_turn=turns)
        loop.start()
        rt.ready()
        period = 1.0 / camera_cfg.loop_hz / scale
        last_state = ""
        last_frame = 0.0
        frame_period = 1.0 / max(camera_cfg.frame_publish_hz, 1e-3)
        while not rt.stopping:
            started = time.monotonic()
            rt.beat()
            out = loop.step()
            stamp = time.time()
            rt.publish("camera/reading", msgspec.structs.replace(out.reading, stamp=stamp))
            state = msgspec.structs.replace(out.state, stamp=stamp)
            if state.state != last_state or int(started * 5) != int((started - period) * 5):
                rt.publish("camera/state", state)
                if state.state != last_state:
                    rt.set_state("running" if state.link_ok else "degraded", state.detail)
                last_state = state.state
            if started - last_frame >= frame_period:  # viewers want wall-clock rate
                frame = loop.frame_message(out)
                if frame is not None:
                    last_frame = started
                    rt.publish("camera/frame", msgspec.structs.replace(frame, stamp=stamp))
            spare = period - (time.monotonic() - started)
            rt.wait(max(spare, 0.001))
        loop.close()
    finally:
        rig.close()


def main(argv: list[str] | None = None) -> int:
    return run_agent(AgentRuntime("camera", argv), body)


if __name__ == "__main__":
    sys.exit(main())

