"""Start-up order and priorities (issue 10): an agent that needs another's output waits for
it (bounded, with a clear state) instead of crashing; each agent gets its configured nice."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

from conftest import free_port, write_config

from pneurob.blackboard.bus import Bus
from pneurob.sim.true_pose import TruePose
from pneurob.system.config import load_config


def publish_pose(segment, after: float) -> threading.Thread:
    def later() -> None:
        time.sleep(after)
        segment.write_begin()
        segment["truth"][0:3] = (1.0, 2.0, 0.5)
        segment["truth"][7] = 1.0
        segment.write_end()

    thread = threading.Thread(target=later)
    thread.start()
    return thread


def test_true_pose_waits_for_the_world_and_gives_up_when_bounded(daq_segment) -> None:
    robot_id, segment = daq_segment
    pose = TruePose(robot_id)
    assert not pose.wait_published(timeout=0.1)  # bounded: no world, no pose
    thread = publish_pose(segment, 0.3)
    assert pose.wait_published(timeout=10)
    thread.join()
    assert pose() == (1.0, 2.0, 0.5)


def test_camera_started_before_the_world_waits_instead_of_crashing(tmp_path, daq_segment) -> None:
    robot_id, segment = daq_segment
    port = free_port()
    path = write_config(tmp_path, {})
    config = load_config(path, robot_id=robot_id, port=port)
    router = Bus(config.bus, mode="router")
    proc = subprocess.Popen([sys.executable, "-m", "pneurob.agents.camera.process", "--config",
                             str(path), "--robot-id", robot_id, "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        log = tmp_path / "logs" / "camera.jsonl"
        deadline = time.monotonic() + 60
        while not (log.exists() and '"waiting"' in log.read_text()):
            assert proc.poll() is None, f"camera exited: {proc.stderr.read()}"
            assert time.monotonic() < deadline, "camera never said it was waiting"
            time.sleep(0.1)
        waiting = [json.loads(line) for line in log.read_text().splitlines()
                   if '"waiting"' in line]
        assert waiting[0]["waiting_for"] == "the world process's robot pose"
        publish_pose(segment, 0.0).join()
        while "camera" not in router.alive_agents(timeout=0.5):
            assert proc.poll() is None, f"camera exited: {proc.stderr.read()}"
            assert time.monotonic() < deadline, "camera never came up after the pose"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        router.close()


def test_each_agent_gets_its_configured_nice_not_the_supervisors(robot_factory) -> None:
    r = robot_factory({"supervisor": {"agents": {"world": {"nice": 0}, "motion": {"nice": 3}}}})
    status = r.wait_running()
    assert os.getpriority(os.PRIO_PROCESS, status["agents"]["world"]["pid"]) == 0
    assert os.getpriority(os.PRIO_PROCESS, status["agents"]["motion"]["pid"]) == 3
    if os.geteuid() == 0:  # only then could the supervisor raise its own priority to -5
        assert os.getpriority(os.PRIO_PROCESS, r.proc.pid) == -5
