"""Source files, spans and the diagnostics every user-caused error becomes.

Every error a user can cause is an :class:`SdfError` carrying one or more
:class:`Diagnostic` objects, each with a :class:`Span` into a :class:`Source`.
Compiler bugs are plain assertions; they never masquerade as diagnostics.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field


@dataclass(frozen=True, eq=False, repr=False)
class Source:
    """The text of one input file and the name it is reported under."""

    path: str
    text: str

    def __post_init__(self) -> None:
        starts = [0]
        for i, ch in enumerate(self.text):
            if ch == "\n":
                starts.append(i + 1)
        object.__setattr__(self, "_line_starts", starts)

    def __repr__(self) -> str:
        return f"Source({self.path!r})"

    def line_col(self, offset: int) -> tuple[int, int]:
        """1-based line and column of a character offset."""
        starts: list[int] = self._line_starts  # type: ignore[attr-defined]
        lo, hi = 0, len(starts) - 1
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if starts[mid] <= offset:
                lo = mid
            else:
                hi = mid - 1
        return lo + 1, offset - starts[lo] + 1

    def line_text(self, line: int) -> str:
        """The text of a 1-based line, without its newline."""
        starts: list[int] = self._line_starts  # type: ignore[attr-defined]
        if line < 1 or line > len(starts):
            return ""
        end = self.text.find("\n", starts[line - 1])
        return self.text[starts[line - 1] : end if end >= 0 else len(self.text)]


@dataclass(frozen=True)
class Span:
    """A half-open character range [start, end) in a source."""

    source: Source
    start: int
    end: int

    def __repr__(self) -> str:
        line, col = self.source.line_col(self.start)
        return f"<{self.source.path}:{line}:{col}>"

    @property
    def line(self) -> int:
        return self.source.line_col(self.start)[0]

    @property
    def column(self) -> int:
        return self.source.line_col(self.start)[1]

    def to(self, other: Span) -> Span:
        """The span covering self through other (same source)."""
        return Span(self.source, min(self.start, other.start), max(self.end, other.end))


@dataclass
class Diagnostic:
    """One located message: severity is "error", "warning" or "note"."""

    severity: str
    message: str
    span: Span | None = None
    notes: list[Diagnostic] = field(default_factory=list)

    def render(self) -> str:
        """`FILE:LINE:COL: severity: message`, the source line and a caret."""
        if self.span is None:
            head = f"sdfc: {self.severity}: {self.message}"
            lines = [head]
        else:
            src = self.span.source
            line, col = src.line_col(self.span.start)
            text = src.line_text(line)
            end_line, end_col = src.line_col(max(self.span.start, self.span.end - 1))
            width = (end_col - col + 1) if end_line == line and self.span.end > self.span.start else 1
            width = max(1, min(width, len(text) - col + 1 if len(text) >= col else 1))
            shown = text.expandtabs(1) if "\t" in text else text
            caret_at = col - 1
            if len(shown) > 160:  # show a window of a very long line around the caret
                start = max(0, caret_at - 60)
                shown = ("..." if start else "") + shown[start:start + 120] + ("..." if start + 120 < len(shown) else "")
                caret_at = caret_at - start + (3 if start else 0)
                width = min(width, 120 - (caret_at - (3 if start else 0)))
            lines = [
                f"{src.path}:{line}:{col}: {self.severity}: {self.message}",
                f"    {shown}",
                "    " + " " * caret_at + "^" * max(1, width),
            ]
        out = "\n".join(lines)
        for note in self.notes:
            out += "\n" + note.render()
        return out

    def to_json(self) -> dict:
        """The diagnostic as a JSON-ready dict (positions 1-based)."""
        obj: dict = {"severity": self.severity, "message": self.message}
        if self.span is not None:
            line, col = self.span.source.line_col(self.span.start)
            end_line, end_col = self.span.source.line_col(self.span.end)
            obj.update(
                file=self.span.source.path, line=line, column=col, end_line=end_line, end_column=end_col
            )
        if self.notes:
            obj["notes"] = [n.to_json() for n in self.notes]
        return obj


class SdfError(Exception):
    """A user-caused error: one or more diagnostics, at least one an error."""

    def __init__(self, diagnostics: list[Diagnostic] | Diagnostic):
        if isinstance(diagnostics, Diagnostic):
            diagnostics = [diagnostics]
        self.diagnostics = diagnostics
        super().__init__("\n".join(d.render() for d in diagnostics))


def error(message: str, span: Span | None = None, notes: list[Diagnostic] | None = None) -> SdfError:
    """Build an SdfError with a single error diagnostic."""
    return SdfError(Diagnostic("error", message, span, notes or []))


def did_you_mean(name: str, candidates) -> str:
    """A ` (did you mean 'x'?)` suffix, or '' when nothing is close."""
    close = difflib.get_close_matches(name, sorted(set(candidates)), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""
