"""The one backend registry: every backend's name, kind, mode, config class and module.

Two modes share the names:

* ``query`` backends answer one :class:`~fearl.solvers.query.Query` with
  ``decide(net, query, *, config=None, deadline=None, seed=0) -> Result``
  (see :mod:`fearl.solvers.query`); :func:`fearl.api.verify` runs them.
* ``certify`` backends refine the sensor boxes of a property and decide each
  for all z; :func:`fearl.certify.api.certify` runs them and returns a
  Certificate.

==============  =======  =============  ===============================  ==================================
name            mode     kind           module                           guarantee of ``HOLDS`` / certified
==============  =======  =============  ===============================  ==================================
exact           query    exact          :mod:`fearl.solvers.bab`         exact (branch and bound + MILP)
milp            query    exact          :mod:`fearl.solvers.milp`        exact (MILP, HiGHS; margin, z3)
z3              query    exact          :mod:`fearl.solvers.smt`         exact (SMT, rational arithmetic)
bounds          query    sound          :mod:`fearl.solvers.bounds`      sound, incomplete (else UNKNOWN)
eprove          certify  probabilistic  :mod:`fearl.certify.eprove`      (rho, delta) for all z; proofs where bounds prove
eprove-joint-z  certify  probabilistic  :mod:`fearl.certify.eprove`      (rho, delta) over the joint (s, z) volume
enumerate       certify  exact          :mod:`fearl.certify.enumerate`   exact (every box decided formally)
==============  =======  =============  ===============================  ==================================

Modules and config classes are named, not imported: they are imported on
first use (``import fearl.solvers.registry`` stays cheap, and the certify
modules, a layer above, are reached only through their names).  All
guarantees are about the network in real arithmetic over the stored weights;
the margins and tolerances behind each are in docs/soundness.md.

The CLI help and validation, the certificate reader, ``fearl regress`` and
:func:`fearl.api.verify` read these tables; there is no other list of names.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from fearl.config import did_you_mean
from fearl.errors import ConfigError

__all__ = ["BackendInfo", "REGISTRY", "QUERY_BACKENDS", "CERTIFY_BACKENDS", "ALL_BACKENDS", "EXACT_BACKENDS",
           "BACKENDS", "KINDS", "info", "check_backend", "unknown_backend", "get_backend", "config_class",
           "resolve_config", "sharing_cores", "help_text"]

#: The kinds of guarantee a backend's positive answer carries.
KINDS = ("exact", "sound", "probabilistic")


@dataclass(frozen=True)
class BackendInfo:
    """One backend.

    Attributes:
        name: the name users type (``--backend``, TOML tables, certificates).
        mode: ``"query"`` (one verdict per precondition box) or ``"certify"``
            (a certificate of boxes for all z).
        kind: ``"exact"``, ``"sound"`` (sound, incomplete) or ``"probabilistic"``.
        module: the module that implements it (imported on first use).
        config: ``"module:Class"`` of its frozen config dataclass.
        summary: one line for help texts.
    """

    name: str
    mode: str
    kind: str
    module: str
    config: str
    summary: str


#: name -> :class:`BackendInfo`, in the order help texts list them.
REGISTRY: dict[str, BackendInfo] = {b.name: b for b in (
    BackendInfo("exact", "query", "exact", "fearl.solvers.bab", "fearl.solvers.configs:BabConfig",
                "branch and bound with CROWN and MILP leaves"),
    BackendInfo("milp", "query", "exact", "fearl.solvers.milp", "fearl.solvers.configs:MilpConfig",
                "big-M MILP on HiGHS"),
    BackendInfo("z3", "query", "exact", "fearl.solvers.smt", "fearl.solvers.smt:SmtConfig",
                "z3 in exact rationals"),
    BackendInfo("bounds", "query", "sound", "fearl.solvers.bounds", "fearl.solvers.configs:BoundsConfig",
                "IBP/CROWN bounds only (holds or unknown)"),
    BackendInfo("eprove", "certify", "probabilistic", "fearl.certify.eprove", "fearl.certify.configs:EproveConfig",
                "epsilon-ProVe for all z"),
    BackendInfo("eprove-joint-z", "certify", "probabilistic", "fearl.certify.eprove",
                "fearl.certify.configs:EproveConfig", "epsilon-ProVe over the joint (s, z) volume"),
    BackendInfo("enumerate", "certify", "exact", "fearl.certify.enumerate", "fearl.certify.configs:EnumerateConfig",
                "exact enumeration of safe boxes"),
)}

#: Names of the query backends (``fearl verify``, ``run-instance``).
QUERY_BACKENDS: tuple[str, ...] = tuple(n for n, b in REGISTRY.items() if b.mode == "query")
#: Names of the certification backends (a Certificate).
CERTIFY_BACKENDS: tuple[str, ...] = tuple(n for n, b in REGISTRY.items() if b.mode == "certify")
#: Every name.
ALL_BACKENDS: tuple[str, ...] = tuple(REGISTRY)
#: Query backends whose ``HOLDS`` is a complete, exact decision.
EXACT_BACKENDS: tuple[str, ...] = tuple(n for n in QUERY_BACKENDS if REGISTRY[n].kind == "exact")


def unknown_backend(name: Any, mode: str | None = None, *, what: str = "backend") -> ConfigError:
    """The error for an unknown name: the known ones of ``mode`` and a "did you mean"."""
    known = names(mode)
    return ConfigError(f"unknown {what} {name!r}{did_you_mean(name, known)}; known {what}s: {', '.join(known)}")


def names(mode: str | None = None) -> tuple[str, ...]:
    """The backend names of ``mode`` (``"query"`` / ``"certify"``; ``None``: all)."""
    return ALL_BACKENDS if mode is None else tuple(n for n, b in REGISTRY.items() if b.mode == mode)


def info(name: str) -> BackendInfo:
    """The :class:`BackendInfo` of ``name``.

    Raises:
        ConfigError: unknown name (the message lists the known ones).
    """
    if name not in REGISTRY:
        raise unknown_backend(name)
    return REGISTRY[name]


def check_backend(name: Any, mode: str | None = None, *, what: str = "backend") -> BackendInfo:
    """``info(name)``, checking that it is a backend of ``mode``.

    Raises:
        ConfigError: unknown name, or a backend of the other mode.
    """
    if not isinstance(name, str) or name not in REGISTRY or (mode is not None and REGISTRY[name].mode != mode):
        raise unknown_backend(name, mode, what=what)
    return REGISTRY[name]


def help_text(mode: str | None = None) -> str:
    """``"exact | milp | ..."`` for option help."""
    return " | ".join(names(mode))


def _import(modname: str, name: str):
    try:
        return importlib.import_module(modname)
    except ImportError as exc:
        raise ConfigError(f"backend {name!r} is not available ({modname}: {exc})") from None


def get_backend(name: str) -> Callable:
    """The ``decide`` function of query backend ``name``.

    Raises:
        ConfigError: unknown name or not a query backend, or the module cannot
            be imported.
    """
    b = check_backend(name, "query")
    return _import(b.module, name).decide


def config_class(name: str) -> type:
    """The frozen config dataclass of backend ``name``."""
    b = info(name)
    modname, cls_name = b.config.split(":")
    return getattr(_import(modname, name), cls_name)


def resolve_config(name: str, config: Any) -> Any:
    """``config`` (``None``, a mapping or the dataclass) as backend ``name``'s dataclass.

    Raises:
        ConfigError: unknown keys or invalid values (all unknown keys listed).
    """
    cls = config_class(name)
    if isinstance(config, cls):
        return config
    if config is None:
        return cls()
    if isinstance(config, Mapping):
        from fearl.config import from_mapping

        return from_mapping(cls, config, where=name)
    raise ConfigError(f"{name}: config must be a {cls.__name__} or a mapping, got {type(config).__name__}")


def sharing_cores(name: str, config: Any) -> Any:
    """Backend ``name``'s resolved config for one of several workers that share the machine's cores.

    The backends that start helper processes of their own yield them to the
    workers (``exact``: :meth:`fearl.solvers.configs.BabConfig.sharing_cores`,
    the raced MILP on idle cycles only); the others' configs are as resolved.
    The verdicts do not depend on it.
    """
    cfg = resolve_config(name, config)
    shared = getattr(cfg, "sharing_cores", None)
    return shared() if callable(shared) else cfg


def _lazy(name: str) -> Callable:
    def decide(net, query, *, config=None, deadline=None, seed=0):
        return get_backend(name)(net, query, config=config, deadline=deadline, seed=seed)

    decide.__name__ = f"decide_{name}"
    decide.__doc__ = f"``{REGISTRY[name].module}.decide`` (imported on first call)."
    return decide


#: query backend name -> decide(net, query, *, config=None, deadline=None, seed=0) -> Result
BACKENDS: dict[str, Callable] = {name: _lazy(name) for name in QUERY_BACKENDS}
