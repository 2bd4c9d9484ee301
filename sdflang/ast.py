"""The abstract syntax tree: plain dataclasses, each with the span it came from."""

from __future__ import annotations

from dataclasses import dataclass, field

from .diagnostics import Span


@dataclass
class Expr:
    span: Span


@dataclass
class IntLit(Expr):
    value: int
    unsigned: bool


@dataclass
class FloatLit(Expr):
    value: float


@dataclass
class BoolLit(Expr):
    value: bool


@dataclass
class Var(Expr):
    name: str


@dataclass
class Call(Expr):
    name: str
    name_span: Span
    args: list[Expr]


@dataclass
class Field(Expr):
    """`base.name`: a swizzle, or a field of a cell in a reduction."""

    base: Expr
    name: str
    name_span: Span


@dataclass
class Method(Expr):
    """`base.name(args)`: a cell method such as `c.rand(0)`."""

    base: Expr
    name: str
    name_span: Span
    args: list[Expr]


@dataclass
class Unary(Expr):
    op: str
    operand: Expr


@dataclass
class Binary(Expr):
    op: str
    left: Expr
    right: Expr
    op_span: Span


@dataclass
class Cond(Expr):
    test: Expr
    then: Expr
    other: Expr


@dataclass
class Let:
    name: str
    name_span: Span
    type_name: str | None
    type_span: Span | None
    value: Expr


@dataclass
class Block(Expr):
    lets: list[Let]
    result: Expr


@dataclass
class Reduction(Expr):
    """`min c in cells3(x) where cond { body } else fallback`."""

    kind: str
    kind_span: Span
    var: str
    var_span: Span
    hood: str
    hood_span: Span
    center: Expr
    where: Expr | None
    body: Block
    fallback: Expr | None


@dataclass
class Import:
    span: Span
    path: str  # a file path relative to the importer, or a dotted module name
    is_file: bool


@dataclass
class Param:
    span: Span
    name: str
    name_span: Span
    type_name: str
    type_span: Span
    default: Expr
    lo: Expr | None
    hi: Expr | None


@dataclass
class Const:
    span: Span
    name: str
    name_span: Span
    type_name: str | None
    type_span: Span | None
    value: Expr


@dataclass
class FnParam:
    name: str
    name_span: Span
    type_name: str
    type_span: Span


@dataclass
class Function:
    span: Span
    name: str
    name_span: Span
    params: list[FnParam]
    ret_type: str | None
    ret_span: Span | None
    body: Expr


@dataclass
class Entry:
    span: Span
    name: str
    name_span: Span
    point: str
    point_span: Span
    point_type: str | None
    point_type_span: Span | None
    body: Expr


@dataclass
class Module:
    """One parsed file."""

    path: str
    source: object = None
    imports: list[Import] = field(default_factory=list)
    params: list[Param] = field(default_factory=list)
    consts: list[Const] = field(default_factory=list)
    functions: list[Function] = field(default_factory=list)
    entries: list[Entry] = field(default_factory=list)
    order: list[object] = field(default_factory=list)
