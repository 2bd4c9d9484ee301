"""Integer hashes of cell coordinates and per-cell random numbers, built from plain IR ops.

Everything is uint32 arithmetic with wrap-around, so every backend computes the same bits.

- ``hash3(ix, iy, iz)``: the seed's multilinear hash (eq. 1, 21),
  ``t = M * sum_{i,j,k in {0,1}} a_ijk qx^i qy^j qz^k`` (mod 2^32), with the coordinates
  reinterpreted as uint32 and the prime coefficients below.
- ``rnd(t, k)``: the k-th uniform number in [0, 1) of the stream seeded by t:
  ``pcg(t + k * 0x9E3779B9) >> 8`` scaled by 2^-24, where pcg is the PCG-RXS-M-XS
  permutation (Jarzynski and Olano, "Hash Functions for GPU Rendering", JCGT 2020).
  Values are multiples of 2^-24, so they are exact in float32 and never reach 1.
"""

from __future__ import annotations

from .ir import Graph, Op, Ty

# a_ijk for (i, j, k) = 000, 100, 010, 001, 110, 101, 011, 111: all primes below 2^32.
MULTILINEAR_A = (
    374761393, 73856093, 19349663, 83492791, 2246822519, 3266489917, 668265263, 2654435761,
)
# M: odd, so multiplying by it permutes the uint32 values.
MULTILINEAR_M = 0x27D4EB2D
GOLDEN = 0x9E3779B9
PCG_MUL, PCG_INC, PCG_WORD = 747796405, 2891336453, 277803737


def _u(g: Graph, v: int) -> int:
    return g.const(Ty.U, v)


def multilinear_hash(g: Graph, ix: int, iy: int, iz: int) -> int:
    """IR for the multilinear hash of three int coordinate nodes; returns a uint node."""
    qx, qy, qz = (g.add(Op.CAST, Ty.U, (c,)) for c in (ix, iy, iz))

    def mul(a: int, b: int) -> int:
        return g.add(Op.MUL, Ty.U, (a, b))

    monomials = [
        None, qx, qy, qz, mul(qx, qy), mul(qx, qz), mul(qy, qz), mul(mul(qx, qy), qz),
    ]
    total = _u(g, MULTILINEAR_A[0])
    for coef, mono in zip(MULTILINEAR_A[1:], monomials[1:]):
        total = g.add(Op.ADD, Ty.U, (total, mul(_u(g, coef), mono)))
    return mul(_u(g, MULTILINEAR_M), total)


def pcg(g: Graph, v: int) -> int:
    """IR for the PCG-RXS-M-XS permutation of a uint node."""
    state = g.add(Op.ADD, Ty.U, (g.add(Op.MUL, Ty.U, (v, _u(g, PCG_MUL))), _u(g, PCG_INC)))
    amount = g.add(Op.ADD, Ty.U, (g.add(Op.SHR, Ty.U, (state, _u(g, 28))), _u(g, 4)))
    word = g.add(Op.BXOR, Ty.U, (g.add(Op.SHR, Ty.U, (state, amount)), state))
    word = g.add(Op.MUL, Ty.U, (word, _u(g, PCG_WORD)))
    return g.add(Op.BXOR, Ty.U, (g.add(Op.SHR, Ty.U, (word, _u(g, 22))), word))


def random01(g: Graph, t: int, k: int) -> int:
    """IR for rnd(t, k): uint nodes t and k -> a float node in [0, 1)."""
    mixed = g.add(Op.ADD, Ty.U, (t, g.add(Op.MUL, Ty.U, (k, _u(g, GOLDEN)))))
    bits = g.add(Op.SHR, Ty.U, (pcg(g, mixed), _u(g, 8)))
    return g.add(Op.MUL, Ty.F, (g.add(Op.CAST, Ty.F, (bits,)), g.const(Ty.F, 2.0**-24)))
