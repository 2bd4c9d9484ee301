"""The tuning constants of the analysis, in one place: pieces, budgets, depths and tolerances, each
with what it tunes. Changing one changes bounds (the generated code reads COND_PIECES, COND_RATIO
and SUM_PIECES too: backends/bound.py)."""

# The reported bound is the smaller of the gradient's and the rules', inflated by this (relative) for rounding.
INFLATE = 1e-9

# How far (in cells) a compact support may be shown to reach past a sum reduction's window, for the
# rounding of the support's arithmetic: the field may then jump by at most this times its slope.
EDGE = 1e-9

# How far (in cells) a min reduction's particle may be shown to reach past its cell, for the rounding
# of the extent's arithmetic (0.5 + (0.5 - r) (2 u - 1) - r is -2.8e-17 at u = 0 for some r): the
# clamped field is then within sqrt(3) times this of a continuous one (spec/lipschitz.md).
CELL_TOL = 1e-12

# Univariate subdivision (Analysis._univariate): how many pieces, the most nodes re-evaluated, how
# many dominators each node keeps.
PIECES = 32
UNI_NODES = 48
DOM_DEPTH = 12
PERIOD_PIECES = 128  # pieces of one period (Analysis._period): sums of harmonics need finer pieces
PERIOD_MULTIPLE = 64  # the highest harmonic a periodic sub-expression may hold (Analysis._period)

# min(c, X) (conditioned.py).
COND_NODES = 400  # the most nodes below X of min(c, X) that conditioned_norm takes
COND_PIECES = 96  # pieces of a factor of a product that the condition bounds only jointly
COND_RATIO = 2.0 ** 0.125  # their geometric ratio (the smallest starts at 0)
SUM_PIECES = 24  # pieces of a summand of a sum of two non-negative parts under a min (sum_edges)

# Sum reductions by pieces (pieces.py).
SUBWIN = 2  # pieces per axis of the centre's position in its cell (Analysis._sum_by_pieces)
SUBWIN_NODES = 400  # the most body nodes re-evaluated per piece
SUBWIN_WORK = 8000  # the most node evaluations for one reduction (else the plain rule alone)
SUBWIN_SHARE = True  # reuse a body node's bound across the boxes that give it the same inputs (_sum_by_pieces)

# The most entries a cache across analyses holds before it is cleared (caches.py: subdivisions,
# spectral norms, orbit representatives).
SUBDIVIDED_MAX = 20000

VECTOR_PIECES = True  # _subdivide evaluates all pieces at once in arrays where it can

# The leaves of cells._multilinear_range, whose extremes it takes at the corners of their box.
MULTILINEAR_LEAVES = 10  # at most 2^10 corners

# The refinement over the angles (tree.py, angles.py).
MAX_BOXES = 5832  # 18^3: tight enough for the TPMS (<= 1.5x), within the 20 ms budget
WORK_NODES = 27  # entries (or branches together) larger than this get proportionally fewer boxes
TREE_DEPTH = 200  # min/max nesting refined branch by branch (deeper chains keep their plain bounds)
SPLIT_DEPTH = 3  # sums split into separately refined operands, at most this many levels deep
SPLIT_ANGLES = 12  # the most angles of a sum that is split (larger sums rarely gain and cost time)

# Sums of functions of linear forms (ridge.py).
RIDGE_GENERATORS = 12  # the most generators enumerated exactly (2^12 vertices); smaller ones are boxed
RIDGE_TERMS = 256  # sums with more terms are left to the other rules
RIDGE_PARALLEL = 1e-12  # |d1 x d2| below which two unit directions count as one (relative rounding)

# The searches over the fundamental boxes of the angles' symmetries (symmetry.py).
SEARCH_TOL = 0.01  # the search splits boxes whose bound exceeds the best centre's value by 1%
SEARCH_START = 4  # boxes per angle of the search's first grid (a multiple of 4: every box then lies
#                   within a quarter of the circle in each angle, which v_sincos_quarter relies on)
SEARCH_BATCH = 32  # the fewest boxes split at once
SEARCH_CENTRES = 512  # centres evaluated per round (of the new boxes with the largest bounds)
SYMMETRY_MAX_POINTS = 4096  # the largest check grid (M^m points) of the symmetry search: 16^3
SYMMETRY_TOL = 1e-13  # relative: |G|^2 must agree this well at every check point (see angle_symmetries)
RANGE_BOXES = 512  # the box budget of refine_range's search
