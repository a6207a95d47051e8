"""Fuzzing: random and mutated text only ever produces FearlError subclasses."""

from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fearl.errors import ErrorList, FearlError, SpecError
from fearl.spec import check_text, format_spec, lower, parse_spec

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = [p.read_text() for p in sorted((ROOT / "specs").glob("*.spec"))]
DATA = [p.read_text() for p in sorted((Path(__file__).parent / "data").glob("*.spec"))]
PIECES = ["(", ")", " ", "\n", ";", "0", "1", ".", "e", "-", "+", "inf", "nan", "1e999", "and", "or", "in",
          "<=", ">=", "forbid", "require", "when", "for-context", "sensor", "sensors", "context", "actions",
          "outputs", "option", "property", "s_x", "z_1", "*", "\x00", "é"]


def run_pipeline(text: str) -> None:
    """The whole front end; anything but a FearlError escaping is a bug."""
    ast, diags = check_text(text, "fuzz.spec")
    for d in diags:
        assert d.severity in ("error", "warning") and d.message
        assert d.location is None or d.location.file == "fuzz.spec"
    try:
        ast = parse_spec(text, "fuzz.spec")
        spec = lower(ast)
    except ErrorList as err:
        assert err.errors and all(isinstance(e, FearlError) for e in err.errors)
        assert any(d.severity == "error" for d in diags)
        return
    except SpecError:
        assert any(d.severity == "error" for d in diags)
        return
    assert not any(d.severity == "error" for d in diags)
    # an accepted spec prints and re-lowers to the same digest
    assert lower(parse_spec(format_spec(spec))).digest == spec.digest


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=200))
def test_random_text(text):
    run_pipeline(text)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(PIECES), max_size=60).map("".join))
def test_random_token_soup(text):
    run_pipeline(text)


@st.composite
def mutated(draw):
    text = draw(st.sampled_from(SHIPPED + DATA))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["delete", "insert", "replace", "dup_line", "drop_line", "swap_tokens"]))
        if not text:
            break
        i = draw(st.integers(0, len(text) - 1))
        if kind == "delete":
            j = min(len(text), i + draw(st.integers(1, 8)))
            text = text[:i] + text[j:]
        elif kind == "insert":
            text = text[:i] + draw(st.sampled_from(PIECES)) + text[i:]
        elif kind == "replace":
            text = text[:i] + draw(st.sampled_from(PIECES)) + text[i + 1:]
        else:
            lines = text.split("\n")
            k = draw(st.integers(0, len(lines) - 1))
            if kind == "dup_line":
                lines.insert(k, lines[k])
            elif kind == "drop_line":
                del lines[k]
            else:
                toks = lines[k].split(" ")
                if len(toks) > 1:
                    a, b = draw(st.integers(0, len(toks) - 1)), draw(st.integers(0, len(toks) - 1))
                    toks[a], toks[b] = toks[b], toks[a]
                lines[k] = " ".join(toks)
            text = "\n".join(lines)
    return text


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_mutated_shipped_specs(text):
    run_pipeline(text)
