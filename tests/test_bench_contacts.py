"""bench.contacts: a contact is located on the bumper and in the planner's map."""

from __future__ import annotations

import math

from bench.contacts import ContactRun, compose, inverse, main, summary
from bench.scenarios import build_run


def test_compose_and_inverse_undo_each_other():
    a = (0.4, -1.2, 0.7)
    x, y, th = compose(inverse(a), a)
    assert math.isclose(x, 0.0, abs_tol=1e-12) and math.isclose(y, 0.0, abs_tol=1e-12)
    assert math.isclose(th, 0.0, abs_tol=1e-12)


def test_the_first_contact_of_room_1_is_a_corner_on_a_box_the_map_does_not_hold():
    """5 m room 1 of seed 7: on the third move the right bumper corner meets the left face
    of a box the sonar never returned an echo from (seen edge-on)."""
    run, _ = build_run("room", "", 5.0, "automatic", "harmonic", 1, 7, runner=ContactRun)
    run.max_moves, run.max_cycles = 3, 12
    run.run()
    assert len(run.found) == 1
    c = run.found[0]
    assert c.move == "forward" and c.what == "obstacle"
    assert math.isclose(abs(c.across_m), 0.17, abs_tol=0.01)  # a corner, not the middle
    assert c.mapped_cm is None and c.pose_error_m < 0.05
    lines = summary([dict(index=1, reached=False, state="max_moves", moves=3,
                          contacts=[{"kind": c.kind(), "across_m": c.across_m}])])
    assert "1 with a contact" in lines[0] and "forward: unmapped" in "\n".join(lines)


def test_a_bad_setting_is_named(capsys):
    assert main(["--rooms", "1", "--set", "planner.nope=1"]) == 2
    assert "nope" in capsys.readouterr().err
