"""Typed, frozen configuration helpers.

Every stage takes a frozen dataclass config.  :func:`from_mapping` builds one
from a plain mapping (TOML/JSON/CLI) and rejects unknown keys, listing all of
them at once; :func:`to_dict` gives the resolved config written beside results.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

from fearl.errors import ConfigError, SourceLocation

__all__ = ["from_mapping", "to_dict", "resolve", "load_toml", "did_you_mean"]

T = TypeVar("T")


def from_mapping(cls: type[T], mapping: Mapping[str, Any] | None, *, where: str = "config") -> T:
    """Build dataclass ``cls`` from ``mapping``; unknown keys are errors.

    Values are coerced to the annotated scalar type where that is lossless
    (int -> float, list -> tuple).  Nested dataclass fields accept mappings.
    """
    if mapping is None:
        return cls()  # type: ignore[call-arg]
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    unknown = [k for k in mapping if k not in fields]
    problems: list[str] = []
    if unknown:
        msgs = []
        for k in unknown:
            close = difflib.get_close_matches(k, fields.keys(), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            msgs.append(f"{where}: unknown key {k!r}{hint}")
        problems.append("; ".join(msgs) + f". Known keys: {', '.join(sorted(fields))}")
    kwargs: dict[str, Any] = {}
    for k, v in mapping.items():
        if k not in fields:
            continue
        try:  # the problems of every table at once, nested ones included, not only the first
            kwargs[k] = _coerce(hints.get(k), v, f"{where}.{k}")
        except ConfigError as exc:
            problems.append(str(exc))
    if problems:
        raise ConfigError("; ".join(problems))
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _coerce(tp: Any, v: Any, where: str) -> Any:
    if tp is None:
        return v
    if dataclasses.is_dataclass(tp) and isinstance(v, Mapping):
        return from_mapping(tp, v, where=where)
    origin = typing.get_origin(tp)
    if tp is float and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    if tp is float and not isinstance(v, (int, float)) or tp is int and (
        not isinstance(v, int) or isinstance(v, bool)
    ):
        raise ConfigError(f"{where}: expected {tp.__name__}, got {v!r}")
    if tp is bool and not isinstance(v, bool):
        raise ConfigError(f"{where}: expected true/false, got {v!r}")
    if origin is tuple and isinstance(v, list):
        return tuple(v)
    return v


_TOML_POS = re.compile(r"\s*\(at line (\d+), column (\d+)\)")


def load_toml(path, *, what: str = "config file") -> dict[str, Any]:
    """Read a TOML file; every failure is a located :class:`ConfigError` (the one TOML loader).

    Args:
        path: the file.
        what: what the file is, for messages (``"suite file"``, ``"config file"``).

    Raises:
        ConfigError: unreadable file, not UTF-8, or a TOML syntax error
            (located ``file:line:col``).
    """
    import tomllib

    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, expected a {what}")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: {what} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = _TOML_POS.search(msg)
        loc = SourceLocation(str(path), int(m.group(1)), int(m.group(2))) if m else None
        raise ConfigError(f"TOML syntax error: {_TOML_POS.sub('', msg).strip()}", loc if loc else None) from None


def did_you_mean(word: str, known) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``known``, or ``""``."""
    close = difflib.get_close_matches(str(word), [str(k) for k in known], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def to_dict(cfg: Any) -> dict[str, Any]:
    """The resolved configuration as JSON-ready data."""
    return dataclasses.asdict(cfg)


def resolve(cls: type[T], config: Any, where: str) -> T:
    """``config`` as a ``cls`` instance: ``None`` -> defaults, mapping -> :func:`from_mapping`, instance as is."""
    if config is None:
        return cls()  # type: ignore[call-arg]
    if isinstance(config, cls):
        return config
    if isinstance(config, Mapping):
        return from_mapping(cls, config, where=where)
    raise ConfigError(f"{where}: expected a {cls.__name__} or a mapping, got {type(config).__name__}")
