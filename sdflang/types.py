"""Front-end types and values: what an expression is before it is scalarized into IR nodes."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from .ir import Ty


class Type(enum.Enum):
    """The types a user can write, plus the cell type of reductions and an error marker."""

    FLOAT = ("float", Ty.F, 1)
    INT = ("int", Ty.I, 1)
    UINT = ("uint", Ty.U, 1)
    BOOL = ("bool", Ty.B, 1)
    VEC2 = ("vec2", Ty.F, 2)
    VEC3 = ("vec3", Ty.F, 3)
    MAT3 = ("mat3", Ty.F, 9)
    CELL = ("cell", None, 0)
    ERROR = ("<error>", None, 0)

    def __init__(self, spelling: str, scalar: Ty | None, size: int):
        self.spelling = spelling
        self.scalar = scalar
        self.size = size

    def __str__(self) -> str:
        return self.spelling

    @property
    def is_vector(self) -> bool:
        return self in (Type.VEC2, Type.VEC3)

    @property
    def is_numeric_scalar(self) -> bool:
        return self in (Type.FLOAT, Type.INT, Type.UINT)

    @property
    def is_integer(self) -> bool:
        return self in (Type.INT, Type.UINT)


TYPE_NAMES = {t.spelling: t for t in Type if t not in (Type.CELL, Type.ERROR)}
SCALAR_OF = {Ty.F: Type.FLOAT, Ty.I: Type.INT, Ty.U: Type.UINT, Ty.B: Type.BOOL}
VECTOR_OF_SIZE = {1: Type.FLOAT, 2: Type.VEC2, 3: Type.VEC3}


@dataclass(frozen=True)
class CellVar:
    """The loop variable of a cell reduction: its id and the IR ids of its coordinates."""

    rid: int
    size: int
    coords: tuple[int, int, int]


@dataclass(frozen=True)
class Val:
    """A typed front-end value: the IR ids of its scalar components (row-major for mat3)."""

    type: Type
    ids: tuple[int, ...]
    cell: CellVar | None = None

    @property
    def ok(self) -> bool:
        return self.type is not Type.ERROR


ERR = Val(Type.ERROR, ())


def unify_scalars(a: Type, b: Type) -> Type:
    """The common type of two numeric scalars: float beats uint beats int."""
    if Type.FLOAT in (a, b):
        return Type.FLOAT
    if Type.UINT in (a, b):
        return Type.UINT
    return Type.INT

