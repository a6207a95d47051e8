"""S-expression reader that keeps ``line:col`` on every node.

Stage 1 of the spec pipeline (text -> :class:`SList` / :class:`SAtom` trees).
It knows nothing about FEARL forms; :mod:`fearl.spec.parser` gives them meaning.
The same reader serves VNN-LIB-style text (``;`` comments, parentheses, atoms).

The reader never stops at the first problem: it returns every syntax error it
found (unbalanced parentheses, malformed numbers, stray characters) together
with the trees it could still build, so later stages can report more at once.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from fearl.errors import SourceLocation, SpecError

# A number: optional sign, digits with optional fraction (or a leading-dot
# fraction), optional exponent.  ``inf``/``nan`` are deliberately not numbers.
NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
# Anything that *starts* like a number must be one ("0.5.3" is a bad number,
# not a name).
_NUMBERISH_RE = re.compile(r"[+-]?\.?\d")
_DELIMS = set("() \t\r\n;")
#: Line breaks, as ``str.splitlines`` (and editors) see them: a ``;`` comment ends at any of them, so a
#: comment cannot silently run over a line break an editor shows (U+2028, NEL, ...) and swallow what follows
_LINE_BREAKS = frozenset("\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029")
_LINE_BREAK_RE = re.compile("[" + "".join(sorted(_LINE_BREAKS)) + "]")


@dataclass(frozen=True)
class SAtom:
    """A token that is not a parenthesis.

    Attributes:
        text: the token as written.
        loc: where it starts (compared loosely: excluded from ``==``).
    """

    text: str
    loc: SourceLocation = field(compare=False)

    @property
    def is_number(self) -> bool:
        return bool(NUMBER_RE.match(self.text))

    @property
    def looks_numeric(self) -> bool:
        """Starts like a number (so it must parse as one)."""
        return bool(_NUMBERISH_RE.match(self.text))

    def number(self) -> float:
        """The finite float value; raises :class:`SpecError` if not a number."""
        if not self.is_number:
            raise SpecError(f"bad number '{self.text}'", self.loc)
        v = float(self.text)
        if not math.isfinite(v):
            raise SpecError(f"number out of range '{self.text}'", self.loc)
        return v


@dataclass(frozen=True)
class SList:
    """A parenthesised list; ``loc`` is the position of its ``(``."""

    items: tuple["SAtom | SList", ...]
    loc: SourceLocation = field(compare=False)
    end: SourceLocation | None = field(default=None, compare=False)

    @property
    def head(self) -> str | None:
        """The text of the first item when it is an atom (the form's keyword)."""
        if self.items and isinstance(self.items[0], SAtom):
            return self.items[0].text
        return None


SExpr = SAtom | SList


@dataclass(frozen=True)
class Comment:
    """A ``;`` comment (text without the leading ``;`` run and one space)."""

    text: str
    loc: SourceLocation


@dataclass(frozen=True)
class ReadResult:
    """What :func:`read` found: top-level forms, comments, syntax errors."""

    forms: tuple[SExpr, ...]
    comments: tuple[Comment, ...]
    errors: tuple[SpecError, ...]


def read(text: str, filename: str = "<string>") -> ReadResult:
    """Tokenise and read ``text`` into S-expressions.

    Args:
        text: the file contents.
        filename: used in every :class:`SourceLocation`.

    Returns:
        A :class:`ReadResult`; ``errors`` is empty when the text is well formed.
        Unclosed lists are closed at end of file (and reported at their ``(``).
    """
    errors: list[SpecError] = []
    comments: list[Comment] = []
    # stack of (open location, items)
    stack: list[tuple[SourceLocation, list[SExpr]]] = []
    top: list[SExpr] = []
    i, n = 0, len(text)
    line, col = 1, 1

    def loc() -> SourceLocation:
        return SourceLocation(filename, line, col)

    while i < n:
        c = text[i]
        if c in _LINE_BREAKS:
            i += 2 if text.startswith("\r\n", i) else 1
            line, col = line + 1, 1
            continue
        if c.isspace():  # any other whitespace (\t, \r, \u2028...) separates tokens
            i += 1
            col += 1
            continue
        if c == ";":
            start = loc()
            m = _LINE_BREAK_RE.search(text, i)
            j = n if m is None else m.start()
            body = text[i:j].lstrip(";")
            if body.startswith(" "):
                body = body[1:]
            comments.append(Comment(body.rstrip(), start))
            col += j - i
            i = j
            continue
        if c == "(":
            stack.append((loc(), []))
            i += 1
            col += 1
            continue
        if c == ")":
            here = loc()
            if not stack:
                errors.append(SpecError("unbalanced ')': no matching '('", here))
            else:
                open_loc, items = stack.pop()
                node = SList(tuple(items), open_loc, here)
                (stack[-1][1] if stack else top).append(node)
            i += 1
            col += 1
            continue
        # atom
        start = loc()
        j = i
        while j < n and text[j] not in _DELIMS and not text[j].isspace():
            j += 1
        tok = text[i:j]
        col += j - i
        i = j
        atom = SAtom(tok, start)
        if atom.looks_numeric and not atom.is_number:
            errors.append(SpecError(f"bad number '{tok}'", start))
        elif not all(ch.isprintable() for ch in tok):
            errors.append(SpecError(f"unexpected character in '{tok.encode('unicode_escape').decode()}'", start))
        (stack[-1][1] if stack else top).append(atom)
    # close what is still open, innermost first, reporting each '('
    while stack:
        open_loc, items = stack.pop()
        errors.append(SpecError("unbalanced '(': not closed before end of file", open_loc))
        node = SList(tuple(items), open_loc, None)
        (stack[-1][1] if stack else top).append(node)
    errors.sort(key=lambda e: (e.location.line, e.location.col) if e.location else (0, 0))
    return ReadResult(tuple(top), tuple(comments), tuple(errors))


def to_text(node: SExpr) -> str:
    """Single-line text of a node (for messages)."""
    if isinstance(node, SAtom):
        return node.text
    return "(" + " ".join(to_text(x) for x in node.items) + ")"
