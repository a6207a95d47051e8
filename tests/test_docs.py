"""The docs name what the code has: glossary terms, and every option of the documented commands."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest
from typer.models import OptionInfo

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_glossary_defines_the_terms():
    text = (DOCS / "glossary.md").read_text()
    for term in ("**IBP", "**CROWN", "**BaB", "**DAgger", "**ε-ProVe / eprove", "**ρ (rho) and δ (delta)",
                 "**sound-incomplete", "**for-all-z"):
        assert term in text, term
    assert "docs/glossary.md" in (ROOT / "README.md").read_text()


def _options(fn) -> list[str]:
    out = []
    for p in inspect.signature(fn).parameters.values():
        if isinstance(p.default, OptionInfo):
            out.append(max(p.default.param_decls, key=len))
    return out


@pytest.mark.parametrize("heading, module, func", [
    ("## `fearl plot", "fearl.cli.plot_cmd", "plot"),
    ("## `fearl train check", "fearl.cli.train_cmd", "check"),
    ("## `fearl run-instances", "fearl.cli.instances_cmd", "run_instances"),
    ("## `fearl run-instance ", "fearl.cli.instances_cmd", "run_instance"),
])
def test_cli_doc_names_every_option(heading, module, func):
    import importlib

    text = (DOCS / "cli.md").read_text()
    assert heading in text, heading
    section = text[text.index(heading):]
    nxt = section.find("\n## ", 1)
    section = section if nxt < 0 else section[:nxt]
    missing = [o for o in _options(getattr(importlib.import_module(module), func)) if o not in section]
    assert not missing, f"{heading}: undocumented options {missing}"
