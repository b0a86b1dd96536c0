"""Bad input to the fusion: clear FusionError, defined state, never NaN in an estimate."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import pytest

from pneurob.agents.fusion.config import RULES_DIR, FusionConfig
from pneurob.agents.fusion.fusion import Fusion, FusionError
from pneurob.blackboard.schemas import AbstractReading, FusionEstimate, MoveResult, SonarReading


def _good(source="sonar", **kw):
    base = dict(stamp=1.0, source=source, valid=True, distance=2.0, sigma_distance=0.02,
                angle=0.01, sigma_angle=0.01)
    base.update(kw)
    cls = SonarReading if source == "sonar" else AbstractReading
    return cls(**base)


def _finite_everywhere(e: FusionEstimate) -> None:
    raw = msgspec.json.encode(e)  # msgspec refuses nothing; check the numbers ourselves
    for r in (e.target, e.obstacle):
        for v in (r.distance, r.sigma_distance, r.angle, r.sigma_angle):
            assert v is None or math.isfinite(v)
    for w in e.weights.values():
        assert all(math.isfinite(x) for x in w.values())
    for f in e.firing.values():
        assert all(math.isfinite(x) for x in f)
    msgspec.json.decode(raw, type=FusionEstimate)


@pytest.mark.parametrize("field,value,msg", [
    ("distance", math.nan, "distance must be a finite"),
    ("distance", math.inf, "distance must be a finite"),
    ("distance", -1.0, "distance must be >= 0"),
    ("sigma_distance", 0.0, "sigma must be > 0"),
    ("sigma_distance", -0.1, "sigma must be > 0"),
    ("sigma_angle", math.nan, "sigma_angle must be a finite"),
    ("angle", 4.0, "outside"),
    ("angle", -math.inf, "angle must be a finite"),
    ("distance", None, "distance must be a finite"),
    ("stamp", math.nan, "stamp must be finite"),
])
def test_bad_reading_is_rejected_and_cleared(field, value, msg):
    f = Fusion()
    f.on_reading(_good())
    f.on_reading(_good("camera", distance=2.05, sigma_distance=0.08))
    r = _good()
    setattr(r, field, value)  # bypasses __post_init__, as direct API use can
    with pytest.raises(FusionError, match=msg):
        f.on_reading(r)
    assert f.readings["sonar"] is None and f.rejected == 1
    e = f.estimate(1.0)
    _finite_everywhere(e)
    assert e.target.valid and e.weights["target_distance"]["sonar"] == 0.0


def test_schema_itself_rejects_nan_and_zero_sigma():
    with pytest.raises(ValueError):
        _good(distance=math.nan)
    with pytest.raises(ValueError):
        _good(sigma_distance=0.0)


def test_unknown_source_and_wrong_types():
    f = Fusion()
    with pytest.raises(FusionError, match="unknown source"):
        f.on_reading(_good("lidar"))
    with pytest.raises(FusionError, match="AbstractReading"):
        f.on_reading("sonar 2 m", kind="sonar")  # type: ignore[arg-type]
    with pytest.raises(FusionError, match="MoveResult"):
        f.on_move_result({"move": "forward"})  # type: ignore[arg-type]


def test_unknown_move_in_result():
    f = Fusion()
    with pytest.raises(FusionError, match="unknown move"):
        f.on_move_result(MoveResult(seq=1, move="jump", outcome="completed"))
    # a non-displacing outcome is ignored whatever the move says
    f.on_move_result(MoveResult(seq=2, move="jump", outcome="refused"))


@pytest.mark.parametrize("now", [math.nan, math.inf, "soon"])
def test_bad_clock(now):
    with pytest.raises(FusionError, match="now must be"):
        Fusion().estimate(now)


def test_no_clock():
    with pytest.raises(FusionError, match="needs now"):
        Fusion().estimate()
    assert Fusion(now=lambda: 3.0).estimate().stamp == 3.0


def test_future_and_old_readings_are_ignored_not_fatal():
    f = Fusion(FusionConfig(max_reading_age_s=0.5))
    f.on_reading(_good(stamp=100.0))
    e = f.estimate(1.0)
    assert not e.obstacle.valid and not e.target.valid
    _finite_everywhere(e)


def test_extreme_but_legal_values_give_finite_output():
    f = Fusion()
    f.on_reading(_good(distance=0.0, sigma_distance=1e-9, angle=math.pi, sigma_angle=1e-9))
    f.on_reading(_good("camera", distance=1e6, sigma_distance=1e6, angle=-math.pi,
                       sigma_angle=10.0))
    _finite_everywhere(f.estimate(1.0))


def test_bad_config_values():
    with pytest.raises(FusionError, match="aggregation"):
        Fusion(FusionConfig(aggregation="mean"))
    with pytest.raises(FusionError, match="gate_sigma_factor"):
        Fusion(FusionConfig(gate_sigma_factor=0.0))
    with pytest.raises(FusionError, match="max_reading_age_s"):
        Fusion(FusionConfig(max_reading_age_s=math.nan))
    with pytest.raises(FusionError, match="sigma_m"):
        Fusion(FusionConfig(prediction_sigma_m=-0.02))
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"no_such_field": 1}, FusionConfig)


def test_wrong_aggregation_is_refused_when_the_configuration_loads():
    from pneurob.system.config import ConfigError, config_from_dict

    with pytest.raises(msgspec.ValidationError, match="aggregation"):
        msgspec.convert({"aggregation": "mean"}, FusionConfig)
    with pytest.raises(ConfigError, match="aggregation"):
        config_from_dict({"fusion": {"aggregation": "mean"}})
    assert config_from_dict({"fusion": {"aggregation": "max"}}).fusion.aggregation == "max"


def _rule_copy(tmp_path: Path, name: str, old: str, new: str) -> Path:
    (tmp_path / "terms.toml").write_text((RULES_DIR / "terms.toml").read_text())
    p = tmp_path / f"{name}.toml"
    text = (RULES_DIR / f"{name}.toml").read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old,new,msg", [
    ("k_us IS large", "k_us IS huge", "no term 'huge'"),
    ("IF us_distance IS small", "IF us_dist IS small", "unknown input 'us_dist'"),
    ("k_pt = {", 'k_lidar = { universe = [0, 1], terms = "weight" }\nk_pt = {',
     "not weights of sources"),
    ('include = ["terms.toml"]', 'include = ["missing.toml"]', "not found"),
    ('terms = "distance" }', 'terms = "distances" }', "unknown term set"),
    ("rules = [", "rules = [[", "not valid TOML"),
])
def test_rule_file_errors_are_clear(tmp_path, old, new, msg):
    p = _rule_copy(tmp_path, "target_distance", old, new)
    with pytest.raises(FusionError, match=msg):
        Fusion(FusionConfig(target_distance_rules=str(p)))


def test_bad_shape_in_terms_file(tmp_path):
    p = _rule_copy(tmp_path, "obstacle_angle", "name", "name")
    terms = (tmp_path / "terms.toml").read_text()
    (tmp_path / "terms.toml").write_text(
        terms.replace("medium = { triangle = [0.02, 0.06, 0.15] }",
                      "medium = { triangle = [0.06, 0.02, 0.15] }"))
    with pytest.raises(FusionError, match=r"sets\.distance_sigma\.medium.*a <= b <= c <= d"):
        Fusion(FusionConfig(obstacle_angle_rules=str(p)))
