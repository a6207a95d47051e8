"""Names of the query backends and how to get their ``decide`` functions.

Every backend answers the same :class:`~fearl.solvers.query.Query` with the
same ``decide(net, query, *, config=None, deadline=None, seed=0) -> Result``
signature (see :mod:`fearl.solvers.query`).  Modules are imported on first use
so ``import fearl.solvers.registry`` stays cheap.

=========  ===========================  ==================================
name       module                       guarantee of ``HOLDS``
=========  ===========================  ==================================
exact      :mod:`fearl.solvers.bab`     exact (branch and bound + MILP)
milp       :mod:`fearl.solvers.milp`    exact (MILP, HiGHS; margin, z3)
z3         :mod:`fearl.solvers.smt`     exact (SMT, rational arithmetic)
bounds     :mod:`fearl.solvers.bounds`  sound, incomplete (else UNKNOWN)
=========  ===========================  ==================================

All guarantees are about the network in real arithmetic over the stored
weights; the margins and tolerances behind each are in docs/soundness.md.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Mapping

from fearl.errors import ConfigError

#: backend name -> (module, config class name in that module or fearl.solvers.configs)
_MODULES: dict[str, tuple[str, str]] = {
    "exact": ("fearl.solvers.bab", "BabConfig"),
    "milp": ("fearl.solvers.milp", "MilpConfig"),
    "z3": ("fearl.solvers.smt", "SmtConfig"),
    "bounds": ("fearl.solvers.bounds", "BoundsConfig"),
}

#: Backends whose ``HOLDS`` is a complete, exact decision.
EXACT_BACKENDS = ("exact", "milp", "z3")


def _lazy(name: str) -> Callable:
    def decide(net, query, *, config=None, deadline=None, seed=0):
        return get_backend(name)(net, query, config=config, deadline=deadline, seed=seed)

    decide.__name__ = f"decide_{name}"
    decide.__doc__ = f"``{_MODULES[name][0]}.decide`` (imported on first call)."
    return decide


#: name -> decide(net, query, *, config=None, deadline=None, seed=0) -> Result
BACKENDS: dict[str, Callable] = {name: _lazy(name) for name in _MODULES}


def _unknown(name: Any) -> ConfigError:
    return ConfigError(f"unknown backend {name!r}; known backends: {', '.join(BACKENDS)}")


def _module(name: str):
    if name not in _MODULES:
        raise _unknown(name)
    modname = _MODULES[name][0]
    try:
        return importlib.import_module(modname)
    except ImportError as exc:
        raise ConfigError(f"backend {name!r} is not available ({modname}: {exc})") from None


def get_backend(name: str) -> Callable:
    """The ``decide`` function of backend ``name``.

    Raises:
        ConfigError: unknown name (the message lists the known ones), or the
            module cannot be imported.
    """
    return _module(name).decide


def config_class(name: str) -> type | None:
    """The frozen config dataclass of backend ``name`` (``None`` if it has none)."""
    mod = _module(name)
    cls_name = _MODULES[name][1]
    cls = getattr(mod, cls_name, None)
    if cls is None:
        try:
            cls = getattr(importlib.import_module("fearl.solvers.configs"), cls_name, None)
        except ImportError:
            cls = None
    return cls


def resolve_config(name: str, config: Any) -> Any:
    """``config`` (``None``, a mapping or the dataclass) as backend ``name``'s dataclass.

    Raises:
        ConfigError: unknown keys or invalid values (all unknown keys listed).
    """
    cls = config_class(name)
    if cls is None or (config is not None and isinstance(config, cls)):
        return config
    if config is None:
        return cls()
    if isinstance(config, Mapping):
        from fearl.config import from_mapping

        return from_mapping(cls, config, where=name)
    raise ConfigError(f"{name}: config must be a {cls.__name__} or a mapping, got {type(config).__name__}")
