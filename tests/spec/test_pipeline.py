"""The spec stages as a pipeline: dnf -> resolve -> validate -> lower, each run once per load."""

import ast as pyast
import importlib
from pathlib import Path

import pytest

import fearl.spec
from fearl.errors import SpecError
from fearl.spec import check_and_lower, check_text, format_spec, load_spec, lower, parse_spec

ROOT = Path(__file__).resolve().parents[2]
SPEC_DIR = ROOT / "fearl" / "spec"
# the package attributes ``validate`` and ``lower`` are the functions, so take the modules from importlib
V = importlib.import_module("fearl.spec.validate")
CONFLICT_WARN = """(option conflicts warn)
(sensor a 0 1)
(actions (L 0) (R 1))
(property p (when (in a 0 0.6)) (forbid L))
(property q (when (in a 0.4 1)) (forbid R))
"""


@pytest.fixture
def calls(monkeypatch):
    """Filenames of the specs each stage was run on (resolve, conflict search)."""
    seen = {"resolve": [], "conflicts": []}
    real_resolve, real_find = V.resolve, V.find_conflicts

    def resolve(spec_ast):
        seen["resolve"].append(spec_ast.filename)
        return real_resolve(spec_ast)

    def find_conflicts(r, *args, **kwargs):
        seen["conflicts"].append(r.filename)
        return real_find(r, *args, **kwargs)

    monkeypatch.setattr(V, "resolve", resolve)
    monkeypatch.setattr(V, "find_conflicts", find_conflicts)
    return seen


@pytest.mark.parametrize("text", [None, CONFLICT_WARN], ids=["playground", "conflicts-warn"])
def test_load_spec_analyses_the_file_once(calls, tmp_path, text):
    if text is None:
        path = ROOT / "specs" / "playground.spec"
    else:
        path = tmp_path / "c.spec"
        path.write_text(text)
    spec = load_spec(path)
    assert spec.properties and spec.digest
    # the file itself: resolved once, searched for conflicts once (the old code did both twice)
    assert calls["resolve"].count(str(path)) == 1
    assert calls["conflicts"].count(str(path)) == 1
    # anything else is the digest's check of the printed lowered text (which options it needs)
    assert set(calls["conflicts"]) <= {str(path), "<string>"}


def test_lower_and_check_text_analyse_once(calls):
    tree = parse_spec(CONFLICT_WARN, "c.spec")
    lower(tree)
    assert calls["resolve"].count("c.spec") == 1 and calls["conflicts"].count("c.spec") == 1
    check_text(CONFLICT_WARN, "d.spec")
    assert calls["resolve"].count("d.spec") == 1 and calls["conflicts"].count("d.spec") == 1
    check_and_lower(CONFLICT_WARN, "e.spec")
    assert calls["resolve"].count("e.spec") == 1 and calls["conflicts"].count("e.spec") == 1


def test_check_and_lower_is_check_text_then_lower():
    spec, diags = check_and_lower(CONFLICT_WARN, "c.spec")
    tree, diags2 = check_text(CONFLICT_WARN, "c.spec")
    assert diags == diags2 and [d.severity for d in diags] == ["warning"]
    assert format_spec(spec) == format_spec(lower(tree)) and spec.digest == lower(tree).digest
    assert spec.source == "c.spec"
    bad = CONFLICT_WARN.replace("(option conflicts warn)\n", "")
    spec, diags = check_and_lower(bad, "c.spec")
    assert spec is None and any(d.message.startswith("conflict:") for d in diags)
    with pytest.raises(SpecError, match="conflict: properties p, q"):
        lower(parse_spec(bad, "c.spec"))
    spec, diags = check_and_lower("(sensor a 0 1", "u.spec")  # unbalanced: syntax errors only
    assert spec is None and diags and all(d.severity == "error" for d in diags)


def test_validate_reports_and_lower_builds_from_the_same_analysis():
    analysis = V.analyze(parse_spec(CONFLICT_WARN, "c.spec"))
    assert analysis.diagnostics == V.validate(parse_spec(CONFLICT_WARN, "c.spec"))
    assert [p.name for p in analysis.resolved.properties] == ["p", "q"]
    from fearl.spec.lower import lower_analysis

    spec = lower_analysis(analysis, "c.spec")
    assert spec.digest == lower(parse_spec(CONFLICT_WARN, "c.spec")).digest and spec.source == "c.spec"


def test_package_all_is_accurate():
    for name in fearl.spec.__all__:
        assert hasattr(fearl.spec, name), name
    for mod in ("dnf", "resolve", "validate", "lower", "diagnostic", "text", "vnnlib"):
        m = importlib.import_module(f"fearl.spec.{mod}")
        for name in m.__all__:
            assert hasattr(m, name), f"fearl.spec.{mod}.{name}"


def _private_imports(path: Path) -> list[str]:
    out = []
    for node in pyast.walk(pyast.parse(path.read_text(), str(path))):
        if isinstance(node, pyast.ImportFrom) and (node.module or "").startswith("fearl"):
            out += [f"{path.name}: from {node.module} import {a.name}" for a in node.names
                    if a.name.startswith("_")]
    return out


def test_no_private_names_imported_by_the_spec_stages():
    found = [hit for p in sorted(SPEC_DIR.glob("*.py")) for hit in _private_imports(p)]
    assert found == []


def test_private_import_scan_can_fail(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("from fearl.spec.validate import _flat_coords\n")
    assert _private_imports(p) == ["m.py: from fearl.spec.validate import _flat_coords"]


@pytest.mark.parametrize("post", ["(require (< a 1))", "(require (and (< a 1)))", "(require)", "(forbid)",
                                  "(forbid 3)", "(require (<= (foo a) 1))"])
def test_regression_a_dropped_postcondition_is_not_also_vacuous(post):
    # the parser drops a postcondition it cannot read; `check` then also said "property p forbids
    # nothing" (a second error that is the first one's; docs/spec-language.md: a forbid always
    # forbids something)
    outputs = "(actions (a 0) (b 1))" if "forbid" in post else "(outputs (a 0) (b 1))"
    _, diags = check_text(f"(sensor s 0 1){outputs}(property p {post})", "t.spec")
    assert diags and not any("forbids nothing" in d.message for d in diags), [d.message for d in diags]


@pytest.mark.parametrize("props", ["(property q (require (and)))(property p (require (< a 1)))",
                                   "(property p (require (< a 1)))(property q (require (and)))"])
def test_a_vacuous_property_beside_a_syntax_error_is_still_reported(props):
    _, diags = check_text("(sensor s 0 1)(outputs (a 0) (b 1))" + props, "t.spec")
    assert [d.message.split(":")[0] for d in diags if "forbids nothing" in d.message] == \
        ["property q forbids nothing"], [d.message for d in diags]
