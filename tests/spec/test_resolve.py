"""Resolution (fearl.spec.resolve): names -> indices, boxes, unsafe sets, located errors.

The whole-spec findings (vacuity, forbid-all, conflicts) are validate's, not resolve's."""

import numpy as np

from fearl.spec import parse_spec
from fearl.spec.resolve import resolve
from fearl.spec.validate import analyze

HEAD = "(sensor a 0 1)\n(sensor b 0 2)\n(context z 1)\n(actions (L 0) (R 1))\n"


def test_resolve_builds_boxes_over_all_sensors_and_z_boxes():
    r = resolve(parse_spec(HEAD + "(property p (when (or (<= a 0.5) (in b 1 2))) (for-context (>= z_1 0))"
                                  " (forbid L))", "t.spec"))
    assert r.diagnostics == [] and r.sensor_names == ["a", "b"] and r.output_names == ["L", "R"]
    (p,) = r.properties
    assert [(lo.tolist(), hi.tolist()) for lo, hi, _ in p.boxes] == [([0, 0], [0.5, 2]), ([0, 1], [1, 2])]
    assert np.array_equal(p.z_lo, [0]) and np.array_equal(p.z_hi, [1]) and p.forbidden == {0}
    assert p.ok and p.clean and p.boxes_ok and p.emptied == [None, None]


def test_resolve_keeps_failed_properties_as_declared_but_not_resolved():
    r = resolve(parse_spec(HEAD + "(property p (forbid Nope))\n(property q (forbid R))", "t.spec"))
    assert [p.name for p in r.declared] == ["p", "q"] and [p.name for p in r.properties] == ["q"]
    assert [d.message for d in r.errors] == ["undeclared action Nope"]


def test_vacuity_is_a_validate_finding_and_validate_does_not_touch_the_resolution():
    text = HEAD + "(property p (when (<= a -1)) (forbid L))"  # empty precondition: vacuous
    r = resolve(parse_spec(text, "t.spec"))
    assert r.diagnostics == [] and r.declared[0].emptied[0] is not None
    a = analyze(parse_spec(text, "t.spec"))
    assert [d.kind for d in a.diagnostics] == ["vacuous"] and a.resolved.diagnostics == []


def test_overflowing_bounds_are_resolution_errors():
    r = resolve(parse_spec("(sensor a -1e308 1.7e308)\n(actions (L 0) (R 1))\n(property p (forbid L))", "t.spec"))
    assert [d.message for d in r.errors] == [
        "bounds of a [-1e+308, 1.7e+308] are too large: their width overflows float64"]
