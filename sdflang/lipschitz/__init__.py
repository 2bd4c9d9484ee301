"""Static Lipschitz bounds: sup |grad f| over all points, with the derivation (spec/lipschitz.md).

The public API, re-exported from the package's files (one role each):

- ``entry.py``: :func:`analyze`, :func:`analyze_box`, :func:`param_intervals`; ``report.py``: the
  ``--explain`` text (:func:`explain`, ``Bound.explain``); ``values.py``: :class:`Bound`,
  :class:`NodeBound` and the gradients' arithmetic;
- ``analysis.py``: the pass over an entry's graph and the rule of each op (:class:`Analysis`), whose
  refinements are its mixins: ``cells.py`` (cell reductions: supports, particles), ``pieces.py``
  (sum reductions by pieces), ``subdivide.py`` (univariate subdivision), ``rotations.py`` (slopes of
  vectors and rotations);
- ``tree.py``: the refinement branch by branch (:func:`refine_tree`), with ``conditioned.py``
  (min(c, X)), ``angles.py`` and ``symmetry.py`` (the searches over angles), ``ridge.py`` (the
  directions of a sum's terms);
- ``dual.py``: the interval/dual domain (:class:`Domain`), the forward rules every consumer runs
  (numpy arrays here, C-like text in backends/bound.py); ``boxes.py`` and ``domain.py``: interval
  arithmetic over boxes of angles, in numpy arrays;
- ``constants.py``: the tuning constants; ``caches.py``: what analyses remember across programs.

A test that replaces a name the analysis looks up (a function, a flag) patches it in the file that
reads it (``lipschitz.symmetry.angle_symmetries``, ``lipschitz.pieces.SUBWIN_SHARE``): the names
here are other bindings of the same objects, and rebinding one of them changes nothing the analysis
reads.
"""

from .analysis import Analysis
from .angles import box_side, gram_ratio, most_used, refine_over_angles, select_angles
from .boxes import angle_box, box_fixed, box_grad, grid_range, multiple_of, natural_nodes, point_box_bound
from .caches import SUBDIVIDED, clear_caches
from .conditioned import (
                          CondStructure,
                          cond_bound,
                          cond_pieces,
                          conditioned_eval,
                          conditioned_structure,
                          narrow,
                          part_ranges,
                          sum_edges,
)
from .constants import COND_PIECES, COND_RATIO, INFLATE, RIDGE_GENERATORS, SUM_PIECES
from .domain import TWO_PI_, grid_indices, spectral, v_sincos, v_sincos_quarter
from .dual import ARRAYS, BOXES, CASES, FLOATS, FORWARD_OPS, ArrayDomain, Domain, FloatDomain, SinCos
from .entry import analyze, analyze_box, param_intervals
from .report import explain
from .ridge import RIDGE_HOW
from .symmetry import angle_symmetries, orbit_representatives, refine_range, symmetry_tables
from .tree import COND_HOW, SPLIT_HOW, refine_tree
from .values import NO_GRAD, Bound, Grad, NodeBound

__all__ = [
    "COND_HOW", "COND_PIECES", "COND_RATIO", "INFLATE", "NO_GRAD", "RIDGE_GENERATORS", "RIDGE_HOW", "SPLIT_HOW",
    "ARRAYS", "BOXES", "CASES", "FLOATS", "FORWARD_OPS", "SUBDIVIDED", "SUM_PIECES", "TWO_PI_", "Analysis", "ArrayDomain", "Domain", "FloatDomain", "SinCos", "Bound", "CondStructure", "Grad", "NodeBound", "analyze",
    "analyze_box", "angle_box", "angle_symmetries", "box_fixed", "box_grad", "box_side", "clear_caches",
    "cond_bound", "cond_pieces", "conditioned_eval", "conditioned_structure", "explain", "gram_ratio", "grid_indices",
    "grid_range", "most_used", "multiple_of", "narrow", "natural_nodes", "orbit_representatives", "param_intervals", "part_ranges", "point_box_bound",
    "refine_over_angles", "refine_range", "refine_tree", "select_angles", "spectral", "sum_edges",
    "symmetry_tables", "v_sincos", "v_sincos_quarter",
]
