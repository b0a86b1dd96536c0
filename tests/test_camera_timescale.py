"""The camera loop on robot time: long nominal loop periods (--time-scale) and split clocks.

At ``--time-scale 20`` the agent's loop runs at ~20 Hz real, so each frame is ~1 s of robot
time; the head (80°/s) can then travel 80° between two frames. A held rate command overshoots,
so the loop must point the head instead; the driver's time-outs must stay on real time.
"""

from __future__ import annotations

import math
import time

import pytest

from pneurob.agents.camera.config import CameraConfig
from pneurob.agents.camera.loop import CameraRig
from pneurob.agents.camera.turns import TurnLedger
from pneurob.agents.camera.visca import ViscaTimeoutError
from pneurob.sim.scenario import load_scenario

CFG = CameraConfig(image_width=320, image_height=240, reconnect_interval_s=0.05)
TURN = math.radians(16)  # one turn of the robot (ch. 2, ch. 6)
TURN_TIME = 2.0  # nominal seconds of valve time per move


class StepClock:
    """Robot time that the test advances by hand, one loop period per step."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def truth_bearing(s, pose) -> float:
    b = math.atan2(s.ball.y - pose[1], s.ball.x - pose[0]) - pose[2]
    return math.atan2(math.sin(b), math.cos(b))


def run_nominal(period: float, seconds: float, turning: bool, ball_left_deg: float = 35.0):
    """Search, lock, then follow for ``seconds`` of robot time; returns per-step records."""
    s = load_scenario("empty")
    pose = [s.start.x + 1.0, s.start.y, 0.0]
    pose[2] = truth_bearing(s, pose) - math.radians(ball_left_deg)
    clock = StepClock()
    ledger = TurnLedger(clock)  # motion/result reports a turn once the move is over

    records = []
    with CameraRig(CFG, scenario=s, pose=lambda: tuple(pose), now=clock) as rig:
        loop = rig.loop(robot_turn=ledger)
        loop.start()
        for _ in range(round(60 / period)):  # lock within a minute of robot time
            clock.t += period
            time.sleep(0.002)  # let the emulator's tick thread move the head
            if loop.step().reading.valid:
                break
        assert loop.mode == "tracking", "never locked"
        locked_at = clock.t
        moving_until, next_move = -1.0, clock.t + TURN_TIME
        turns = 0  # two turns right, two back left, ...: the ball stays inside the pan range
        while clock.t - locked_at < seconds:
            clock.t += period
            if turning:
                if clock.t >= next_move and moving_until < 0:
                    moving_until, turned = clock.t + TURN_TIME, 0.0
                    sign = 1.0 if turns % 4 < 2 else -1.0
                    turns += 1
                if moving_until > 0:
                    step = min(TURN * period / TURN_TIME, TURN - turned)
                    pose[2] += sign * step
                    turned += step
                    if clock.t >= moving_until:  # the move is over: motion reports it
                        ledger.report(sign * turned, TURN_TIME)
                        moving_until, next_move = -1.0, clock.t + TURN_TIME
            time.sleep(0.002)
            out = loop.step()
            records.append((out, truth_bearing(s, pose), loop.tracker.position_mode))
        loop.close()
    return records


def check_locked(records, tolerance_deg: float) -> None:
    tracking = [r for r in records if r[0].state.state == "tracking"]
    share = len(tracking) / len(records)
    assert share >= 0.9, f"tracking in only {share:.0%} of {len(records)} steps"
    errors = [abs(math.degrees(o.reading.angle - b)) for o, b, _ in records if o.reading.valid]
    assert len(errors) >= 0.9 * len(records)
    assert max(errors) < tolerance_deg, max(errors)
    pans = [o.state.pan for o, _, _ in records]
    assert max(pans) - min(pans) < math.radians(100), "the head swung across its range"


@pytest.mark.timeout(60)
def test_long_period_locks_and_stays_locked_on_a_stationary_ball():
    records = run_nominal(1.0, 40.0, turning=False)
    assert all(mode for _, _, mode in records[3:]), "position control at a 1 s period"
    check_locked(records, 2.0)
    pans = [o.state.pan for o, _, _ in records[5:]]
    assert max(pans) - min(pans) < math.radians(2), "the head still moves on a still ball"


@pytest.mark.timeout(60)
def test_long_period_keeps_the_ball_while_the_robot_turns():
    records = run_nominal(1.0, 40.0, turning=True)
    check_locked(records, 4.0)
    # the head followed the turns: the ball swept over 32° in the robot frame
    bearings = [b for _, b, _ in records]
    assert max(bearings) - min(bearings) > math.radians(30)


@pytest.mark.timeout(60)
def test_real_time_rate_keeps_pi_rate_control_and_the_lock():
    records = run_nominal(0.04, 10.0, turning=True)
    assert not any(mode for _, _, mode in records), "rate control at video rate"
    check_locked(records, 3.0)


@pytest.mark.timeout(30)
def test_driver_timeouts_run_on_real_time_while_the_head_runs_on_robot_time():
    scale = 20.0
    s = load_scenario("empty")
    pose = (s.start.x, s.start.y, 0.0)
    with CameraRig(CFG, scenario=s, pose=lambda: pose,
                   now=lambda: time.monotonic() * scale) as rig:
        loop = rig.loop()
        loop.start()
        rig.camera.point(math.radians(40), 0.0, wait=True)  # 40° at 80°/s nominal = 25 ms real
        assert rig.emulator.pan_tilt()[0] == pytest.approx(math.radians(40), abs=0.01)
        rig.emulator.faults.mute = True
        t0 = time.monotonic()
        with pytest.raises(ViscaTimeoutError):
            rig.camera.position()
        waited = time.monotonic() - t0
        # 0.5 s real, not 0.5 s nominal (25 ms real at scale 20)
        assert waited >= 0.9 * CFG.inquiry_timeout_s
        loop.close()
