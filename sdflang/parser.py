"""Text -> AST: reading a source file safely, the lark LALR parser, and its error messages."""

from __future__ import annotations

from pathlib import Path

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken, VisitError

from . import ast
from .diagnostics import SdfError, Source, Span, error

_GRAMMAR = Path(__file__).with_name("grammar.lark")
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
        raise error(f"file is not valid UTF-8: byte 0x{data[exc.start]:02x} cannot start a character here", Span(src, off, off + 1)) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    return Source(path, text)


def read_source(path: str | Path, shown: str | None = None) -> Source:
    """Read a file from disk as a Source; unreadable files are SdfErrors."""
    name = shown if shown is not None else str(path)
    try:
        data = Path(path).read_bytes()
    except IsADirectoryError:
        raise error(f"cannot read '{name}': it is a directory") from None
    except OSError as exc:
        raise error(f"cannot read '{name}': {exc.strerror or exc}") from None
    return decode_source(name, data)


def _describe_expected(expected) -> str:
    parser = get_parser()
    patterns = {t.name: t.pattern for t in parser.terminals}
    words = []
    for name in sorted(expected):
        if name in _TERMINAL_WORDS:
            words.append(_TERMINAL_WORDS[name])
        elif name in patterns and patterns[name].type == "str":
            words.append(f"'{patterns[name].value}'")
        else:
            words.append(name.lower())
    words = sorted(set(words))
    if len(words) > 8:
        return ", ".join(words[:8]) + ", ..."
    return " or ".join(words) if len(words) <= 2 else ", ".join(words[:-1]) + " or " + words[-1]


def _token_text(tok: Token) -> str:
    if tok.type == "$END":
        return "end of file"
    return f"'{tok.value}'"


def _syntax_error(src: Source, exc: UnexpectedInput) -> SdfError:
    if isinstance(exc, UnexpectedToken):
        tok = exc.token
        if tok.type == "$END":
            off = len(src.text.rstrip()) or 0
            return error(f"unexpected end of file; expected {_describe_expected(exc.expected)}", Span(src, off, off + 1))
        start = tok.start_pos if tok.start_pos is not None else 0
        msg = f"unexpected {_token_text(tok)}; expected {_describe_expected(exc.expected)}"
        return error(msg, Span(src, start, start + max(1, len(str(tok.value)))))
    if isinstance(exc, UnexpectedCharacters):
        off = exc.pos_in_stream
        ch = src.text[off] if off < len(src.text) else ""
        if ch == '"':
            return error("unterminated string: a path must close with '\"' on the same line", Span(src, off, off + 1))
        if src.text.startswith("/*", off):
            return error("unterminated block comment", Span(src, off, off + 2))
        shown = repr(ch)[1:-1] if ch.isprintable() else f"U+{ord(ch):04X}" if ch else "?"
        msg = f"unexpected character '{shown}'"
        if exc.allowed:
            msg += f"; expected {_describe_expected(exc.allowed)}"
        return error(msg, Span(src, off, off + 1))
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
        return _ToAst(src).transform(tree)
    except VisitError as exc:
        if isinstance(exc.orig_exc, SdfError):
            raise exc.orig_exc from None
        raise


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

    # --- top level -----------------------------------------------------------------------------
    def start(self, meta, items):
        mod = ast.Module(self.src.path)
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
        lo, hi = rng if rng is not None else (None, None)
        return ast.Param(self._span(meta), name.value, self._tok(name), type_tok.value, self._tok(type_tok), default, lo, hi)

    def range(self, meta, children):
        return tuple(children)

    def const_decl(self, meta, children):
        name, type_tok, value = children
        return ast.Const(
            self._span(meta), name.value, self._tok(name),
            type_tok.value if type_tok else None, self._tok(type_tok) if type_tok else None, value,
        )

    def fn_decl(self, meta, children):
        name, *rest = children
        body = rest[-1]
        ret = rest[-2]
        params = [p for p in rest[:-2] if p is not None]
        return ast.Function(
            self._span(meta), name.value, self._tok(name), params,
            ret.value if ret is not None else None, self._tok(ret) if ret is not None else None, body,
        )

    def fn_param(self, meta, children):
        name, type_tok = children
        return ast.FnParam(name.value, self._tok(name), type_tok.value, self._tok(type_tok))

    def ret_type(self, meta, children):
        return children[0]

    def sdf_decl(self, meta, children):
        name, point, type_tok, body = children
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
        return ast.Reduction(
            self._span(meta), kind.value, self._tok(kind), var.value, self._tok(var),
            hood.value, self._tok(hood), center, where, body, fallback,
        )

    def where(self, meta, children):
        return children[0]

    def fallback(self, meta, children):
        return children[0]
