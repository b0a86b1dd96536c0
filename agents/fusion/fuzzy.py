"""A small, reusable Mamdani fuzzy-logic toolkit (thesis ch. 5, "Implementation").

The thesis wrote its own controller so that it could (a) fuzzify uncertain inputs as
Gaussian sets carrying the measured σ, (b) take the degree of firing as sup–min between
input set and term, and (c) aggregate rules by *sum* instead of max. This module does the
same, vectorised with numpy, and knows nothing of the robot or the bus:

* membership functions: :class:`Triangle`, :class:`Trapezoid` (open shoulders with ±inf),
  :class:`Gaussian`, :class:`Singleton`, :class:`PiecewiseLinear`;
* :class:`Variable` — a linguistic variable (universe + named terms) that fuzzifies crisp
  or uncertain values into one degree of firing per term;
* :class:`Rule` and :class:`FuzzySystem` — min implication, ``"max"`` or ``"sum"``
  aggregation, rule weights, centre-of-gravity defuzzification on a uniform grid.

Rule bases are read from TOML files by :mod:`pneurob.agents.fusion.rulefile`.
Every problem is reported as :class:`FuzzyError` with a message naming the culprit.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

# Points of the local grid used for the general sup–min path (two refinement passes).
_LOCAL_POINTS = 65
_LOCAL_SPAN = 6.0  # the Gaussian input set is searched over mean ± 6σ (exp(-18) beyond)
_PASSES = 3  # each pass narrows the search 32-fold: final step ≈ 1e-4 σ


class FuzzyError(ValueError):
    """Any error of the fuzzy toolkit: bad shape, unknown variable or term, bad input."""


# --- membership functions --------------------------------------------------------------------


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not isinstance(v, int | float) or math.isnan(v):
            raise FuzzyError(f"{name}: parameter {v!r} is not a number")


class Membership:
    """A membership function: ``mf(x)`` maps an array of x to degrees in [0, 1]."""

    kind = "membership"

    def __call__(self, x: np.ndarray | float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def support(self) -> tuple[float, float]:
        """Interval outside which the function is 0 (may be infinite)."""
        return (-math.inf, math.inf)


@dataclass(frozen=True)
class Trapezoid(Membership):
    """0 below a, rising to 1 at b, 1 up to c, falling to 0 at d.

    ``a = b = -inf`` gives a left shoulder (1 for every x ≤ c), ``c = d = inf`` a right
    shoulder, so inputs beyond a universe's end keep their outermost term.
    """

    a: float
    b: float
    c: float
    d: float
    kind = "trapezoid"

    def __post_init__(self) -> None:
        _finite("trapezoid", self.a, self.b, self.c, self.d)
        if not (self.a <= self.b <= self.c <= self.d):
            raise FuzzyError(f"trapezoid needs a <= b <= c <= d, got {self.points()}")
        if (self.a == -math.inf) != (self.b == -math.inf) or (
            (self.c == math.inf) != (self.d == math.inf)
        ):
            raise FuzzyError(f"trapezoid shoulder must be open on both points, got {self.points()}")
        if self.b == math.inf or self.c == -math.inf:
            raise FuzzyError(f"trapezoid has no core inside the real line: {self.points()}")

    def points(self) -> list[float]:
        return [self.a, self.b, self.c, self.d]

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        y = np.ones_like(x)
        if self.b > -math.inf:
            if self.b > self.a:
                y = np.minimum(y, (x - self.a) / (self.b - self.a))
            else:
                y = np.where(x < self.a, 0.0, y)
        if self.c < math.inf:
            if self.d > self.c:
                y = np.minimum(y, (self.d - x) / (self.d - self.c))
            else:
                y = np.where(x > self.d, 0.0, y)
        return np.clip(y, 0.0, 1.0)

    def support(self) -> tuple[float, float]:
        return (self.a, self.d)

    def value(self, x: float) -> float:
        """Scalar evaluation (pure Python: faster than numpy for one point)."""
        if x < self.b:
            if x < self.a:
                return 0.0
            return 1.0 if self.b == self.a else (x - self.a) / (self.b - self.a)
        if x > self.c:
            if x > self.d:
                return 0.0
            return 1.0 if self.d == self.c else (self.d - x) / (self.d - self.c)
        return 1.0

    def supmin_gaussian(self, m: float, s: float) -> float:
        """Exact sup_x min(G(m, s)(x), T(x)): where the Gaussian meets the nearer ramp.

        On the side of the core facing m, G falls and the ramp rises towards each other, so
        the sup is at their single crossing (a safeguarded Newton solve); at a vertical edge
        it is G at the edge.
        """
        if self.b <= m <= self.c:
            return 1.0
        if m < self.b:
            return _ramp_crossing(m, s, self.a, self.b)
        return _ramp_crossing(-m, s, -self.d, -self.c)


def _ramp_crossing(m: float, s: float, a: float, b: float) -> float:
    """sup–min of G(m, s) and a ramp rising from a to b, for m < b (b finite)."""
    if a == b:  # vertical edge at a
        return math.exp(-0.5 * ((a - m) / s) ** 2)
    lo, hi = max(m, a), b
    inv = 1.0 / (b - a)
    x = min(max(m + s, lo), hi)
    for _ in range(60):
        z = (x - m) / s
        g = math.exp(-0.5 * z * z)
        h = g - (x - a) * inv  # strictly decreasing on [lo, hi]
        if h > 0:
            lo = x
        else:
            hi = x
        dh = -g * z / s - inv
        xn = x - h / dh
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= 1e-13 * (1.0 + abs(x)) or hi - lo <= 1e-13 * (1.0 + abs(x)):
            x = xn
            break
        x = xn
    return max(0.0, min(1.0, (x - a) * inv))


class Triangle(Trapezoid):
    """A trapezoid whose core is the single point b."""

    kind = "triangle"

    def __init__(self, a: float, b: float, c: float) -> None:
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "c", b)
        object.__setattr__(self, "d", c)
        self.__post_init__()
        if math.isinf(b):
            raise FuzzyError(f"triangle peak must be finite, got {b}")


@dataclass(frozen=True)
class Gaussian(Membership):
    """exp(−(x−mean)²/(2σ²)): the thesis's input set for a reading with measured σ."""

    mean: float
    sigma: float
    kind = "gaussian"

    def __post_init__(self) -> None:
        _finite("gaussian", self.mean, self.sigma)
        if not math.isfinite(self.mean):
            raise FuzzyError(f"gaussian mean must be finite, got {self.mean}")
        if not (math.isfinite(self.sigma) and self.sigma > 0):
            raise FuzzyError(f"gaussian sigma must be finite and > 0, got {self.sigma}")

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.exp(-0.5 * ((x - self.mean) / self.sigma) ** 2)


@dataclass(frozen=True)
class Singleton(Membership):
    """1 at one point, 0 elsewhere: a crisp value (the thesis's σ inputs, Fig. 49 text)."""

    value: float
    kind = "singleton"

    def __post_init__(self) -> None:
        _finite("singleton", self.value)
        if not math.isfinite(self.value):
            raise FuzzyError(f"singleton value must be finite, got {self.value}")

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.isclose(x, self.value, rtol=0.0, atol=1e-12).astype(float)

    def support(self) -> tuple[float, float]:
        return (self.value, self.value)


@dataclass(frozen=True)
class PiecewiseLinear(Membership):
    """Straight lines through (x, y) points; the end values hold beyond the ends."""

    xs: tuple[float, ...]
    ys: tuple[float, ...]
    kind = "piecewise"

    def __post_init__(self) -> None:
        if len(self.xs) != len(self.ys) or len(self.xs) < 2:
            raise FuzzyError("piecewise-linear needs at least two [x, y] points")
        _finite("piecewise", *self.xs, *self.ys)
        if not all(math.isfinite(v) for v in self.xs):
            raise FuzzyError("piecewise-linear x values must be finite")
        if any(b <= a for a, b in zip(self.xs, self.xs[1:], strict=False)):
            raise FuzzyError(f"piecewise-linear x values must increase strictly, got {self.xs}")
        if any(not (0.0 <= y <= 1.0) for y in self.ys):
            raise FuzzyError(f"piecewise-linear y values must lie in [0, 1], got {self.ys}")

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        return np.interp(np.asarray(x, dtype=float), self.xs, self.ys)


# --- degree of firing ------------------------------------------------------------------------


def gaussian_firing(m1: float, s1: float, m2: float, s2: float) -> float:
    """sup_x min(G(m1,s1), G(m2,s2)) in closed form: the two curves meet at the sup."""
    return math.exp(-((m1 - m2) ** 2) / (2.0 * (s1 + s2) ** 2))


def firing_degrees(
    input_set: Membership, terms: Sequence[Membership], universe: tuple[float, float] | None = None
) -> np.ndarray:
    """Degree of firing sup_x min(I(x), A_i(x)) of every term A_i (thesis Fig. 50).

    Singleton input: A_i(x0) exactly. Gaussian input against a Gaussian term: the closed
    form; against a trapezoid/triangle: the exact ramp crossing; against anything else
    (the general path): a three-pass refined grid over mean ± 6σ.
    Any other input set: the universe grid (``universe`` required).
    """
    out = np.zeros(len(terms))
    if isinstance(input_set, Singleton):
        for i, t in enumerate(terms):
            out[i] = float(t(input_set.value))
        return out
    if isinstance(input_set, Gaussian):
        m, s = input_set.mean, input_set.sigma
        others = []
        for i, t in enumerate(terms):
            if isinstance(t, Gaussian):
                out[i] = gaussian_firing(m, s, t.mean, t.sigma)
            elif isinstance(t, Trapezoid):
                out[i] = t.supmin_gaussian(m, s)
            else:
                others.append(i)
        if others:
            out[others] = _refined_supmin(input_set, [terms[i] for i in others])
        return out
    if universe is None:
        raise FuzzyError(f"a {input_set.kind} input set needs a universe to be sampled on")
    x = np.linspace(universe[0], universe[1], 2001)
    ix = input_set(x)
    for i, t in enumerate(terms):
        out[i] = float(np.max(np.minimum(ix, t(x))))
    return out


def _refined_supmin(g: Gaussian, terms: Sequence[Membership]) -> np.ndarray:
    """sup–min of a Gaussian against general terms: a coarse grid, then finer grids at the best."""
    m, s = g.mean, g.sigma
    res = np.empty(len(terms))
    for k, t in enumerate(terms):
        x = np.linspace(m - _LOCAL_SPAN * s, m + _LOCAL_SPAN * s, _LOCAL_POINTS)
        h = x[1] - x[0]
        best = float(min(1.0, t(m)))  # the peak of the input (exact when the term is 1 there)
        for _ in range(_PASSES):
            v = np.minimum(g(x), t(x))
            j = int(np.argmax(v))
            best = max(best, float(v[j]))
            x = np.linspace(x[j] - h, x[j] + h, _LOCAL_POINTS)
            h = x[1] - x[0]
        res[k] = best
    return res


# --- linguistic variables --------------------------------------------------------------------


@dataclass
class Variable:
    """A linguistic variable: a universe [lo, hi] and named terms (insertion order kept)."""

    name: str
    universe: tuple[float, float]
    terms: dict[str, Membership]

    def __post_init__(self) -> None:
        lo, hi = self.universe
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise FuzzyError(f"variable {self.name!r}: universe must be finite lo < hi, got "
                             f"{self.universe}")
        if not self.terms:
            raise FuzzyError(f"variable {self.name!r} has no terms")
        self.term_names = list(self.terms)
        self._index = {t: i for i, t in enumerate(self.term_names)}
        mfs = list(self.terms.values())
        self._traps = mfs if all(isinstance(t, Trapezoid) for t in mfs) else None

    def index(self, term: str) -> int:
        try:
            return self._index[term]
        except KeyError:
            raise FuzzyError(f"variable {self.name!r} has no term {term!r}; it has "
                             f"{self.term_names}") from None

    def fuzzify(self, value: float, sigma: float | None = None) -> np.ndarray:
        """Degrees of firing of every term for a crisp value, or a Gaussian of width σ."""
        if not isinstance(value, int | float) or not math.isfinite(value):
            raise FuzzyError(f"input {self.name!r}: value must be a finite number, got {value!r}")
        if sigma is None:
            if self._traps is not None:
                return np.array([t.value(float(value)) for t in self._traps])
            return firing_degrees(Singleton(float(value)), list(self.terms.values()))
        if not isinstance(sigma, int | float) or not math.isfinite(sigma) or sigma <= 0:
            raise FuzzyError(f"input {self.name!r}: sigma must be finite and > 0, got {sigma!r}")
        if self._traps is not None:
            m, sg = float(value), float(sigma)
            return np.array([t.supmin_gaussian(m, sg) for t in self._traps])
        return firing_degrees(Gaussian(float(value), float(sigma)), list(self.terms.values()))


# --- rules and inference ---------------------------------------------------------------------


@dataclass(frozen=True)
class Rule:
    """IF a1 IS t1 (AND|OR a2 IS t2 ...) THEN out IS term [WEIGHT w]."""

    antecedents: tuple[tuple[str, str], ...]
    consequent: tuple[str, str]
    connective: str = "and"
    weight: float = 1.0
    text: str = ""

    def __post_init__(self) -> None:
        if not self.antecedents:
            raise FuzzyError(f"rule {self.text!r} has no condition")
        if self.connective not in ("and", "or"):
            raise FuzzyError(f"rule {self.text!r}: connective must be and/or")
        if not (math.isfinite(self.weight) and 0.0 <= self.weight <= 1.0):
            raise FuzzyError(f"rule {self.text!r}: weight must lie in [0, 1], got {self.weight}")


_CLAUSE = re.compile(r"^\(?\s*([A-Za-z_]\w*)\s+IS\s+([A-Za-z_]\w*)\s*\)?$", re.IGNORECASE)
_RULE = re.compile(r"^\s*IF\s+(.+?)\s+THEN\s+(.+?)(?:\s+WEIGHT\s+(\S+))?\s*$", re.IGNORECASE)


def parse_rule(text: str) -> Rule:
    """Parse ``IF x IS a AND y IS b THEN z IS c [WEIGHT 0.5]`` (keywords any case)."""
    m = _RULE.match(text)
    if not m:
        raise FuzzyError(f"rule {text!r}: expected 'IF <var> IS <term> ... THEN <var> IS <term>'")
    cond, cons, weight = m.groups()
    has_and = re.search(r"\s+AND\s+", cond, re.IGNORECASE) is not None
    has_or = re.search(r"\s+OR\s+", cond, re.IGNORECASE) is not None
    if has_and and has_or:
        raise FuzzyError(f"rule {text!r}: mixing AND and OR is not supported; split the rule")
    parts = re.split(r"\s+(?:AND|OR)\s+", cond, flags=re.IGNORECASE)
    ants = []
    for p in parts:
        c = _CLAUSE.match(p.strip())
        if not c:
            raise FuzzyError(f"rule {text!r}: cannot read condition {p.strip()!r}")
        ants.append((c.group(1), c.group(2)))
    c = _CLAUSE.match(cons.strip())
    if not c:
        raise FuzzyError(f"rule {text!r}: cannot read conclusion {cons.strip()!r}")
    try:
        w = 1.0 if weight is None else float(weight)
    except ValueError:
        raise FuzzyError(f"rule {text!r}: weight {weight!r} is not a number") from None
    return Rule(tuple(ants), (c.group(1), c.group(2)), "or" if has_or else "and", w, text.strip())


InputValue = float | tuple[float, float] | None


@dataclass
class Result:
    """Defuzzified outputs (None where no rule fired) and every rule's degree of firing."""

    outputs: dict[str, float | None]
    firing: np.ndarray
    aggregated: dict[str, np.ndarray] = field(default_factory=dict)


class FuzzySystem:
    """A Mamdani controller: min implication, max or sum aggregation, COG defuzzification.

    ``resolution`` points on each output universe are used for the aggregated set and its
    centre of gravity (the discrete COG, as simpful computes it, so they agree exactly on
    crisp inputs at equal resolution).
    """

    def __init__(
        self,
        inputs: Sequence[Variable],
        outputs: Sequence[Variable],
        rules: Sequence[Rule],
        *,
        aggregation: str = "sum",
        resolution: int = 201,
        name: str = "fuzzy",
    ) -> None:
        if aggregation not in ("sum", "max"):
            raise FuzzyError(f"{name}: aggregation must be 'sum' or 'max', got {aggregation!r}")
        if not isinstance(resolution, int) or resolution < 3:
            raise FuzzyError(f"{name}: resolution must be an integer >= 3, got {resolution!r}")
        self.name = name
        self.aggregation = aggregation
        self.resolution = resolution
        self.inputs = {v.name: v for v in inputs}
        self.outputs = {v.name: v for v in outputs}
        if len(self.inputs) != len(inputs) or len(self.outputs) != len(outputs):
            raise FuzzyError(f"{name}: duplicate variable name")
        clash = set(self.inputs) & set(self.outputs)
        if clash:
            raise FuzzyError(f"{name}: {sorted(clash)} declared both as input and output")
        if not rules:
            raise FuzzyError(f"{name}: no rules")
        self.rules = list(rules)
        # compile: antecedent (input, term index), consequent (output, term index)
        self._ants: list[list[tuple[str, int]]] = []
        for r in self.rules:
            ants = []
            for var, term in r.antecedents:
                if var not in self.inputs:
                    hint = " (it is an output)" if var in self.outputs else ""
                    raise FuzzyError(f"{name}: rule {r.text!r} names unknown input {var!r}{hint}; "
                                     f"inputs are {sorted(self.inputs)}")
                ants.append((var, self._term_index(r, self.inputs[var], term)))
            self._ants.append(ants)
            if r.consequent[0] not in self.outputs:
                raise FuzzyError(f"{name}: rule {r.text!r} concludes on unknown output "
                                 f"{r.consequent[0]!r}; outputs are {sorted(self.outputs)}")
            self._term_index(r, self.outputs[r.consequent[0]], r.consequent[1])
        self._grid: dict[str, np.ndarray] = {}
        self._terms: dict[str, np.ndarray] = {}
        self._by_output: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for oname, var in self.outputs.items():
            y = np.linspace(var.universe[0], var.universe[1], resolution)
            self._grid[oname] = y
            self._terms[oname] = np.vstack([mf(y) for mf in var.terms.values()])
            idx = [i for i, r in enumerate(self.rules) if r.consequent[0] == oname]
            terms = [var.index(self.rules[i].consequent[1]) for i in idx]
            self._by_output[oname] = (np.array(idx, dtype=int), self._terms[oname][terms])
        self._weights = np.array([r.weight for r in self.rules])

    def _term_index(self, rule: Rule, var: Variable, term: str) -> int:
        try:
            return var.index(term)
        except FuzzyError as e:
            raise FuzzyError(f"{self.name}: rule {rule.text!r}: {e}") from None

    def rule_firing(self, inputs: Mapping[str, InputValue],
                    outputs: Sequence[str] | None = None) -> np.ndarray:
        """Degree of firing of every rule (weight applied); rules on a missing input give 0.

        An input value is a crisp float, a ``(value, sigma)`` pair (Gaussian input set) or
        None (missing: its rules do not fire). With ``outputs``, only the rules concluding on
        those outputs are evaluated (the others report 0): a saving when a source is gated out.
        """
        if outputs is None:
            active = range(len(self.rules))
        else:
            wanted = set(outputs)
            active = [i for i, r in enumerate(self.rules) if r.consequent[0] in wanted]
        needed = {v for i in active for v, _ in self._ants[i]}
        unknown = set(inputs) - set(self.inputs)
        if unknown:
            raise FuzzyError(f"{self.name}: unknown inputs {sorted(unknown)}; inputs are "
                             f"{sorted(self.inputs)}")
        degrees: dict[str, np.ndarray | None] = {}
        for vname, var in self.inputs.items():
            v = inputs.get(vname)
            if v is None or vname not in needed:
                degrees[vname] = None
            elif isinstance(v, tuple):
                if len(v) != 2:
                    raise FuzzyError(f"input {vname!r}: expected (value, sigma), got {v!r}")
                degrees[vname] = var.fuzzify(v[0], v[1])
            else:
                degrees[vname] = var.fuzzify(v)
        tau = np.zeros(len(self.rules))
        for i in active:
            r, ants = self.rules[i], self._ants[i]
            vals = []
            for vname, ti in ants:
                d = degrees[vname]
                vals.append(0.0 if d is None else float(d[ti]))
            tau[i] = min(vals) if r.connective == "and" else max(vals)
        return tau * self._weights

    def aggregate(self, output: str, tau: np.ndarray) -> np.ndarray:
        """The aggregated output set P(y) on the output grid (thesis Figs. 51-52)."""
        idx, term_rows = self._by_output[output]
        if idx.size == 0:
            return np.zeros_like(self._grid[output])
        clipped = np.minimum(tau[idx, None], term_rows)
        return clipped.sum(axis=0) if self.aggregation == "sum" else clipped.max(axis=0)

    def defuzzify(self, output: str, p: np.ndarray) -> float | None:
        """Discrete centre of gravity; None when the aggregated set is empty."""
        total = float(p.sum())
        if total <= 0.0:
            return None
        return float(np.dot(p, self._grid[output]) / total)

    def evaluate(
        self, inputs: Mapping[str, InputValue], *, keep_sets: bool = False,
        outputs: Sequence[str] | None = None,
    ) -> Result:
        tau = self.rule_firing(inputs, outputs)
        res: dict[str, float | None] = {}
        sets: dict[str, np.ndarray] = {}
        for oname in outputs if outputs is not None else self.outputs:
            if oname not in self.outputs:
                raise FuzzyError(f"{self.name}: unknown output {oname!r}")
            p = self.aggregate(oname, tau)
            res[oname] = self.defuzzify(oname, p)
            if keep_sets:
                sets[oname] = p
        return Result(res, tau, sets)

    def output_grid(self, output: str) -> np.ndarray:
        return self._grid[output]
