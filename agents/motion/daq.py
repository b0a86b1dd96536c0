"""Motion's driver: the valve and bumper lines of the DAQ board, behind one interface.

Two backends and one factory (``open_digital_io``): the simulated board (a shared-memory
segment the world process reads and writes, with a real card's semantics: a line keeps its
last state when its writer dies) and the NI board through ``nidaqmx`` (thesis ch. 2:
PCI-6025E, valves V1-V4 and the bumper line BS, cable lines 21-25 of Fig. 3). Neither
imports the simulator: the simulated board is only a segment layout (blackboard/shm.py).
The supervisor uses ``drive_valves_safe`` when motion dies. The sonar's lines and counters
are its own driver (agents/sonar/daq.py); nothing else shares these lines.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Protocol

from pneurob.agents.motion.config import DaqConfig
from pneurob.blackboard import shm

SAFE_VALVES = (False,) * shm.VALVE_LINES  # all valves closed: feet down, slider at rest


class DaqError(RuntimeError):
    """The DAQ board or its driver failed; the message says which and why."""


class DigitalIO(Protocol):
    def write_valves(self, states: Sequence[bool]) -> None: ...
    def read_bumper(self) -> bool: ...
    def close(self) -> None: ...


class SimDigitalIO:
    """Valve and bumper lines in the simulated board's shared-memory segment."""

    def __init__(self, robot_id: str) -> None:
        try:
            self.segment = shm.attach_daq(robot_id)
        except shm.ShmLayoutError as exc:
            raise DaqError(f"simulated DAQ not available: {exc}") from None
        self.lines = self.segment["lines"]
        self.events = self.segment["valve_events"]
        self.head = self.segment["event_head"]

    def write_valves(self, states: Sequence[bool]) -> None:
        if len(states) != shm.VALVE_LINES:
            raise DaqError(f"expected {shm.VALVE_LINES} valve states, got {len(states)}")
        bits = [1 if s else 0 for s in states]
        self.lines[0:shm.VALVE_LINES] = bits
        head = int(self.head[0])
        slot = head % shm.VALVE_EVENTS
        self.events[2 * slot] = time.monotonic()
        self.events[2 * slot + 1] = float(bits[0] | bits[1] << 1 | bits[2] << 2 | bits[3] << 3)
        self.head[0] = head + 1  # published last: a reader never sees a half-written event

    def read_bumper(self) -> bool:
        return bool(self.lines[shm.BUMPER_LINE])

    def close(self) -> None:
        pass


class NidaqDigitalIO:
    """Valve outputs and the bumper input as two nidaqmx tasks on the configured lines."""

    def __init__(self, config: DaqConfig) -> None:
        try:
            import nidaqmx
            from nidaqmx.constants import LineGrouping
        except ImportError as exc:  # pragma: no cover - nidaqmx is a dependency
            raise DaqError(f"nidaqmx is not installed: {exc}") from None
        self._active_high = config.bumper_active_high
        try:
            self._out = nidaqmx.Task("pneurob-valves")
            for line in config.valve_lines:
                self._out.do_channels.add_do_chan(line, line_grouping=LineGrouping.CHAN_PER_LINE)
            self._in = nidaqmx.Task("pneurob-bumper")
            self._in.di_channels.add_di_chan(config.bumper_line,
                                             line_grouping=LineGrouping.CHAN_PER_LINE)
        except Exception as exc:
            raise DaqError(_describe_nidaq_error(exc)) from None

    def write_valves(self, states: Sequence[bool]) -> None:
        try:
            self._out.write([bool(s) for s in states], auto_start=True)
        except Exception as exc:
            raise DaqError(_describe_nidaq_error(exc)) from None

    def read_bumper(self) -> bool:
        try:
            level = bool(self._in.read())
        except Exception as exc:
            raise DaqError(_describe_nidaq_error(exc)) from None
        return level if self._active_high else not level

    def close(self) -> None:
        for task in (getattr(self, "_out", None), getattr(self, "_in", None)):
            if task is not None:
                try:
                    task.close()
                except Exception:
                    pass


def _describe_nidaq_error(exc: Exception) -> str:
    name = type(exc).__name__
    if name == "DaqNotFoundError":
        return ("NI-DAQmx driver not found on this machine (install NI-DAQmx or use "
                "motion.daq.backend = 'sim')")
    first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else name
    return f"nidaqmx: {first_line}"


def open_digital_io(config: DaqConfig, robot_id: str) -> DigitalIO:
    """The backend ``config.backend`` chooses (DaqError if it cannot be opened)."""
    if config.backend == "sim":
        return SimDigitalIO(robot_id)
    return NidaqDigitalIO(config)


def drive_valves_safe(config: DaqConfig, robot_id: str) -> None:
    """Put every valve line in its safe state, whoever owned it (the supervisor's duty)."""
    dio = open_digital_io(config, robot_id)
    try:
        dio.write_valves(SAFE_VALVES)
    finally:
        dio.close()
