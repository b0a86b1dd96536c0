"""Benchmark of the fusion step: our toolkit vs scikit-fuzzy and simpful, in one run.

Run: ``python -m bench.fusion`` (writes docs/fusion.md, docs/fusion_terms.png and
docs/fusion_worked_example.png).

1. Time of one full fusion step (the four rule bases, all four sources present) with our
   toolkit — the real path (Gaussian input sets, gate, weighted averages) and the crisp-input
   controller alone — and with scikit-fuzzy's ControlSystemSimulation and simpful on the same
   rule bases and the same crisp inputs.
2. Numerical agreement of the weights with simpful (max and sum) and scikit-fuzzy (max).
3. The thesis's worked example (Figs. 50-52): sum aggregation gives the sonar a larger
   weight than max aggregation.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pneurob.agents.fusion.config import RULES_DIR, FusionConfig  # noqa: E402
from pneurob.agents.fusion.fusion import QUANTITIES, Fusion, FusionCore  # noqa: E402
from pneurob.agents.fusion.fuzzy import FuzzySystem, Gaussian  # noqa: E402
from pneurob.agents.fusion.rulefile import load_sets, load_system  # noqa: E402
from pneurob.blackboard.schemas import AbstractReading, MoveResult, SonarReading  # noqa: E402

DOCS = Path(__file__).resolve().parents[1] / "docs"
DEG = math.radians(1)
RES = 201


def _readings():
    """Sonar on the target at 2 m, camera agreeing, both predictions present."""
    f = Fusion()
    f.on_reading(SonarReading(stamp=0, source="sonar", valid=True, distance=2.23,
                              sigma_distance=0.02, angle=1 * DEG, sigma_angle=0.6 * DEG))
    f.on_reading(AbstractReading(stamp=0, source="camera", valid=True, distance=2.3,
                                 sigma_distance=0.08, angle=1.5 * DEG, sigma_angle=0.5 * DEG))
    f.estimate(0.0)
    # an obstacle memory off to the side
    f.obstacle_prediction.update(AbstractReading(source="obstacle", valid=True, distance=1.4,
                                                 sigma_distance=0.03, angle=-30 * DEG,
                                                 sigma_angle=2 * DEG))
    f.on_move_result(MoveResult(seq=1, move="forward", outcome="completed"))
    f.on_reading(SonarReading(stamp=1, source="sonar", valid=True, distance=2.0,
                              sigma_distance=0.02, angle=1.2 * DEG, sigma_angle=0.6 * DEG))
    f.on_reading(AbstractReading(stamp=1, source="camera", valid=True, distance=2.08,
                                 sigma_distance=0.08, angle=1.6 * DEG, sigma_angle=0.5 * DEG))
    return f


def _time(fn, n: int, repeat: int = 5) -> float:
    """Best-of-``repeat`` mean time of one call, seconds."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def _finite_params(mf, lo, hi):
    """Trapezoid/triangle parameters with open shoulders closed just beyond the universe."""
    span = hi - lo
    return [max(min(v, hi + span), lo - span) for v in (mf.a, mf.b, mf.c, mf.d)]


def _crisp_inputs(core: FusionCore, readings) -> dict[str, dict[str, float]]:
    full = core.fuzzy_inputs(readings)
    out = {}
    for q, s in core.systems.items():
        out[q] = {k: (v[0] if isinstance(v, tuple) else v) for k, v in full.items()
                  if k in s.inputs and v is not None}
    return out


def _simpful_systems(systems: dict[str, FuzzySystem]):
    import simpful

    built = {}
    for q, s in systems.items():
        fs = simpful.FuzzySystem(show_banner=False, verbose=False)
        for var in [*s.inputs.values(), *s.outputs.values()]:
            lo, hi = var.universe
            sets = []
            for tname, mf in var.terms.items():
                a, b, c, d = _finite_params(mf, lo, hi)
                sets.append(simpful.TrapezoidFuzzySet(a, b, c, d, term=tname))
            fs.add_linguistic_variable(var.name, simpful.LinguisticVariable(
                sets, concept=var.name, universe_of_discourse=[lo, hi]))
        fs.add_rules([r.text for r in s.rules])
        built[q] = fs
    return built


def _simpful_step(built, crisp, aggregation):
    out = {}
    for q, fs in built.items():
        for k, v in crisp[q].items():
            fs.set_variable(k, v)
        out[q] = fs.Mamdani_inference(subdivisions=RES, aggregation_function=aggregation,
                                      ignore_warnings=True)
    return out


def _skfuzzy_systems(systems: dict[str, FuzzySystem]):
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    sims = {}
    for q, s in systems.items():
        ants, cons = {}, {}
        for var in s.inputs.values():
            lo, hi = var.universe
            a = ctrl.Antecedent(np.linspace(lo, hi, 1201), var.name)
            for tname, mf in var.terms.items():
                a[tname] = fuzz.trapmf(a.universe, _finite_params(mf, lo, hi))
            ants[var.name] = a
        for var in s.outputs.values():
            lo, hi = var.universe
            c = ctrl.Consequent(np.linspace(lo, hi, RES), var.name, defuzzify_method="centroid")
            for tname, mf in var.terms.items():
                c[tname] = fuzz.trapmf(c.universe, _finite_params(mf, lo, hi))
            cons[var.name] = c
        rules = []
        for r in s.rules:
            (iv, it), = r.antecedents
            ov, ot = r.consequent
            rules.append(ctrl.Rule(ants[iv][it], cons[ov][ot]))
        sims[q] = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False)
    return sims


def _skfuzzy_step(sims, crisp):
    out = {}
    for q, sim in sims.items():
        for k, v in crisp[q].items():
            sim.input[k] = v
        sim.compute()
        out[q] = dict(sim.output)
    return out


def _max_diff(a: dict, b: dict) -> float:
    diffs = []
    for q in a:
        for k, v in a[q].items():
            if v is not None and k in b[q]:
                diffs.append(abs(v - b[q][k]))
    return max(diffs)


def worked_example():
    """Figs. 50-52: the sonar's weight for the target distance, max vs sum aggregation.

    A sonar reading at 1.8 m with σ 2 cm at 6° ± 2° (the uncertain angle is the thesis's
    Fig. 49 input): the distance, its σ and the angle (small, very small) call for
    K_VeryLarge, the angle partly also for K_Large and K_VerySmall (medium and large angle).
    With max the agreeing K_VeryLarge rules count once, with sum they add up.
    """
    inputs = {"us_distance": (1.8, 0.02), "us_distance_sigma": 0.02,
              "us_angle": (6.0, 2.0)}
    out = {}
    for agg in ("max", "sum"):
        s = load_system(RULES_DIR / "target_distance.toml", aggregation=agg, resolution=RES)
        res = s.evaluate(inputs, keep_sets=True, outputs=["k_us"])
        out[agg] = (res.outputs["k_us"], res.aggregated["k_us"], res.firing[:10],
                    s.output_grid("k_us"))
    return inputs, out


def plot_terms(path: Path) -> None:
    sets = load_sets(RULES_DIR / "terms.toml")
    ranges = {"distance": (0, 6, "m"), "distance_sigma": (0, 0.3, "m"),
              "us_angle": (0, 15, "deg (magnitude)"), "cam_angle": (0, 120, "deg (magnitude)"),
              "angle_sigma": (0, 4, "deg"), "weight": (0, 1, "weight K")}
    fig, axes = plt.subplots(3, 2, figsize=(10, 9))
    for ax, (name, (lo, hi, unit)) in zip(axes.flat, ranges.items(), strict=True):
        x = np.linspace(lo, hi, 600)
        for tname, mf in sets[name].items():
            ax.plot(x, mf(x), label=tname)
        ax.set_title(name)
        ax.set_xlabel(unit)
        ax.set_ylim(-0.05, 1.1)
        ax.legend(fontsize=7, loc="center right")
    fig.suptitle("Membership functions of the fusion controller (agents/fusion/rules/terms.toml)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_worked(path: Path, inputs, out) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    sets = load_sets(RULES_DIR / "terms.toml")
    x = np.linspace(0, 15, 600)
    ax = axes[0]
    for tname, mf in sets["us_angle"].items():
        ax.plot(x, mf(x), label=tname)
    m, s = inputs["us_angle"]
    ax.plot(x, Gaussian(m, s)(x), "k--", label=f"input {m}° ± {s}°")
    ax.set_title("Sonar angle input set and terms (cf. Fig. 50)")
    ax.legend(fontsize=7)
    ax = axes[1]
    for agg, style in (("max", "b-"), ("sum", "r-")):
        k, p, _, y = out[agg]
        ax.plot(y, p, style, label=f"{agg}: K_US = {k:.2f}")
        ax.axvline(k, color=style[0], ls=":")
    ax.set_title("Aggregated weight set of K_US (cf. Figs. 51-52)")
    ax.set_xlabel("K_US")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> int:
    import simpful  # noqa: F401 - fail early with a clear ImportError
    import skfuzzy  # noqa: F401

    lines: list[str] = []

    def say(s: str = "") -> None:
        print(s)
        lines.append(s)

    fusion = _readings()
    readings = fusion.current_readings(1.0)
    core_sum = fusion.core
    core_max = FusionCore(FusionConfig(aggregation="max"))
    gate = core_sum.fuse(readings, 1.0).gate
    # every source is in play: sonar and prediction on the target, obstacle memory kept
    assert gate["sonar_on_target"] and gate["predicted_target_kept"], gate
    assert gate["camera_sees_target"] and gate["predicted_obstacle_kept"], gate

    crisp = _crisp_inputs(core_sum, readings)
    ours_sum = {q: core_sum.systems[q].evaluate(crisp[q]).outputs for q in QUANTITIES}
    ours_max = {q: core_max.systems[q].evaluate(crisp[q]).outputs for q in QUANTITIES}
    built = _simpful_systems(core_sum.systems)
    sims = _skfuzzy_systems(core_max.systems)
    simp_sum = _simpful_step(built, crisp, sum)
    simp_max = _simpful_step(built, crisp, max)
    skf_max = _skfuzzy_step(sims, crisp)

    t_step = _time(lambda: fusion.core.fuse(readings, 1.0), 300)
    t_estimate = _time(lambda: fusion.estimate(1.0), 300)
    t_ours_crisp = _time(lambda: [core_sum.systems[q].evaluate(crisp[q]) for q in QUANTITIES],
                         300)
    t_simpful = _time(lambda: _simpful_step(built, crisp, sum), 5, repeat=3)
    t_skfuzzy = _time(lambda: _skfuzzy_step(sims, crisp), 20, repeat=3)

    say("## Timing of one full fusion step (4 rule bases, 65 rules, all sources present)")
    say()
    say(f"Output resolution {RES} points; best of 5 (3 for the others) means; one process.")
    say()
    say("| implementation | time per step | ratio to ours (crisp) |")
    say("|---|---|---|")
    rows = [
        ("ours: `Fusion.estimate` (gate + Gaussian inputs + predictions)", t_estimate),
        ("ours: `FusionCore.fuse` (gate + Gaussian inputs)", t_step),
        ("ours: the 4 `FuzzySystem.evaluate`, crisp inputs", t_ours_crisp),
        ("scikit-fuzzy 0.5 `ControlSystemSimulation` (cache off), crisp", t_skfuzzy),
        ("simpful 2.12 `Mamdani_inference`, crisp", t_simpful),
    ]
    for name, t in rows:
        say(f"| {name} | {t * 1e3:.3f} ms | {t / t_ours_crisp:.1f} |")
    say()
    say(f"Goal ≤ 1 ms per full step: {'met' if t_estimate <= 1e-3 else 'NOT met'} "
        f"({t_estimate * 1e3:.3f} ms).")
    say()
    say("## Numerical agreement (weights K on [0, 1], same crisp inputs)")
    say()
    d_sum, d_max = _max_diff(ours_sum, simp_sum), _max_diff(ours_max, simp_max)
    d_skf = _max_diff(ours_max, skf_max)
    say(f"- vs simpful, sum aggregation: max |ΔK| = {d_sum:.2e}")
    say(f"- vs simpful, max aggregation: max |ΔK| = {d_max:.2e}")
    say(f"- vs scikit-fuzzy, max aggregation: max |ΔK| = {d_skf:.2e} (its centroid integrates "
        "the piecewise-linear set; ours and simpful take the discrete mean over the grid)")
    say()
    say("| quantity | weight | ours sum | simpful sum | ours max | simpful max | skfuzzy max |")
    say("|---|---|---|---|---|---|---|")
    for q in QUANTITIES:
        for k in ours_sum[q]:
            vals = [ours_sum[q][k], simp_sum[q].get(k), ours_max[q][k], simp_max[q].get(k),
                    skf_max[q].get(k)]
            say(f"| {q} | {k} | " + " | ".join("—" if v is None else f"{v:.4f}" for v in vals)
                + " |")
    say()
    inputs, out = worked_example()
    k_max, k_sum = out["max"][0], out["sum"][0]
    say("## The thesis's worked example (Figs. 50-52), with our membership functions")
    say()
    say(f"Sonar reading: distance {inputs['us_distance'][0]} m ± {inputs['us_distance'][1]} m, "
        f"angle {inputs['us_angle'][0]}° ± {inputs['us_angle'][1]}° (rules 1-10 of the target "
        "distance).")
    say()
    say("Degrees of firing of rules 1-10: " + ", ".join(f"{t:.2f}" for t in out["sum"][2]))
    say()
    say(f"- K_US with max aggregation: **{k_max:.2f}**")
    say(f"- K_US with sum aggregation: **{k_sum:.2f}**")
    say()
    say(f"Sum gives the sonar the larger weight ({k_sum:.2f} > {k_max:.2f}), as in the thesis "
        "(83 % with sum vs 64 % with max for its own, unprinted, shapes). See "
        "fusion_worked_example.png.")
    DOCS.mkdir(exist_ok=True)
    plot_terms(DOCS / "fusion_terms.png")
    plot_worked(DOCS / "fusion_worked_example.png", inputs, out)
    doc = (DOCS / "fusion_design.md").read_text() if (DOCS / "fusion_design.md").exists() else ""
    text = ["# Fusion agent: benchmark and design", "",
            "Produced by `python -m bench.fusion` (from the repository root, in the dev venv).",
            f"Python {sys.version.split()[0]}, numpy {np.__version__}.", "", *lines, "", doc]
    (DOCS / "fusion.md").write_text("\n".join(text))
    print(f"\nwrote {DOCS / 'fusion.md'}, fusion_terms.png, fusion_worked_example.png")
    ok = d_sum < 1e-6 and d_max < 1e-6 and k_sum > k_max
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

