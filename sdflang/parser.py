"""Text -> AST: reading a source file safely, the lark LALR parser, and its error messages."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken, VisitError

from . import ast
from .diagnostics import SdfError, Source, Span, error

_GRAMMAR = Path(__file__).with_name("grammar.lark")
MAX_SOURCE_BYTES = 64 << 20  # a program (or an import) larger than this is refused unread
_PARSER: Lark | None = None

# How terminals read in "expected ..." messages.
_TERMINAL_WORDS = {
    "NAME": "a name",
    "INT": "an integer",
    "FLOAT": "a number",
    "STRING": "a quoted path",
    "EQ_OP": "'==' or '!='",
    "REL_OP": "a comparison",
    "SHIFT_OP": "'<<' or '>>'",
    "ADD_OP": "'+' or '-'",
    "MUL_OP": "'*', '/' or '%'",
    "UNARY_OP": "'!' or '~'",
    "$END": "end of file",
}


def get_parser() -> Lark:
    """The process-wide LALR parser (built once, on first use)."""
    global _PARSER
    if _PARSER is None:
        _PARSER = Lark(
            _GRAMMAR.read_text(encoding="utf-8"),
            parser="lalr",
            lexer="basic",  # keywords are reserved everywhere, not only where the grammar expects them
            propagate_positions=True,
            maybe_placeholders=True,
        )
    return _PARSER


def decode_source(path: str, data: bytes) -> Source:
    """Check that raw bytes are a UTF-8 text file and wrap them as a Source."""
    if b"\x00" in data:
        where = data.index(b"\x00")
        text = data[:where].decode("utf-8", errors="replace")
        src = Source(path, text + " ")
        off = len(text)
        raise error("binary file: contains a NUL byte; .sdf programs are UTF-8 text", Span(src, off, off + 1))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        good = data[: exc.start].decode("utf-8")
        rest = data[exc.start :].decode("utf-8", errors="replace")
        src = Source(path, good + rest)
        off = len(good)
        raise error(f"file is not valid UTF-8: invalid byte sequence starting with 0x{data[exc.start]:02x}", Span(src, off, off + 1)) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    return Source(path, text)


def read_source(path: str | Path, shown: str | None = None) -> Source:
    """Read a file from disk as a Source; unreadable files are SdfErrors."""
    name = shown if shown is not None else str(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_SOURCE_BYTES + 1)  # (a device such as /dev/zero never ends)
    except IsADirectoryError:
        raise error(f"cannot read '{name}': it is a directory") from None
    except OSError as exc:
        raise error(f"cannot read '{name}': {exc.strerror or exc}") from None
    if len(data) > MAX_SOURCE_BYTES:
        raise error(f"cannot read '{name}': larger than {MAX_SOURCE_BYTES >> 20} MiB; .sdf programs are text")
    return decode_source(name, data)


_EXPR_START = {"UNARY_OP", "ADD_OP", "LPAR", "NAME", "TRUE", "FALSE", "LBRACE", "FLOAT", "INT"}
_KEYWORDS = {"import", "param", "const", "fn", "sdf", "let", "in", "where", "else", "true", "false"}


def _terminal_word(name: str, patterns) -> str:
    if name in _TERMINAL_WORDS:
        return _TERMINAL_WORDS[name]
    if name in patterns and patterns[name].type == "str":
        return f"'{patterns[name].value}'"
    return name.lower()


def _describe_expected(expected) -> str:
    """Readable 'expected ...' text: operators and expression starts are summarized."""
    parser = get_parser()
    patterns = {t.name: t.pattern for t in parser.terminals}
    rest = set(expected)
    words = []
    if _EXPR_START <= rest:
        rest -= _EXPR_START
        words.append("an expression")
    operators = {t for t in rest if t in patterns and patterns[t].type == "str" and not patterns[t].value.isalpha()
                 and patterns[t].value in _OPERATOR_TEXT} | (rest & {"EQ_OP", "REL_OP", "SHIFT_OP", "ADD_OP", "MUL_OP"})
    rest -= operators
    words = sorted({_terminal_word(t, patterns) for t in rest}) + words
    if operators:
        words.append("an operator")
    if len(words) > 6:
        words = words[:6] + ["..."]
    if len(words) <= 2:
        return " or ".join(words)
    return ", ".join(words[:-1]) + " or " + words[-1]


_OPERATOR_TEXT = {"||", "&&", "|", "^", "&", "?", "."}


def _token_text(tok: Token) -> str:
    if tok.type == "$END":
        return "end of file"
    return f"'{tok.value}'"


def _accepted(exc: UnexpectedToken) -> set[str]:
    """The terminals really acceptable at the error (LALR's lookahead sets are too generous)."""
    try:
        return set(exc.interactive_parser.accepts())
    except Exception:  # noqa: BLE001 - fall back to lark's own (larger) set
        return set(exc.expected)


def unterminated_comment(text: str) -> int | None:
    """The offset of a block comment that never closes, if any (skipping // comments and strings)."""
    i, n = 0, len(text)
    while i < n:
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text[i] == '"':
            j = text.find('"', i + 1)
            k = text.find("\n", i + 1)
            i = (n if j < 0 else j) if k < 0 or (0 <= j < k) else k
            i += 1
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            if j < 0:
                return i
            i = j + 2
        else:
            i += 1
    return None


def _syntax_error(src: Source, exc: UnexpectedInput) -> SdfError:
    comment = unterminated_comment(src.text)
    if comment is not None:
        return error("unterminated block comment: '/*' has no closing '*/'", Span(src, comment, comment + 2))
    if isinstance(exc, UnexpectedToken):
        tok = exc.token
        accepted = _accepted(exc)
        if tok.type == "$END":
            off = len(src.text.rstrip())
            return error(f"unexpected end of file; expected {_describe_expected(accepted)}", Span(src, off, off + 1))
        start = tok.start_pos if tok.start_pos is not None else 0
        span = Span(src, start, start + max(1, len(str(tok.value))))
        if str(tok.value) in _KEYWORDS and "NAME" in accepted and not _EXPR_START <= accepted:
            return error(f"'{tok.value}' is a reserved word and cannot be used as a name", span)
        return error(f"unexpected {_token_text(tok)}; expected {_describe_expected(accepted)}", span)
    if isinstance(exc, UnexpectedCharacters):
        off = exc.pos_in_stream
        ch = src.text[off] if off < len(src.text) else ""
        if ch == '"':
            return error("unterminated string: a path must close with '\"' on the same line", Span(src, off, off + 1))
        shown = ch if ch.isprintable() else f"U+{ord(ch):04X}" if ch else "?"
        return error(f"unexpected character '{shown}'", Span(src, off, off + 1))
    if isinstance(exc, UnexpectedEOF):
        off = len(src.text.rstrip())
        return error(f"unexpected end of file; expected {_describe_expected(exc.expected)}", Span(src, off, off + 1))
    raise AssertionError(f"unhandled lark error {type(exc).__name__}")


def parse_source(src: Source) -> ast.Module:
    """Parse one source into a Module, or raise an SdfError."""
    if not src.text.strip():
        raise error("empty file: a program needs at least one 'sdf' entry", Span(src, 0, 1))
    try:
        tree = get_parser().parse(src.text)
    except UnexpectedInput as exc:
        raise _syntax_error(src, exc) from None
    try:
        with deep_recursion():
            return _ToAst(src).transform(tree)
    except VisitError as exc:
        if isinstance(exc.orig_exc, SdfError):
            raise exc.orig_exc from None
        if isinstance(exc.orig_exc, RecursionError):
            raise too_deep(src) from None
        raise
    except RecursionError:
        raise too_deep(src) from None


def too_deep(src: Source) -> SdfError:
    return error("expression nested too deeply for the compiler (split it with let bindings)", Span(src, 0, 1))


@contextlib.contextmanager
def deep_recursion(limit: int = 20000):
    """Raise the recursion limit for walks whose depth follows the nesting of the source."""
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, limit))
    try:
        yield
    finally:
        sys.setrecursionlimit(old)


def _join_spans(*spans: Span) -> Span:
    out = spans[0]
    for s in spans[1:]:
        out = out.to(s)
    return out


@v_args(meta=True)
class _ToAst(Transformer):
    """One method per grammar rule, building ast nodes with spans."""

    def __init__(self, src: Source):
        super().__init__()
        self.src = src

    def _span(self, meta) -> Span:
        return Span(self.src, meta.start_pos, meta.end_pos)

    def _tok(self, tok: Token) -> Span:
        return Span(self.src, tok.start_pos, tok.end_pos)

    def _bind(self, tok: Token) -> Token:
        """A name being defined: '_' at the start and '__' are reserved for generated code."""
        if tok.value.startswith("_") or "__" in tok.value:
            raise error(f"'{tok.value}': names may not start with '_' or contain '__' (reserved for generated code)",
                        self._tok(tok))
        return tok

    # --- top level -----------------------------------------------------------------------------
    def start(self, meta, items):
        mod = ast.Module(self.src.path, source=self.src)
        for item in items:
            mod.order.append(item)
            if isinstance(item, ast.Import):
                mod.imports.append(item)
            elif isinstance(item, ast.Param):
                mod.params.append(item)
            elif isinstance(item, ast.Const):
                mod.consts.append(item)
            elif isinstance(item, ast.Function):
                mod.functions.append(item)
            elif isinstance(item, ast.Entry):
                mod.entries.append(item)
        return mod

    def import_file(self, meta, children):
        (tok,) = children
        return ast.Import(self._span(meta), tok.value[1:-1], True)

    def import_module(self, meta, children):
        (path,) = children
        return ast.Import(self._span(meta), path, False)

    def module_path(self, meta, names):
        return ".".join(n.value for n in names)

    def param_decl(self, meta, children):
        name, type_tok, default, rng = children
        self._bind(name)
        lo, hi = rng if rng is not None else (None, None)
        return ast.Param(self._span(meta), name.value, self._tok(name), type_tok.value, self._tok(type_tok), default, lo, hi)

    def range(self, meta, children):
        return tuple(children)

    def const_decl(self, meta, children):
        name, type_tok, value = children
        self._bind(name)
        return ast.Const(
            self._span(meta), name.value, self._tok(name),
            type_tok.value if type_tok else None, self._tok(type_tok) if type_tok else None, value,
        )

    def fn_decl(self, meta, children):
        name, *rest = children
        self._bind(name)
        body = rest[-1]
        ret = rest[-2]
        params = [p for p in rest[:-2] if p is not None]
        return ast.Function(
            self._span(meta), name.value, self._tok(name), params,
            ret.value if ret is not None else None, self._tok(ret) if ret is not None else None, body,
        )

    def fn_param(self, meta, children):
        name, type_tok = children
        self._bind(name)
        return ast.FnParam(name.value, self._tok(name), type_tok.value, self._tok(type_tok))

    def ret_type(self, meta, children):
        return children[0]

    def sdf_decl(self, meta, children):
        name, point, type_tok, body = children
        self._bind(name)
        self._bind(point)
        return ast.Entry(
            self._span(meta), name.value, self._tok(name), point.value, self._tok(point),
            type_tok.value if type_tok else None, self._tok(type_tok) if type_tok else None, body,
        )

    # --- blocks ----------------------------------------------------------------------------------
    def block(self, meta, children):
        *lets, result = children
        return ast.Block(self._span(meta), lets, result)

    def let_stmt(self, meta, children):
        name, type_tok, value = children
        self._bind(name)
        return ast.Let(
            name.value, self._tok(name),
            type_tok.value if type_tok else None, self._tok(type_tok) if type_tok else None, value,
        )

    # --- expressions -----------------------------------------------------------------------------
    def cond(self, meta, children):
        test, then, other = children
        return ast.Cond(self._span(meta), test, then, other)

    def _fixed(op):  # noqa: N805 - a small factory for rules with a fixed operator
        def rule(self, meta, children):
            left, right = children
            span = Span(self.src, left.span.end, right.span.start)
            return ast.Binary(self._span(meta), op, left, right, span)
        return rule

    or_op = _fixed("||")
    and_op = _fixed("&&")
    bitor_op = _fixed("|")
    bitxor_op = _fixed("^")
    bitand_op = _fixed("&")

    def _tokop(self, meta, children):
        left, op, right = children
        return ast.Binary(self._span(meta), op.value, left, right, self._tok(op))

    compare = _tokop
    shift_op = _tokop
    arith = _tokop

    def unary_op(self, meta, children):
        op, operand = children
        return ast.Unary(self._span(meta), op.value, operand)

    def field(self, meta, children):
        base, name = children
        return ast.Field(self._span(meta), base, name.value, self._tok(name))

    def method(self, meta, children):
        base, name, *args = children
        return ast.Method(self._span(meta), base, name.value, self._tok(name), [a for a in args if a is not None])

    def int_lit(self, meta, children):
        (tok,) = children
        text = tok.value
        unsigned = text[-1] in "uU"
        digits = text[:-1] if unsigned else text
        if len(digits.lstrip("0xX")) > 20:  # far beyond 32 bits; keeps int() away from huge inputs
            raise error(f"integer literal {digits[:12]}... does not fit in 32 bits", self._tok(tok))
        value = int(digits, 16) if digits[:2].lower() == "0x" else int(digits)
        return ast.IntLit(self._tok(tok), value, unsigned)

    def float_lit(self, meta, children):
        (tok,) = children
        return ast.FloatLit(self._tok(tok), float(tok.value))

    def true_lit(self, meta, children):
        return ast.BoolLit(self._span(meta), True)

    def false_lit(self, meta, children):
        return ast.BoolLit(self._span(meta), False)

    def var(self, meta, children):
        (tok,) = children
        return ast.Var(self._tok(tok), tok.value)

    def call(self, meta, children):
        name, *args = children
        return ast.Call(self._span(meta), name.value, self._tok(name), [a for a in args if a is not None])

    def reduction(self, meta, children):
        kind, var, hood, center, where, body, fallback = children
        self._bind(var)
        return ast.Reduction(
            self._span(meta), kind.value, self._tok(kind), var.value, self._tok(var),
            hood.value, self._tok(hood), center, where, body, fallback,
        )

    def where(self, meta, children):
        return children[0]

    def fallback(self, meta, children):
        return children[0]
