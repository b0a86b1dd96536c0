"""The fidelity bench's verdicts on the thesis's statements (bench/fidelity.py)."""

from bench.fidelity import fig29_verdict


def test_fig29_yes_only_when_every_point_above_3_m_under_estimates():
    assert fig29_verdict([1.7, 1.0], {3.5: -0.3, 4.0: -0.1}, 4.5) == "yes"


def test_fig29_a_tendency_allows_over_estimates_only_right_before_the_limit():
    near = [1.7, 1.0]
    tend = fig29_verdict(near, {3.25: -0.2, 3.5: -0.3, 3.75: -0.2, 4.0: 0.3, 4.25: 1.2}, 4.5)
    assert tend.startswith("yes, as a tendency")
    # an over-estimate well before the limit, or most points over: not a tendency
    assert fig29_verdict(near, {3.25: 0.2, 3.5: -0.3, 3.75: -0.2, 4.0: -0.1}, 4.5).startswith(
        "partly")
    assert fig29_verdict(near, {3.5: -0.3, 4.0: 0.3, 4.25: 1.2}, 4.5).startswith("partly")
    # below 3 m the thesis says "always" over-estimates
    assert fig29_verdict([1.7, -0.1], {3.5: -0.3}, 4.5) == "no"


def test_the_gates_off_stand_in_takes_every_argument_the_fusion_gives_decide_gate():
    """The bench swaps fusion's decide_gate for "gates off"; a new parameter there broke it."""
    import inspect

    from bench.fidelity import _no_gate
    from pneurob.agents.fusion.fusion import decide_gate

    theirs = list(inspect.signature(decide_gate).parameters)
    assert list(inspect.signature(_no_gate).parameters) == theirs


def test_a_longer_module_delay_lowers_the_matched_errors_above_3_m_as_a_fixed_delay_must():
    """After the 3 m match a fixed delay Δ leaves c·Δ/2·(1 − d/3 m): the bench's sensitivity
    rows (docs/fidelity.md) move by that much, on the same pings."""
    from bench.fidelity import matched_errors

    base, _ = matched_errors({}, seeds=2, pings_per_seed=20)
    longer, _ = matched_errors({"processing_delay_s": 1.55e-4}, seeds=2, pings_per_seed=20)
    half_path_cm = 100 * 343.2 * 0.55e-4 / 2
    for d, e in base.items():
        assert abs((longer[d] - e) - half_path_cm * (1 - d / 3.0)) < 0.1, (d, e, longer[d])
