"""FEARL's error hierarchy.

Every error a user can provoke derives from :class:`FearlError`.  The CLI
catches ``FearlError`` and prints ``str(err)`` (no traceback) and exits with
code 2.  Anything else escaping is a bug.

Errors that point into a file carry a :class:`SourceLocation`; their message
starts with ``file:line:col:`` like a compiler's.  A stage that can find
several problems at once raises :class:`ErrorList` (a ``FearlError`` itself)
so the user sees all of them in one run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence


@dataclass(frozen=True)
class SourceLocation:
    """A position in a text file (1-based line and column)."""

    file: str
    line: int
    col: int

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


class FearlError(Exception):
    """Root of every error FEARL raises on purpose.

    Args:
        message: human-readable description, without location prefix.
        location: where in a source file the problem is, if known.
    """

    def __init__(self, message: str, location: SourceLocation | None = None):
        self.message = message
        self.location = location
        super().__init__(str(self))

    def __str__(self) -> str:  # "props.spec:12:7: empty interval ..."
        if self.location is None:
            return self.message
        return f"{self.location}: {self.message}"


class ErrorList(FearlError):
    """Several problems found in one pass; ``errors`` keeps each of them."""

    def __init__(self, errors: Sequence[FearlError]):
        self.errors: tuple[FearlError, ...] = tuple(errors)
        super().__init__("\n".join(str(e) for e in self.errors))

    @classmethod
    def raise_if_any(cls, errors: Iterable[FearlError]) -> None:
        errors = list(errors)
        if len(errors) == 1:
            raise errors[0]
        if errors:
            raise cls(errors)


# --- one error type per pipeline stage --------------------------------------
class SpecError(FearlError):
    """Parse / lowering / validation problem in a property file."""


class VnnlibError(SpecError):
    """Problem in a VNN-LIB file."""


class NetworkError(FearlError):
    """A network file cannot be loaded, is unsupported, or disagrees with onnxruntime."""


class ConfigError(FearlError):
    """A configuration mapping has unknown keys or invalid values."""


class VerificationError(FearlError):
    """The verification stage was asked something inconsistent (dims mismatch...)."""


class VerificationErrorList(ErrorList, VerificationError):
    """Several :class:`VerificationError` at once: both an :class:`ErrorList` and a ``VerificationError``."""


class CertificateError(FearlError):
    """A certificate is malformed, does not match the model/spec, or fails re-checking."""


class ShieldError(FearlError):
    """The runtime shield cannot produce an allowed action (fail-closed) or is misused."""


class EnvError(FearlError):
    """Environment construction / usage problem."""


class TrainingError(FearlError):
    """Training stack problem (missing optional dependency, bad config...)."""


class UsageError(ConfigError):
    """A command-line option or argument is unusable (bad value, unwritable output path); exit code 2."""
