"""fearl.config.from_mapping: every problem of a nested configuration at once."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from fearl.config import from_mapping
from fearl.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    rank: int = 1


@dataclass(frozen=True)
class Outer:
    lr: float = 0.1
    warm: Inner = field(default_factory=Inner)
    lora: Inner = field(default_factory=Inner)


def test_known_keys_and_nested_tables_build():
    cfg = from_mapping(Outer, {"lr": 1, "warm": {"rank": 3}})
    assert cfg == Outer(lr=1.0, warm=Inner(rank=3))


def test_regression_unknown_keys_of_every_table_are_listed_at_once():
    # docs/training.md: "unknown keys anywhere, nested tables included, are errors listed at once";
    # the first bad table (the top level's, or the first nested one) used to stop the check
    with pytest.raises(ConfigError) as ei:
        from_mapping(Outer, {"bogus": 1, "warm": {"rnk": 2}, "lora": {"rank": "x"}}, where="f.toml")
    text = str(ei.value)
    assert "f.toml: unknown key 'bogus'" in text
    assert "f.toml.warm: unknown key 'rnk' (did you mean 'rank'?)" in text
    assert "f.toml.lora.rank: expected int, got 'x'" in text
    with pytest.raises(ConfigError, match="f.toml.warm: unknown key 'rnk'.*f.toml.lora: unknown key 'x'"):
        from_mapping(Outer, {"warm": {"rnk": 2}, "lora": {"x": 1}}, where="f.toml")
