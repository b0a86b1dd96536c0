"""The valve watchdog (issue 10): a motion agent that stops feeding it has its valves driven
safe by the board itself, on the NI card (a DAQmx watchdog task) and on the simulated one."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
from conftest import pid_alive

from pneurob.agents.motion import daq
from pneurob.agents.motion.config import DaqConfig
from pneurob.blackboard import shm


def test_simulated_watchdog_expires_without_feed_and_holds_the_valves_safe(daq_segment) -> None:
    robot_id, segment = daq_segment
    dio = daq.SimDigitalIO(robot_id, watchdog_s=0.05)
    dio.write_valves([True, True, False, False])
    fed = float(segment["watchdog"][daq.WD_FED])
    assert not shm.enforce_watchdog(segment, fed + 0.04)  # fed recently enough
    assert segment["lines"][0:4].tolist() == [1, 1, 0, 0]
    assert shm.enforce_watchdog(segment, fed + 0.2)  # starved: the board acts
    assert segment["lines"][0:4].tolist() == [0, 0, 0, 0]
    head = int(segment["event_head"][0])
    slot = (head - 1) % shm.VALVE_EVENTS
    events = segment["valve_events"]
    assert events[2 * slot] == pytest.approx(fed + 0.05)  # the world replays it at expiry
    assert events[2 * slot + 1] == 0.0
    assert dio.watchdog_expired_at() == pytest.approx(fed + 0.05)
    with pytest.raises(daq.DaqError, match="watchdog expired"):
        dio.write_valves([True, False, False, False])  # held safe, as on the card
    dio.write_valves([False] * 4)  # the safe state is always allowed
    dio.rearm_watchdog()
    assert dio.watchdog_expired_at() is None
    dio.write_valves([True, False, False, False])
    dio.feed_watchdog()
    assert not shm.enforce_watchdog(segment, time.monotonic())
    dio.close()  # an orderly close disarms it
    assert not shm.enforce_watchdog(segment, time.monotonic() + 10)


def test_supervisor_side_io_does_not_arm_the_watchdog(daq_segment) -> None:
    robot_id, segment = daq_segment
    daq.drive_valves_safe(DaqConfig(), robot_id)
    assert segment["watchdog"][daq.WD_TIMEOUT] == 0.0
    assert not shm.enforce_watchdog(segment, time.monotonic() + 10)


class FakeWatchdogTask:
    made: list = []

    def __init__(self, device_name, task_name="", timeout=10):
        self.device, self.name, self.timeout = device_name, task_name, timeout
        self.calls: list = []
        self.is_expired = False
        FakeWatchdogTask.made.append(self)

    def cfg_watchdog_do_expir_states(self, states):
        self.calls.append(("expir_states", list(states)))

    def start(self):
        self.calls.append(("start",))

    def reset_timer(self):
        self.calls.append(("reset_timer",))

    def expired(self):
        return self.is_expired

    def clear_expiration(self):
        self.calls.append(("clear_expiration",))
        self.is_expired = False

    def stop(self):
        self.calls.append(("stop",))

    def close(self):
        self.calls.append(("close",))


class FakeTask:
    def __init__(self, name=""):
        self.name = name
        self.do_channels = self.di_channels = self
        self.written: list = []

    def add_do_chan(self, line, line_grouping=None):
        pass

    def add_di_chan(self, line, line_grouping=None):
        pass

    def write(self, data, auto_start=True):
        self.written.append(list(data))

    def read(self):
        return False

    def close(self):
        pass


def test_nidaqmx_watchdog_task_drives_the_valve_lines_low(monkeypatch) -> None:
    import nidaqmx
    import nidaqmx.system.watchdog as watchdog_module
    from nidaqmx.constants import Level
    from nidaqmx.types import DOExpirationState

    FakeWatchdogTask.made.clear()
    monkeypatch.setattr(nidaqmx, "Task", FakeTask)
    monkeypatch.setattr(watchdog_module, "WatchdogTask", FakeWatchdogTask)
    config = DaqConfig(backend="nidaqmx")
    dio = daq.open_digital_io(config, "r1", watchdog=True)
    (wd,) = FakeWatchdogTask.made
    assert (wd.device, wd.timeout) == ("Dev1", 0.1)  # the default timeout, 100 ms
    assert wd.calls[0] == ("expir_states", [DOExpirationState(line, Level.LOW)
                                            for line in config.valve_lines])
    assert wd.calls[1] == ("start",)
    dio.feed_watchdog()
    assert wd.calls[-1] == ("reset_timer",)
    dio.feed_watchdog()  # within a tenth of the timeout: no second driver call
    assert wd.calls.count(("reset_timer",)) == 1
    wd.is_expired = True
    time.sleep(0.011)
    dio.feed_watchdog()
    assert dio.watchdog_expired_at() is not None
    dio.rearm_watchdog()
    assert ("clear_expiration",) in wd.calls and dio.watchdog_expired_at() is None
    dio.close()
    assert wd.calls[-2:] == [("stop",), ("close",)]
    FakeWatchdogTask.made.clear()
    daq.drive_valves_safe(config, "r1")  # the supervisor's write creates no watchdog
    assert FakeWatchdogTask.made == []


# --- on the running robot ----------------------------------------------------------------

SLOW_DRIVE = {"world": {"scenario": "empty"},
              # the supervisor's hang verdict far away: only the watchdog can close the valves
              "supervisor": {"hang_timeout_s": 10.0, "unresponsive_s": 20.0},
              "motion": {"moves": {"forward": [
                  {"name": "lift", "valves": [1], "duration_s": 0.3},
                  {"name": "drive", "valves": [1, 2], "duration_s": 40.0,
                   "collision_possible": True, "drive": True},
                  {"name": "lower", "valves": [], "duration_s": 0.3}]}}}


def test_stopped_motion_has_its_valves_closed_by_the_watchdog(robot_factory) -> None:
    r = robot_factory(SLOW_DRIVE)
    pid = r.wait_running()["agents"]["motion"]["pid"]
    lines = r.daq()["lines"]
    seq = r.publish_move("forward")
    deadline = time.monotonic() + 10
    while lines[0:4].tolist() != [1, 1, 0, 0]:
        assert time.monotonic() < deadline
        time.sleep(0.001)
    os.kill(pid, signal.SIGSTOP)
    try:
        stopped = time.monotonic()
        while lines[0:4].any():
            # generous (a loaded CI machine): the figure itself is measured by bench.foundation
            assert time.monotonic() - stopped < 3.0, "valves still open with motion stopped"
            time.sleep(0.001)
        assert r.wait_running()["agents"]["motion"]["pid"] == pid  # nobody killed it yet
    finally:
        os.kill(pid, signal.SIGCONT)
    log = [json.loads(line) for line in
           (r.dir / "logs" / "world.jsonl").read_text().splitlines()]
    assert any("valve watchdog expired" in e.get("event", "") for e in log)
    # the resumed agent finds the board holding the valves safe and aborts the move
    result = r.result(seq, timeout=10)
    assert result.outcome == "aborted" and "watchdog" in result.detail
    assert pid_alive(pid)
    assert r.move("backward").outcome == "completed"  # re-armed for the next move
