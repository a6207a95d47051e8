"""Files shipped inside the ``fearl`` package (found the same way in a checkout and in a wheel).

The property files live in the repository's ``specs/`` folder (the user-facing
copy, the one source of truth); ``fearl/data/specs`` is a link to it, so
setuptools puts the files into the wheel as package data and an installed
``fearl`` finds them next to its own modules.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SPECS_DIR", "shipped_spec", "shipped_specs"]

#: Folder of the shipped ``.spec`` files (inside the installed package).
SPECS_DIR: Path = Path(__file__).resolve().parent / "data" / "specs"


def shipped_specs() -> list[str]:
    """Names of the shipped property files, sorted (e.g. ``"playground.spec"``)."""
    return sorted(p.name for p in SPECS_DIR.glob("*.spec"))


def shipped_spec(name: str) -> Path:
    """Path of the shipped property file ``name`` (``"playground.spec"`` or ``"playground"``).

    Raises:
        FileNotFoundError: no such shipped file (the message lists the ones there are).
    """
    file = name if name.endswith(".spec") else f"{name}.spec"
    path = SPECS_DIR / file
    if not path.is_file():
        raise FileNotFoundError(f"no shipped spec {name!r}; shipped: {', '.join(shipped_specs()) or 'none'}")
    return path
