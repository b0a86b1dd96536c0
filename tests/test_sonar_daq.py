"""DAQ backends: nidaqmx task/channel construction (mocked), driver missing, sim faults."""

import types

import pytest
from nidaqmx.constants import Edge, LineGrouping, TimeUnits
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError, DaqNotFoundError

from pneurob.agents.sonar.config import SonarConfig
from pneurob.agents.sonar.daq import NidaqSonarDaq, SimulatedSonarDaq, make_daq
from pneurob.agents.sonar.errors import SonarDaqError
from pneurob.agents.sonar.procedure import SonarProcedure


class FakeChannel:
    def __init__(self):
        self.ci_two_edge_sep_first_term = None
        self.ci_two_edge_sep_second_term = None


class FakeCollection:
    def __init__(self, task, kind):
        self.task, self.kind = task, kind

    def add_do_chan(self, lines, line_grouping=None):
        self.task.log.append(("add_do_chan", lines, line_grouping))

    def add_di_chan(self, lines, line_grouping=None):
        self.task.log.append(("add_di_chan", lines, line_grouping))

    def add_ci_two_edge_sep_chan(self, counter, **kwargs):
        self.task.log.append(("add_ci_two_edge_sep_chan", counter, kwargs))
        self.task.channel = FakeChannel()
        return self.task.channel


class FakeTask:
    instances: list = []
    events: list = []

    def __init__(self, name=""):
        self.name, self.log, self.closed, self.channel = name, [], False, None
        self.read_value = 0.0123
        self.read_error = None
        self.di_levels = [False, False]
        self.do_channels = FakeCollection(self, "do")
        self.di_channels = FakeCollection(self, "di")
        self.ci_channels = FakeCollection(self, "ci")
        FakeTask.instances.append(self)

    def write(self, data):
        FakeTask.events.append((self.name, "write", list(data)))

    def start(self):
        FakeTask.events.append((self.name, "start"))

    def stop(self):
        FakeTask.events.append((self.name, "stop"))

    def read(self, timeout=None):
        FakeTask.events.append((self.name, "read", timeout))
        if self.name == "sonar-echo-lines":
            return list(self.di_levels)
        if self.read_error is not None:
            raise self.read_error
        return self.read_value

    def close(self):
        self.closed = True


@pytest.fixture
def fake_nidaqmx():
    FakeTask.instances, FakeTask.events = [], []
    return types.SimpleNamespace(Task=FakeTask)


def tasks_by_name():
    return {t.name: t for t in FakeTask.instances}


def test_real_nidaqmx_without_driver_gives_one_clear_line():
    with pytest.raises(SonarDaqError) as info:
        NidaqSonarDaq(SonarConfig(backend="nidaqmx"))
    message = str(info.value)
    assert "\n" not in message and "NI-DAQmx driver not installed" in message
    with pytest.raises(SonarDaqError, match="NI-DAQmx"):
        make_daq(SonarConfig(backend="nidaqmx"))


def test_driver_missing_on_task_creation_is_translated(fake_nidaqmx):
    def missing(name=""):
        raise DaqNotFoundError("Could not find an installation of NI-DAQmx.\nmore text")

    with pytest.raises(SonarDaqError, match="driver not installed"):
        NidaqSonarDaq(SonarConfig(), types.SimpleNamespace(Task=missing))


def test_tasks_and_channels_are_built_as_the_hardware_needs(fake_nidaqmx):
    config = SonarConfig(backend="nidaqmx")
    daq = NidaqSonarDaq(config, fake_nidaqmx)
    tasks = tasks_by_name()
    assert set(tasks) == {"sonar-init", "sonar-echo-0", "sonar-echo-1"}
    assert tasks["sonar-init"].log == [
        ("add_do_chan", "Dev1/port0/line0,Dev1/port0/line1", LineGrouping.CHAN_PER_LINE)]
    for i in (0, 1):
        task = tasks[f"sonar-echo-{i}"]
        (_, counter, kwargs), = task.log
        assert counter == config.counters[i]
        assert kwargs["first_edge"] == Edge.RISING and kwargs["second_edge"] == Edge.RISING
        assert kwargs["units"] == TimeUnits.SECONDS
        assert kwargs["max_val"] == config.timeout_s
        assert task.channel.ci_two_edge_sep_first_term == config.init_terminals[i]
        assert task.channel.ci_two_edge_sep_second_term == config.echo_terminals[i]
    assert ("sonar-init", "write", [False, False]) in FakeTask.events
    daq.close()
    assert all(t.closed for t in FakeTask.instances)


def test_ping_arms_counter_raises_init_reads_and_lowers_init(fake_nidaqmx):
    daq = NidaqSonarDaq(SonarConfig(), fake_nidaqmx)
    FakeTask.events.clear()
    assert daq.ping(1, 0.065) == pytest.approx(0.0123)
    assert FakeTask.events == [
        ("sonar-echo-1", "start"),
        ("sonar-init", "write", [False, True]),
        ("sonar-echo-1", "read", 0.065),
        ("sonar-init", "write", [False, False]),
        ("sonar-echo-1", "stop"),
    ]


def test_counter_timeout_is_no_echo(fake_nidaqmx):
    daq = NidaqSonarDaq(SonarConfig(), fake_nidaqmx)
    tasks_by_name()["sonar-echo-0"].read_error = DaqError(
        "timed out", DAQmxErrors.OPERATION_TIMED_OUT.value)
    assert daq.ping(0, 0.065) is None
    assert FakeTask.events[-2] == ("sonar-init", "write", [False, False])  # INIT back low


def test_other_daq_error_is_a_one_line_sonar_error_and_init_goes_low(fake_nidaqmx):
    daq = NidaqSonarDaq(SonarConfig(), fake_nidaqmx)
    tasks_by_name()["sonar-echo-0"].read_error = DaqError(
        "Device not responding\nlong explanation", -50103)
    with pytest.raises(SonarDaqError) as info:
        daq.ping(0, 0.065)
    assert "\n" not in str(info.value) and "sensor 0" in str(info.value)
    assert FakeTask.events[-2] == ("sonar-init", "write", [False, False])


def test_stuck_echo_line_is_detected_before_firing(fake_nidaqmx):
    config = SonarConfig(echo_di_lines=["Dev1/port1/line0", "Dev1/port1/line1"])
    daq = NidaqSonarDaq(config, fake_nidaqmx)
    tasks_by_name()["sonar-echo-lines"].di_levels = [False, True]
    with pytest.raises(SonarDaqError, match="ECHO line of sensor 1 stuck high"):
        daq.ping(1, 0.065)
    assert daq.ping(0, 0.065) == pytest.approx(0.0123)


class Clock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


class FixedWorld:
    def __init__(self, echo):
        self.echo, self.calls = echo, []

    def ping(self, pose, sensor, t):
        self.calls.append((pose, sensor, t))
        return self.echo


def test_sim_daq_blocks_for_the_echo_and_passes_the_pose():
    clock = Clock()
    world = FixedWorld(0.01)
    daq = SimulatedSonarDaq(world, lambda: (1, 2, 0.5), clock.now, clock.sleep)
    assert daq.ping(0, 0.065) == 0.01
    assert clock.t == pytest.approx(0.01)
    assert world.calls == [((1.0, 2.0, 0.5), 0, 0.0)]
    world.echo = 0.2
    assert daq.ping(1, 0.065) is None  # beyond the timeout
    with pytest.raises(SonarDaqError, match="sensor must be"):
        daq.ping(2, 0.065)


def test_sim_daq_faults_and_the_procedure_keeps_serving():
    clock = Clock()
    daq = SimulatedSonarDaq(FixedWorld(0.012), lambda: (0, 0, 0), clock.now, clock.sleep)
    proc = SonarProcedure.from_daq(SonarConfig(), daq, now=clock.now, sleep=clock.sleep)
    daq.stuck_echo[0] = True
    result = proc.measure()
    assert result.reading.status == "fault" and "stuck high" in result.error
    daq.stuck_echo[0] = False
    daq.dead = [True, True]
    assert proc.measure().reading.status == "no_echo"
    daq.dead = [False, False]
    daq.fail_after = 4
    assert proc.measure().reading.status == "fault"
    daq.fail_after = None
    assert proc.measure().reading.valid


def test_sim_daq_pose_failure_is_a_daq_error():
    def broken():
        raise RuntimeError("world state not attached")

    daq = SimulatedSonarDaq(FixedWorld(0.01), broken, Clock().now, Clock().sleep)
    with pytest.raises(SonarDaqError, match="no robot pose"):
        daq.ping(0, 0.065)
