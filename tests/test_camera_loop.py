"""The whole camera loop on the simulated robot: search, lock, centring, faults."""

from __future__ import annotations

import math
import time

import pytest

from pneurob.agents.camera.config import CameraConfig
from pneurob.agents.camera.loop import CameraLoop, CameraRig
from pneurob.agents.camera.visca import ViscaCamera
from pneurob.sim.scenario import load_scenario
from pneurob.sim.visca_emulator import ViscaEmulator

CFG = CameraConfig(image_width=320, image_height=240, reconnect_interval_s=0.05)


def truth_bearing(s, pose):
    return math.atan2(s.ball.y - pose[1], s.ball.x - pose[0]) - pose[2]


def run_until(loop, cond, max_steps=200):
    out = None
    for _ in range(max_steps):
        out = loop.step()
        if cond(out):
            return out
    raise AssertionError(f"condition not met; last state {out.state}")


@pytest.mark.timeout(60)
def test_search_locks_on_ball_behind_the_robot_side():
    s = load_scenario("thesis-room")
    pose = [s.start.x, s.start.y, 0.0]
    pose[2] = truth_bearing(s, pose) - math.radians(70)  # the ball is 70° to the left
    with CameraRig(CFG, scenario=s, pose=lambda: tuple(pose)) as rig:
        loop = rig.loop()
        loop.start()
        assert loop.mode == "searching"
        seen = set()
        out = run_until(loop, lambda o: (seen.add(o.state.state), o.reading.valid)[1], 600)
        assert "searching" in seen
        assert loop.mode == "tracking" and loop.locked_at is not None
        d = math.hypot(s.ball.x - pose[0], s.ball.y - pose[1])
        for _ in range(25):  # centre the ball; every reading's σ must cover its error
            out = loop.step()
            if out.reading.valid:
                err = abs(out.reading.distance - d)
                assert err < 3 * out.reading.sigma_distance + 0.05, (err, out.reading)
        assert out.reading.valid
        assert out.reading.angle == pytest.approx(truth_bearing(s, pose), abs=math.radians(2))
        assert out.reading.distance == pytest.approx(d, abs=0.25)
        loop.close()


@pytest.mark.timeout(60)
def test_keeps_ball_centred_while_robot_turns():
    s = load_scenario("empty")
    pose = [s.start.x + 1.0, s.start.y, 0.0]
    clock = [0.0]  # robot time steps at video rate however slow the machine is

    def now() -> float:
        return clock[0]

    with CameraRig(CFG, scenario=s, pose=lambda: tuple(pose), now=now) as rig:
        loop = rig.loop()
        loop.start()
        for _ in range(60):
            clock[0] += 0.04
            if loop.step().reading.valid:
                break
        rate = math.radians(16) / 2.0  # one 16° turn in the 2 s valve time (ch. 2, ch. 6)
        errors = []
        for _ in range(50):  # 2 s at 25 frames/s
            clock[0] += 0.04
            pose[2] += rate * 0.04
            time.sleep(0.002)  # let the emulator's tick thread move the head
            out = loop.step()
            assert out.state.state == "tracking", out.state
            if out.reading.valid:
                errors.append(abs(out.reading.angle - truth_bearing(s, pose)))
                assert abs(out.result.detection.u - 160) < 0.2 * 320
        assert len(errors) > 10
        assert max(errors) < math.radians(3)
        loop.close()


def test_link_down_is_reported_and_recovers():
    s = load_scenario("empty")
    pose = (s.start.x, s.start.y, 0.0)
    with CameraRig(CFG, scenario=s, pose=lambda: pose) as rig:
        loop = rig.loop()
        loop.start()
        run_until(loop, lambda o: o.reading.valid, 60)
        rig.emulator.disconnect()
        out = run_until(loop, lambda o: o.state.state == "link_down", 5)
        assert not out.reading.valid and out.reading.status == "fault"
        assert not out.state.link_ok
        time.sleep(0.06)
        out = run_until(loop, lambda o: o.state.link_ok and o.reading.valid, 80)
        assert loop.mode == "tracking"
        loop.close()


def test_link_never_up_reports_link_down():
    with ViscaEmulator() as emu:
        url = emu.url
    cam = ViscaCamera(url, ack_timeout=0.05)

    class NoFrames:
        def read(self):
            return None

        def close(self):
            pass

    loop = CameraLoop(CFG, cam, NoFrames())
    loop.start()
    for _ in range(3):
        out = loop.step()
        assert out.state.state == "link_down" and not out.reading.valid
    loop.close()


def test_no_frames_and_not_executable_are_reported():
    class NoFrames:
        closed = False

        def read(self):
            return None

        def close(self):
            self.closed = True

    with ViscaEmulator() as emu:
        frames = NoFrames()
        loop = CameraLoop(CFG, ViscaCamera(emu.url), frames)
        loop.start()
        for _ in range(5):
            out = loop.step()
            assert not out.reading.valid and out.reading.status == "fault"
            assert out.state.link_ok
        loop.close()
        # a camera that refuses every command: the loop keeps reporting and retries
        emu.faults.not_executable = True
        loop = CameraLoop(CFG, ViscaCamera(emu.url), frames)
        loop.start()
        assert loop.mode == "searching" and loop.refused == 2  # zoom and first scan
        for _ in range(3):
            out = loop.step()
            assert out.state.state == "searching" and "not executable" in out.state.detail
            assert not out.reading.valid
        assert loop.refused == 5
        emu.faults.not_executable = False
        out = loop.step()
        assert "not executable" not in out.state.detail
        assert not loop._scan_pending
        for _ in range(60):  # reach 0°/-10°, dwell, then on to the next position (35° left)
            loop.step()
            time.sleep(0.02)
            if emu.state().pan_units < -100:
                break
        assert emu.state().pan_units < -100
        loop.close()
        assert frames.closed
