"""Cross-check of the toolkit against simpful on random rule bases (crisp inputs).

simpful's ``Mamdani_inference`` does min implication, aggregation by the given function
and a discrete centre of gravity over ``linspace(lo, hi, subdivisions)``; with the same
grid the two must agree to rounding (tolerance 1e-9), for max and for sum aggregation.
"""

from __future__ import annotations

import numpy as np
import pytest

simpful = pytest.importorskip("simpful")

from pneurob.agents.fusion.fuzzy import (  # noqa: E402
    FuzzySystem,
    Gaussian,
    Trapezoid,
    Triangle,
    Variable,
    parse_rule,
)

TOL = 1e-9
RES = 301


def _random_terms(rng, lo, hi, n):
    terms, sf = {}, []
    for i in range(n):
        name = f"t{i}"
        kind = rng.integers(3)
        if kind == 0:
            a, b, c = np.sort(rng.uniform(lo, hi, 3))
            if b - a < 1e-3 or c - b < 1e-3:
                b, c = a + 0.3 * (hi - lo) / n, a + 0.6 * (hi - lo) / n
            terms[name] = Triangle(a, b, c)
            sf.append(simpful.TriangleFuzzySet(a, b, c, term=name))
        elif kind == 1:
            a, b, c, d = np.sort(rng.uniform(lo, hi, 4))
            if min(b - a, c - b, d - c) < 1e-3:
                w = (hi - lo) / 10
                a, b, c, d = a, a + w, a + 2 * w, a + 3 * w
            terms[name] = Trapezoid(a, b, c, d)
            sf.append(simpful.TrapezoidFuzzySet(a, b, c, d, term=name))
        else:
            m, s = rng.uniform(lo, hi), rng.uniform(0.05, 0.4) * (hi - lo)
            terms[name] = Gaussian(m, s)
            sf.append(simpful.GaussianFuzzySet(m, s, term=name))
    return terms, sf


def _random_case(seed):
    rng = np.random.default_rng(seed)
    fs = simpful.FuzzySystem(show_banner=False, verbose=False)
    ins, outs = [], []
    for k in range(int(rng.integers(1, 4))):
        lo, hi = sorted(rng.uniform(-10, 10, 2))
        hi += 1.0
        terms, sf = _random_terms(rng, lo, hi, int(rng.integers(2, 5)))
        ins.append(Variable(f"x{k}", (lo, hi), terms))
        fs.add_linguistic_variable(f"x{k}", simpful.LinguisticVariable(
            sf, concept=f"x{k}", universe_of_discourse=[lo, hi]))
    for k in range(int(rng.integers(1, 3))):
        lo, hi = sorted(rng.uniform(-5, 5, 2))
        hi += 1.0
        terms, sf = _random_terms(rng, lo, hi, int(rng.integers(2, 5)))
        outs.append(Variable(f"y{k}", (lo, hi), terms))
        fs.add_linguistic_variable(f"y{k}", simpful.LinguisticVariable(
            sf, concept=f"y{k}", universe_of_discourse=[lo, hi]))
    texts = []
    for _ in range(int(rng.integers(2, 9))):
        n_ant = int(rng.integers(1, min(3, len(ins)) + 1))
        chosen = rng.choice(len(ins), n_ant, replace=False)
        conn = " AND " if rng.random() < 0.5 else " OR "
        cond = conn.join(
            f"(x{i} IS {rng.choice(ins[i].term_names)})" for i in chosen)
        o = int(rng.integers(len(outs)))
        weight = float(np.round(rng.uniform(0.2, 1.0), 3))
        texts.append(f"IF {cond} THEN (y{o} IS {rng.choice(outs[o].term_names)}) "
                     f"WEIGHT {weight}")
    fs.add_rules(texts)
    rules = [parse_rule(t) for t in texts]
    values = {v.name: float(rng.uniform(*v.universe)) for v in ins}
    return fs, ins, outs, rules, values


@pytest.mark.parametrize("aggregation", ["max", "sum"])
@pytest.mark.parametrize("seed", range(25))
def test_matches_simpful(seed, aggregation):
    fs, ins, outs, rules, values = _random_case(seed)
    ours = FuzzySystem(ins, outs, rules, aggregation=aggregation, resolution=RES)
    for name, v in values.items():
        fs.set_variable(name, v)
    theirs = fs.Mamdani_inference(subdivisions=RES, aggregation_function=max if aggregation ==
                                  "max" else sum, ignore_warnings=True)
    got = ours.evaluate(values).outputs
    for name, ref in theirs.items():
        if got[name] is None:  # nothing fired: simpful reports 0 by convention
            assert ref == 0
        else:
            assert got[name] == pytest.approx(ref, abs=TOL)
