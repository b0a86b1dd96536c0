"""The Fig. 26 procedure over a scripted ping: statistics, timing and every fault."""

import math

import msgspec
import pytest

from pneurob.agents.sonar.config import SonarConfig
from pneurob.agents.sonar.errors import SonarDaqError
from pneurob.agents.sonar.physics import speed_of_sound
from pneurob.agents.sonar.procedure import SonarProcedure
from pneurob.blackboard.robot import RobotGeometry
from pneurob.blackboard.schemas import SonarReading

C = speed_of_sound(293.0)
E = 0.08
GEOM = RobotGeometry()


class Clock:
    def __init__(self):
        self.t = 100.0

    def now(self):
        return self.t

    def sleep(self, dt):
        assert dt >= 0
        self.t += dt


def echo_for(r):
    return 2 * r / C


class Script:
    """ping(sensor) from a per-sensor list of ranges (None = no echo), cycling."""

    def __init__(self, clock, left, right, raise_at=None):
        self.clock, self.ranges, self.raise_at = clock, {0: list(left), 1: list(right)}, raise_at
        self.calls, self.fire_times, self.i = [], [], {0: 0, 1: 0}

    def __call__(self, sensor):
        self.calls.append(sensor)
        self.fire_times.append(self.clock.now())
        if self.raise_at is not None and len(self.calls) == self.raise_at:
            raise SonarDaqError("sonar: DAQ error on sensor 1: boom")
        seq = self.ranges[sensor]
        r = seq[self.i[sensor] % len(seq)]
        self.i[sensor] += 1
        if r is None:
            self.clock.sleep(0.065)
            return None
        if isinstance(r, str):
            return float(r)  # raw value, e.g. "nan"
        self.clock.sleep(echo_for(r))
        return echo_for(r)


def make(left, right, raise_at=None, **cfg):
    clock = Clock()
    script = Script(clock, left, right, raise_at)
    config = SonarConfig(**cfg)
    return SonarProcedure(config, script, GEOM, clock.now, clock.sleep), script, clock


def test_constant_ranges_give_the_exact_triangulation():
    x, y = 2.0, 0.1
    r_l, r_r = math.hypot(x, y - E), math.hypot(x, y + E)
    proc, script, _ = make([r_l], [r_r])
    result = proc.measure(cycle_seq=7)
    reading = result.reading
    assert reading.valid and reading.status == "ok" and reading.cycle_seq == 7
    assert result.pair_distance == pytest.approx(math.hypot(x, y))
    assert result.pair_angle == pytest.approx(math.atan2(y, x))
    px = x + GEOM.sonar_offset_m
    assert reading.distance == pytest.approx(math.hypot(px, y))
    assert reading.angle == pytest.approx(math.atan2(y, px))
    assert reading.sigma_distance > 0 and reading.sigma_angle > 0  # floors, never zero
    cfg = proc.config
    n = (cfg.initial_rounds + cfg.further_rounds) * cfg.pings_per_series * 2
    assert len(result.pings) == n == reading.pings_used
    assert result.angle_trusted


def test_right_sensor_fires_first_and_recycle_is_respected():
    proc, script, _ = make([2.0], [2.0])
    proc.measure()
    proc.measure()
    assert script.calls[:6] == [1, 1, 1, 0, 0, 0]
    gaps = [b - a for a, b in zip(script.fire_times, script.fire_times[1:], strict=False)]
    assert min(gaps) >= 0.050 - 1e-12


def test_three_sigma_gate_rejects_late_outliers_but_keeps_initial_spread():
    # pings_per_series=1: each round's ranges are exactly the scripted ones
    base = [2.00, 2.01, 1.99, 2.00]
    left = base + [2.00, 2.60, 2.01, 1.99]  # round 6 is an outlier (a late echo)
    proc, _, _ = make(left, left, pings_per_series=1, initial_rounds=4, further_rounds=4)
    result = proc.measure()
    fixes = [f.distance for f in result.fixes]
    first = fixes[:4]
    mean = sum(first) / 4
    sigma = math.sqrt(sum((v - mean) ** 2 for v in first) / 3)
    accepted = first + [v for v in fixes[4:] if abs(v - mean) <= 3 * sigma]
    assert len(accepted) == 7  # the 2.60 round is out
    assert result.pair_distance == pytest.approx(sum(accepted) / 7)
    m = sum(accepted) / 7
    assert result.pair_sigma_distance == pytest.approx(
        math.sqrt(sum((v - m) ** 2 for v in accepted) / 6))


def test_an_outlier_in_the_first_rounds_widens_sigma_and_stays():
    left = [2.0, 2.6, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    proc, _, _ = make(left, left, pings_per_series=1)
    result = proc.measure()
    assert result.pair_sigma_distance > 0.2  # large sigma: presumably an over-estimate
    assert result.pair_distance > 2.05


def test_series_mean_ignores_pings_outside_40cm_to_10m():
    proc, _, _ = make([2.0, 0.2, 10.5], [2.0, 2.0, 2.0])
    result = proc.measure()
    statuses = [p.status for p in result.pings if p.sensor == 0]
    assert statuses.count("out_of_range") == len(statuses) // 3 * 2
    assert result.pair_angle == pytest.approx(0.0, abs=1e-9)


def test_different_objects_gives_nearer_distance_and_4_degrees():
    proc, _, _ = make([1.2], [2.5])
    result = proc.measure()
    assert result.reading.different_objects
    assert result.pair_sigma_angle >= math.radians(4)  # no angle information
    assert result.pair_distance == pytest.approx(1.2)
    assert result.pair_angle == pytest.approx(math.radians(4))
    assert result.reading.angle > 0


def test_no_echo_is_an_invalid_reading_without_numbers():
    proc, _, _ = make([None], [None])
    result = proc.measure()
    r = result.reading
    assert not r.valid and r.status == "no_echo"
    assert r.distance is r.angle is r.sigma_distance is None
    assert all(p.status == "no_echo" and p.distance is None for p in result.pings)


def test_only_out_of_range_echoes_report_out_of_range():
    proc, _, _ = make([0.2], [0.25])
    assert proc.measure().reading.status == "out_of_range"


def test_echo_after_the_timeout_counts_as_no_echo():
    proc, _, _ = make([11.5], [11.5])  # 67 ms > 65 ms timeout
    result = proc.measure()
    assert result.reading.status == "no_echo"
    assert {p.status for p in result.pings} == {"no_echo"}


def test_one_silent_sensor_falls_back_to_the_other():
    proc, _, _ = make([None], [1.8])
    result = proc.measure()
    assert result.reading.valid and result.reading.different_objects
    assert result.pair_angle == pytest.approx(-math.radians(4))


def test_nan_echo_from_a_backend_is_ignored():
    proc, _, _ = make(["nan", 2.0], [2.0])
    result = proc.measure()
    assert result.reading.valid
    assert any(p.status == "invalid" for p in result.pings)


def test_daq_error_mid_series_gives_a_fault_reading_and_the_procedure_keeps_serving():
    proc, script, _ = make([2.0], [2.0], raise_at=5)
    result = proc.measure()
    assert not result.reading.valid and result.reading.status == "fault"
    assert "boom" in result.error
    assert result.pings[-1].status == "fault"
    script.raise_at = None
    assert proc.measure().reading.valid


def test_nan_temperature_gives_an_invalid_reading_and_no_ping():
    proc, script, _ = make([2.0], [2.0])
    result = proc.measure(temperature_k=math.nan)
    assert result.reading.status == "invalid" and not result.reading.valid
    assert "temperature" in result.error and script.calls == []
    assert proc.measure().reading.valid


def test_temperature_argument_scales_the_ranges():
    proc, _, _ = make([2.0], [2.0])
    warm = proc.measure(temperature_k=313.0)
    r = 2.0 * math.sqrt(313.0 / 293.0)
    assert warm.pair_distance == pytest.approx(math.sqrt(r * r - E * E), rel=1e-9)


def test_calibration_correction_applies_to_each_range():
    proc, _, _ = make([2.0], [2.0], calib_slope=0.99, calib_offset_m=-0.01)
    r = 0.99 * 2.0 - 0.01
    assert proc.measure().pair_distance == pytest.approx(math.sqrt(r * r - E * E))


def test_continuous_mode_and_readings_round_trip_through_the_schema():
    proc, _, _ = make([2.0], [2.0])
    results = list(proc.measurements(stop=_stop_after(3)))
    assert [r.reading.cycle_seq for r in results] == [0, 1, 2]
    stamps = [r.reading.stamp for r in results]
    assert stamps == sorted(stamps)
    wire = msgspec.json.encode(results[0].reading)
    assert msgspec.json.decode(wire, type=SonarReading) == results[0].reading


def _stop_after(n):
    count = {"n": 0}

    def stop():
        count["n"] += 1
        return count["n"] > n

    return stop
