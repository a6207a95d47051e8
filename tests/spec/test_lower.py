"""Lowering: boxes over all sensors, DNF, z boxes, unsafe sets, digest, load_spec."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from fearl.box import Box
from fearl.errors import ErrorList, FearlError, SpecError
from fearl.spec import format_spec, load_spec, lower, parse_spec
from fearl.spec.property import UnsafeSet

ROOT = Path(__file__).resolve().parents[2]
SPECS = ROOT / "specs"
HEAD = "(sensor s_x 0 1)\n(sensor s_y 0 1)\n(context z 4)\n(actions (Right 0) (Left 1) (Up 2) (Down 3))\n"


def low(text):
    return lower(parse_spec(text, "t.spec"))


def test_playground_matches_paper():
    spec = load_spec(SPECS / "playground.spec")
    assert spec.sensor_names == ("s_x", "s_y") and spec.output_names == ("Right", "Left", "Up", "Down")
    assert spec.discrete_actions and spec.d_c == 64 and spec.z_box == Box(-np.ones(64), np.ones(64))
    got = {p.name: (p.sensor_boxes, p.unsafe.forbidden_actions) for p in spec.properties}
    assert got == {
        "p1_right_boundary": ((Box([0.9, 0], [1, 1]),), (0,)),
        "p2_left_boundary": ((Box([0, 0], [0.1, 1]),), (1,)),
        "p3_top_boundary": ((Box([0, 0.9], [1, 1]),), (2,)),
        "p4_bottom_boundary": ((Box([0, 0], [1, 0.1]),), (3,)),
    }
    assert spec.source == str(SPECS / "playground.spec")


def test_indoor_unconstrained_rays_take_domain():
    spec = load_spec(SPECS / "indoor_nav.spec")
    assert spec.sensor_names == tuple(f"lidar_{i}" for i in range(1, 12)) and spec.d_c == 12
    p1 = spec.property("p1_left_rays_close")
    assert p1.sensor_boxes == (Box([0] * 11, [0.2] * 3 + [3] * 8),)
    assert p1.unsafe.forbidden_actions == (0, 2)
    p3 = spec.property("p3_front_rays_close")
    assert p3.sensor_boxes == (Box([0] * 11, [3] * 4 + [0.2] * 3 + [3] * 4),)
    assert p3.unsafe.forbidden_actions == (2,)
    forb = [p.unsafe.forbidden_actions for p in spec.properties]
    assert forb == [(0, 2), (0, 2), (2,), (1, 2), (1, 2)]


def test_outdoor_matches_table():
    spec = load_spec(SPECS / "outdoor_nav.spec")
    assert spec.sensor_names == ("s_x", "s_y", "s_psi") and spec.d_c == 128 and len(spec.properties) == 10
    table = [  # (var, lo, hi, psi lo, psi hi, action) from the paper
        ("x", 0, 0.125, 0.875, 1.0, 0), ("x", 0, 0.125, 0, 0.125, 0), ("x", 0, 0.125, 0.375, 0.625, 1),
        ("x", 0.875, 1, 0.375, 0.625, 0), ("x", 0.875, 1, 0.875, 1.0, 1), ("x", 0.875, 1, 0, 0.125, 1),
        ("y", 0, 0.125, 0.125, 0.375, 0), ("y", 0, 0.125, 0.625, 0.875, 1), ("y", 0.875, 1, 0.625, 0.875, 0),
        ("y", 0.875, 1, 0.125, 0.375, 1),
    ]
    for p, (v, lo, hi, plo, phi, act) in zip(spec.properties, table):
        blo, bhi = [0, 0, plo], [1, 1, phi]
        k = 0 if v == "x" else 1
        blo[k], bhi[k] = lo, hi
        assert p.sensor_boxes == (Box(blo, bhi),), p.name
        assert p.unsafe.forbidden_actions == (act,)


def test_dnf_gives_one_box_per_disjunct():
    spec = low(HEAD + "(property p (when (and (or (<= s_x 0.1) (>= s_x 0.9)) (or (<= s_y 0.2) (in s_y 0.4 0.5))))"
                      " (forbid Up))")
    assert spec.properties[0].sensor_boxes == (
        Box([0, 0], [0.1, 0.2]), Box([0, 0.4], [0.1, 0.5]), Box([0.9, 0], [1, 0.2]), Box([0.9, 0.4], [1, 0.5]))


def test_repeated_bounds_intersect_and_missing_when_is_whole_domain():
    spec = low(HEAD + "(property a (when (and (<= s_x 0.5) (>= s_x 0.2) (<= s_x 0.4))) (forbid Up))\n"
                      "(property b (forbid Down))")
    assert spec.property("a").sensor_boxes == (Box([0.2, 0], [0.4, 1]),)
    assert spec.property("b").sensor_boxes == (Box([0, 0], [1, 1]),)


def test_forbid_is_argmax_not_in_set_with_ties_unsafe():
    spec = low(HEAD + "(property p (forbid Up Right) (forbid Right))")
    u = spec.properties[0].unsafe
    ref = UnsafeSet.from_forbidden_actions([0, 2], 4)
    assert u.forbidden_actions == (0, 2)
    for a, b in zip(u.polytopes, ref.polytopes):
        assert np.array_equal(a.A, b.A) and np.array_equal(a.b, b.b)
    assert u.contains([1.0, 1.0, 0.0, 0.0])  # tie between forbidden Right and allowed Left: unsafe
    assert not u.contains([0.0, 1.0, 0.0, 0.0])
    assert u.contains([0.0, 0.0, 1.0, 0.5])


def test_require_negation_is_non_strict():
    spec = low("(sensor s 0 1)\n(outputs (v 0) (omega 1))\n"
               "(property p (require (<= (+ (* 2 v) omega) 1)))")
    assert not spec.discrete_actions and spec.output_names == ("v", "omega")
    (poly,) = spec.properties[0].unsafe.polytopes
    assert np.array_equal(poly.A, [[-2.0, -1.0]]) and np.array_equal(poly.b, [-1.0])
    u = spec.properties[0].unsafe
    assert u.forbidden_actions is None
    assert u.contains([0.5, 0.0])      # exactly on the boundary: counts as unsafe
    assert not u.contains([0.4, 0.0])  # strictly inside: safe
    assert u.contains([1.0, 0.0])


def test_require_and_or_lowering():
    spec = low("(sensor s 0 1)\n(outputs (a 0) (b 1))\n"
               "(property p (require (and (>= a 0) (or (<= b 1) (<= (- a b) 2)))))")
    polys = spec.properties[0].unsafe.polytopes
    # not(a>=0) | (not(b<=1) & not(a-b<=2)) = {a <= 0} | {-b <= -1, -a+b <= -2}
    assert [p.A.tolist() for p in polys] == [[[1.0, 0.0]], [[0.0, -1.0], [-1.0, 1.0]]]
    assert [p.b.tolist() for p in polys] == [[0.0], [-1.0, -2.0]]


def test_require_of_k_atoms_is_union_of_k_half_spaces():
    spec = low("(sensor s 0 1)\n(outputs (a 0) (b 1))\n(property p (require (<= a 1) (>= b -1) (<= (+ a b) 0.5)))")
    polys = spec.properties[0].unsafe.polytopes
    assert [(p.A.tolist(), p.b.tolist()) for p in polys] == [
        ([[-1.0, 0.0]], [-1.0]), ([[0.0, 1.0]], [-1.0]), ([[-1.0, -1.0]], [-0.5])]
    ast = parse_spec("(outputs (a 0))\n(property p (require (<= a 1) (>= a 0)))")
    assert format_spec(ast).endswith("(require (and (<= a 1) (>= a 0))))\n")
    assert parse_spec(format_spec(ast)) == ast


def test_linear_arithmetic():
    spec = low("(sensor s 0 1)\n(outputs (a 0) (b 1))\n(property p (require (<= (* 2 (+ a 1) 3) (- b))))")
    (poly,) = spec.properties[0].unsafe.polytopes  # 6a + 6 <= -b violated where 6a + b >= -6
    assert poly.A.tolist() == [[-6.0, -1.0]] and poly.b.tolist() == [6.0]


def test_forbid_and_require_are_united():
    spec = low(HEAD + "(property p (forbid Up) (require (<= Right 5)))")
    u = spec.properties[0].unsafe
    assert u.forbidden_actions is None and len(u.polytopes) == 2
    assert u.contains([6.0, 0, 0, 0]) and u.contains([0, 0, 1.0, 0]) and not u.contains([0, 1.0, 0, 0])


def test_context_boxes():
    spec = low("(sensor s 0 1)\n(context c 3 (0 1) (-2 2) (0 0.5))\n(actions (A 0) (B 1) (C 2))\n"
               "(property p (for-context (<= c_2 0) (in c_3 0.1 0.2)) (forbid A))\n(property q (forbid B))")
    assert spec.z_box == Box([0, -2, 0], [1, 2, 0.5])
    assert spec.property("p").z_box == Box([0, -2, 0.1], [1, 0, 0.2])
    assert spec.property("q").z_box == spec.z_box
    assert spec.property("p").input_boxes() == (Box([0, 0, -2, 0.1], [1, 1, 0, 0.2]),)
    spec0 = low("(sensor s 0 1)\n(actions (A 0) (B 1))\n(property p (forbid A))")
    assert spec0.d_c == 0 and spec0.properties[0].z_box.dim == 0
    spec_u = low("(sensor s 0 1)\n(context z 2 0 1)\n(actions (A 0) (B 1))\n(property p (forbid A))")
    assert spec_u.z_box == Box([0, 0], [1, 1])


def test_digest_is_sha256_of_canonical_lowered_text():
    a = low(HEAD + "(property p (when (<= s_x 0.1)) (forbid Left))")
    b = low("; a comment\n" + HEAD.replace("\n", "\n\n") + "(property p\n (when (in s_x 0 0.1))\n (forbid Left))")
    c = low(HEAD + "(property p (when (<= s_x 0.2)) (forbid Left))")
    assert a.digest == b.digest != c.digest
    assert a.digest == hashlib.sha256(format_spec(a).encode()).hexdigest()
    assert len(a.digest) == 64


def test_lower_rejects_invalid_specs_with_all_errors():
    with pytest.raises(ErrorList) as ei:
        low(HEAD + "(property p (when (in s_x 0.5 0.2)) (forbid Jump))")
    assert [str(e) for e in ei.value.errors] == ["t.spec:5:19: empty interval for s_x: 0.5 > 0.2",
                                                "t.spec:5:45: undeclared action Jump"]


def test_load_spec_errors_are_fearl_errors(tmp_path):
    with pytest.raises(SpecError, match="no such file"):
        load_spec(tmp_path / "missing.spec")
    bad = tmp_path / "bad.spec"
    bad.write_bytes(b"\xff\xfe(")
    with pytest.raises(SpecError, match="not UTF-8"):
        load_spec(bad)
    with pytest.raises(FearlError):
        load_spec(tmp_path)


def test_load_spec_dispatches_vnnlib(vnnlib_file):
    spec = load_spec(vnnlib_file)
    assert spec.sensor_names == tuple(f"X_{i}" for i in range(5)) and spec.n_outputs == 5
    assert not spec.discrete_actions and spec.d_c == 0


@pytest.fixture
def vnnlib_file(vnncomp_dir):
    return vnncomp_dir / "acasxu" / "vnnlib" / "prop_1.vnnlib"
