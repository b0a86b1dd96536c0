"""Unit tests of the fuzzy toolkit: shapes, sup–min firing, inference, rule parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneurob.agents.fusion.fuzzy import (
    FuzzyError,
    FuzzySystem,
    Gaussian,
    PiecewiseLinear,
    Singleton,
    Trapezoid,
    Triangle,
    Variable,
    _refined_supmin,
    firing_degrees,
    gaussian_firing,
    parse_rule,
)

INF = math.inf


def test_shapes_values():
    t = Triangle(0, 1, 3)
    assert t(np.array([-1, 0, 0.5, 1, 2, 3, 4])).tolist() == [0, 0, 0.5, 1, 0.5, 0, 0]
    z = Trapezoid(0, 1, 2, 4)
    assert z(np.array([0.5, 1.5, 3.0, 5.0])).tolist() == [0.5, 1.0, 0.5, 0.0]
    left = Trapezoid(-INF, -INF, 1, 2)
    assert left(np.array([-100, 1, 1.5, 3])).tolist() == [1, 1, 0.5, 0]
    right = Trapezoid(1, 2, INF, INF)
    assert right(np.array([0, 1.5, 100])).tolist() == [0, 0.5, 1]
    g = Gaussian(1.0, 0.5)
    assert g(1.0) == 1.0 and g(1.5) == pytest.approx(math.exp(-0.5))
    assert Singleton(2.0)(np.array([1.0, 2.0])).tolist() == [0.0, 1.0]
    p = PiecewiseLinear((0, 1, 2), (0.2, 1.0, 0.0))
    assert p(np.array([-5, 0.5, 1.5, 9])).tolist() == pytest.approx([0.2, 0.6, 0.5, 0.0])


@pytest.mark.parametrize("bad", [
    lambda: Triangle(2, 1, 3), lambda: Trapezoid(0, 2, 1, 3), lambda: Gaussian(0, 0),
    lambda: Gaussian(0, -1), lambda: Gaussian(math.nan, 1), lambda: Trapezoid(-INF, 0, 1, 2),
    lambda: PiecewiseLinear((0, 0), (0, 1)), lambda: PiecewiseLinear((0, 1), (0, 2)),
    lambda: Singleton(math.inf), lambda: Triangle(0, INF, INF),
])
def test_bad_shapes_raise(bad):
    with pytest.raises(FuzzyError):
        bad()


def test_gaussian_closed_form_matches_general_path():
    rng = np.random.default_rng(1)
    for _ in range(200):
        m1, m2 = rng.uniform(-5, 5, 2)
        s1, s2 = rng.uniform(0.05, 2.0, 2)
        exact = gaussian_firing(m1, s1, m2, s2)
        general = _refined_supmin(Gaussian(m1, s1), [Gaussian(m2, s2)])[0]
        assert general == pytest.approx(exact, abs=2e-3)
        # the public path picks the closed form for two Gaussians
        assert firing_degrees(Gaussian(m1, s1), [Gaussian(m2, s2)])[0] == pytest.approx(exact)


def test_supmin_trapezoid_fast_path_against_brute_force():
    rng = np.random.default_rng(2)
    for _ in range(100):
        a, b, c, d = np.sort(rng.uniform(0, 10, 4))
        terms = [Trapezoid(a, b, c, d), Trapezoid(-INF, -INF, a, b), Trapezoid(c, d, INF, INF)]
        m, s = rng.uniform(-1, 11), rng.uniform(0.01, 1.5)
        x = np.linspace(m - 8 * s, m + 8 * s, 400001)
        g = np.exp(-0.5 * ((x - m) / s) ** 2)
        brute = [float(np.max(np.minimum(g, t(x)))) for t in terms]
        exact = [t.supmin_gaussian(m, s) for t in terms]
        general = _refined_supmin(Gaussian(m, s), terms)
        assert exact == pytest.approx(brute, abs=2e-5)  # brute force grid step ~ 4e-5 σ
        assert general == pytest.approx(exact, abs=1e-4)
        assert all(e >= b - 1e-9 for e, b in zip(exact, brute, strict=True))  # a true sup


def test_supmin_vertical_edges_and_cores():
    edge = Trapezoid(2, 2, 3, 3)
    assert edge.supmin_gaussian(1.0, 0.5) == pytest.approx(math.exp(-2))
    assert edge.supmin_gaussian(4.0, 0.5) == pytest.approx(math.exp(-2))
    assert edge.supmin_gaussian(2.5, 0.01) == 1.0
    assert Trapezoid(-INF, -INF, 0, 1).supmin_gaussian(-50, 1) == 1.0
    assert Trapezoid(-INF, -INF, 0, 1).supmin_gaussian(50, 1) == pytest.approx(0.0, abs=1e-12)


def test_singleton_input_is_membership_value():
    v = Variable("x", (0, 10), {"low": Triangle(0, 2, 4), "high": Gaussian(8, 1)})
    assert v.fuzzify(3.0).tolist() == pytest.approx([0.5, math.exp(-12.5)])


def test_uncertain_input_fires_wider():
    v = Variable("x", (0, 10), {"low": Triangle(0, 2, 4)})
    assert v.fuzzify(5.0)[0] == 0.0
    assert 0.0 < v.fuzzify(5.0, 0.5)[0] < v.fuzzify(5.0, 1.0)[0] < 1.0


def _fan() -> FuzzySystem:
    t = Variable("t", (0, 40), {"cold": Trapezoid(-INF, -INF, 10, 20),
                                "hot": Trapezoid(15, 30, INF, INF)})
    f = Variable("f", (0, 100), {"slow": Triangle(0, 0, 50), "fast": Triangle(50, 100, 100)})
    rules = [parse_rule("IF t IS cold THEN f IS slow"), parse_rule("IF t IS hot THEN f IS fast")]
    return FuzzySystem([t], [f], rules, resolution=101)


def test_inference_monotone_and_cog():
    s = _fan()
    lo = s.evaluate({"t": 5.0}).outputs["f"]
    mid = s.evaluate({"t": 18.0}).outputs["f"]
    hi = s.evaluate({"t": 35.0}).outputs["f"]
    assert lo < mid < hi
    # only "slow" fires fully: COG of the triangle (0,0,50) on the grid
    y = np.linspace(0, 100, 101)
    mu = np.clip(1 - y / 50, 0, 1)
    assert lo == pytest.approx(float(np.dot(mu, y) / mu.sum()))


def test_no_rule_fires_gives_none():
    s = _fan()
    assert s.evaluate({"t": None}).outputs["f"] is None


def test_sum_versus_max_aggregation():
    x = Variable("x", (0, 1), {"a": Triangle(0, 0, 1)})
    y = Variable("y", (0, 1), {"a": Triangle(0, 0, 1)})
    o = Variable("o", (0, 1), {"lo": Triangle(0, 0, 0.5), "hi": Triangle(0.5, 1, 1)})
    rules = [parse_rule("IF x IS a THEN o IS hi"), parse_rule("IF y IS a THEN o IS hi"),
             parse_rule("IF x IS a THEN o IS lo")]
    inputs = {"x": 0.0, "y": 0.0}
    r_sum = FuzzySystem([x, y], [o], rules, aggregation="sum").evaluate(inputs).outputs["o"]
    r_max = FuzzySystem([x, y], [o], rules, aggregation="max").evaluate(inputs).outputs["o"]
    # with max, two rules for "hi" weigh no more than one (the thesis's complaint)
    assert r_max == pytest.approx(0.5, abs=1e-9)
    assert r_sum > r_max + 0.1


def test_rule_weight_scales_firing():
    s = _fan()
    w = FuzzySystem(list(s.inputs.values()), list(s.outputs.values()),
                    [parse_rule("IF t IS cold THEN f IS slow WEIGHT 0.25"),
                     parse_rule("IF t IS hot THEN f IS fast")], resolution=101)
    assert w.rule_firing({"t": 0.0}).tolist() == [0.25, 0.0]


def test_and_or_connectives():
    r = parse_rule("if a is x and b is y then o is z")
    assert r.connective == "and" and r.antecedents == (("a", "x"), ("b", "y"))
    r = parse_rule("IF (a IS x) OR (b IS y) THEN (o IS z) WEIGHT 0.5")
    assert r.connective == "or" and r.weight == 0.5 and r.consequent == ("o", "z")


@pytest.mark.parametrize("text", [
    "a IS x THEN o IS z", "IF a IS x", "IF a IS x AND b IS y OR c IS w THEN o IS z",
    "IF a IS THEN o IS z", "IF a IS x THEN o IS z WEIGHT heavy", "IF a IS x THEN o IS z WEIGHT 2",
])
def test_bad_rule_text(text):
    with pytest.raises(FuzzyError):
        parse_rule(text)


def test_system_validation_errors():
    s = _fan()
    t, f = s.inputs["t"], s.outputs["f"]
    with pytest.raises(FuzzyError, match="unknown input 'q'"):
        FuzzySystem([t], [f], [parse_rule("IF q IS cold THEN f IS slow")])
    with pytest.raises(FuzzyError, match="no term 'warm'"):
        FuzzySystem([t], [f], [parse_rule("IF t IS warm THEN f IS slow")])
    with pytest.raises(FuzzyError, match="unknown output"):
        FuzzySystem([t], [f], [parse_rule("IF t IS cold THEN g IS slow")])
    with pytest.raises(FuzzyError, match="aggregation"):
        FuzzySystem([t], [f], [parse_rule("IF t IS cold THEN f IS slow")], aggregation="prod")
    with pytest.raises(FuzzyError, match="unknown inputs"):
        s.evaluate({"nope": 1.0})


@pytest.mark.parametrize("value,sigma", [(math.nan, None), (math.inf, None), (1.0, 0.0),
                                         (1.0, -1.0), (1.0, math.nan), ("x", None)])
def test_bad_inputs_raise(value, sigma):
    s = _fan()
    with pytest.raises(FuzzyError):
        s.evaluate({"t": value if sigma is None else (value, sigma)})
