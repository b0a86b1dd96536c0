"""DAQ backends of the sonar pair: NI-DAQmx hardware and the simulated world.

Both expose ``ping(sensor, timeout_s) -> echo time (s) | None`` and ``close()``: raise INIT
of one Polaroid 6500 module, time INIT rising -> ECHO rising, lower INIT. ``None`` means no
echo within the timeout; hardware failures raise SonarDaqError with a one-line message.
Sensor 0 is the left module, 1 the right (blackboard.schemas.SonarPing).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any, Protocol

from pneurob.blackboard.robot import RobotGeometry

from .config import SonarConfig
from .errors import SonarDaqError

Pose = tuple[float, float, float]


class SonarDaq(Protocol):
    def ping(self, sensor: int, timeout_s: float) -> float | None: ...

    def close(self) -> None: ...


def _check_sensor(sensor: int) -> None:
    if sensor not in (0, 1):
        raise SonarDaqError(f"sensor must be 0 (left) or 1 (right), got {sensor!r}")


class NidaqSonarDaq:
    """The real backend: one DO task for both INIT lines, one CI task per echo counter.

    Each counter channel measures the two-edge separation INIT rising -> ECHO rising
    (``add_ci_two_edge_sep_chan``, both edges rising; ch. 4 "Realisation": the DAQ's
    20 MHz counter times the echo). The INIT line is wired to the counter's first
    terminal, ECHO to its second. Optional DI lines on ECHO detect a stuck-high line.
    """

    def __init__(self, config: SonarConfig, nidaqmx_module: Any = None) -> None:
        if nidaqmx_module is None:
            import nidaqmx as nidaqmx_module
        self._nx = nidaqmx_module
        from nidaqmx.constants import Edge, LineGrouping, TimeUnits
        from nidaqmx.errors import DaqNotFoundError

        self._tasks: list[Any] = []
        self._state = [False, False]
        try:
            self._init = self._task("sonar-init")
            self._init.do_channels.add_do_chan(
                ",".join(config.init_lines), line_grouping=LineGrouping.CHAN_PER_LINE
            )
            self._echo = []
            for i, counter in enumerate(config.counters):
                task = self._task(f"sonar-echo-{i}")
                channel = task.ci_channels.add_ci_two_edge_sep_chan(
                    counter,
                    min_val=config.min_echo_s,
                    max_val=config.timeout_s,
                    units=TimeUnits.SECONDS,
                    first_edge=Edge.RISING,
                    second_edge=Edge.RISING,
                )
                channel.ci_two_edge_sep_first_term = config.init_terminals[i]
                channel.ci_two_edge_sep_second_term = config.echo_terminals[i]
                self._echo.append(task)
            self._echo_di = None
            if config.echo_di_lines:
                self._echo_di = self._task("sonar-echo-lines")
                self._echo_di.di_channels.add_di_chan(
                    ",".join(config.echo_di_lines), line_grouping=LineGrouping.CHAN_PER_LINE
                )
            self._init.write([False, False])
        except DaqNotFoundError:
            self.close()
            raise SonarDaqError(
                "sonar: NI-DAQmx driver not installed (install NI-DAQmx or set "
                "[sonar] backend = \"sim\")"
            ) from None
        except SonarDaqError:
            self.close()
            raise
        except Exception as exc:  # nidaqmx raises DaqError subclasses with long texts
            self.close()
            raise SonarDaqError(f"sonar: DAQ setup failed: {_one_line(exc)}") from None

    def _task(self, name: str) -> Any:
        task = self._nx.Task(name)
        self._tasks.append(task)
        return task

    def _set_init(self, sensor: int, high: bool) -> None:
        self._state[sensor] = high
        self._init.write(list(self._state))

    def ping(self, sensor: int, timeout_s: float) -> float | None:
        from nidaqmx.error_codes import DAQmxErrors
        from nidaqmx.errors import DaqError

        _check_sensor(sensor)
        timeouts = {DAQmxErrors.OPERATION_TIMED_OUT, DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE}
        try:
            if self._echo_di is not None:
                levels = self._echo_di.read()
                if levels[sensor]:
                    raise SonarDaqError(f"sonar: ECHO line of sensor {sensor} stuck high")
            task = self._echo[sensor]
            task.start()  # arm the counter before the first edge (INIT rising)
            try:
                self._set_init(sensor, True)
                try:
                    value = task.read(timeout=timeout_s)
                except DaqError as exc:
                    if exc.error_type in timeouts:
                        return None
                    raise
            finally:
                self._set_init(sensor, False)
                task.stop()
        except SonarDaqError:
            raise
        except Exception as exc:
            raise SonarDaqError(f"sonar: DAQ error on sensor {sensor}: {_one_line(exc)}") from None
        return float(value)

    def close(self) -> None:
        for task in reversed(self._tasks):
            with contextlib.suppress(Exception):  # closing is best effort
                task.close()
        self._tasks.clear()


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


class SimulatedSonarDaq:
    """The simulated backend: echo times from ``sim.sonar_model.SonarWorld``.

    ``pose()`` gives the robot's true pose (x, y, theta) in the world, fed by the world
    process. ``now``/``sleep`` are the (possibly scaled) clock: a ping blocks for the echo
    time, as the counter read does on hardware. Faults can be injected for tests and
    drills: ``stuck_echo[sensor]`` (ECHO held high), ``dead[sensor]`` (ECHO never rises),
    ``fail_after`` (a DAQ error after that many more pings).
    """

    def __init__(
        self,
        world: Any,
        pose: Callable[[], Pose],
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        injected: Callable[[], tuple[bool, bool]] | None = None,
    ) -> None:
        self.world = world
        self.injected = injected  # (silent, error) from the simulated board's fault lines
        self.pose = pose
        self._now = now
        self._sleep = sleep
        self.stuck_echo = [False, False]
        self.dead = [False, False]
        self.fail_after: int | None = None
        self.pings = 0

    def ping(self, sensor: int, timeout_s: float) -> float | None:
        _check_sensor(sensor)
        if self.fail_after is not None:
            if self.fail_after <= 0:
                raise SonarDaqError(f"sonar: DAQ error on sensor {sensor}: simulated fault")
            self.fail_after -= 1
        if self.stuck_echo[sensor]:
            raise SonarDaqError(f"sonar: ECHO line of sensor {sensor} stuck high")
        silent, error = self.injected() if self.injected else (False, False)
        if error:
            raise SonarDaqError(f"sonar: DAQ error on sensor {sensor}: simulated board fault line")
        self.pings += 1
        try:
            pose = tuple(float(v) for v in self.pose())
        except Exception as exc:
            raise SonarDaqError(f"sonar: no robot pose from the world: {_one_line(exc)}") from None
        echo = self.world.ping(pose, sensor, self._now())
        if self.dead[sensor] or silent:
            echo = None
        if echo is None or echo > timeout_s:
            self._sleep(timeout_s)
            return None
        self._sleep(echo)
        return echo

    def close(self) -> None:
        pass


def make_daq(
    config: SonarConfig,
    pose: Callable[[], Pose] | None = None,
    scenario: Any = None,
    geometry: RobotGeometry | None = None,
    now: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    *,
    robot_id: str | None = None,
    scenario_name: str | None = None,
) -> SonarDaq:
    """The one factory: the backend ``config.backend`` selects (SonarDaqError if it fails).

    The simulator is imported only for the simulated backend. Its room is ``scenario`` or
    the named one (default "empty"); the robot pose is ``pose``, or the running world's true
    pose when ``robot_id`` is given, else the room's start pose.
    """
    if config.backend == "nidaqmx":
        return NidaqSonarDaq(config)
    from pneurob.blackboard import shm
    from pneurob.blackboard.shm import ShmLayoutError
    from pneurob.sim.scenario import ScenarioError, load_scenario
    from pneurob.sim.sonar_model import SonarWorld
    from pneurob.sim.true_pose import TruePose

    try:
        if scenario is None:
            scenario = load_scenario(scenario_name or "empty")
        if pose is None and robot_id is not None:
            pose = TruePose(robot_id)
    except (ScenarioError, ShmLayoutError) as exc:
        raise SonarDaqError(f"sonar: simulated backend: {exc}") from None
    if pose is None:
        start = scenario.start
        def pose() -> Pose:
            return (start.x, start.y, start.theta)
    world = SonarWorld(scenario, geometry, seed=config.sim_seed)
    injected = None
    if isinstance(pose, TruePose):  # a running simulated robot: honour its board's fault lines
        lines = pose.segment["lines"]

        def injected() -> tuple[bool, bool]:
            return bool(lines[shm.FAULT_SONAR_SILENT]), bool(lines[shm.FAULT_SONAR_ERROR])
    return SimulatedSonarDaq(world, pose, now=now, sleep=sleep, injected=injected)
