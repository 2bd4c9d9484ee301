"""What analyses remember across programs, in one place: each cache maps a structure to an answer
that depends on that structure alone, so a hit gives what a miss computes. clear_caches() forgets
them, to time an analysis cold. (Not here: the functools.lru_cache tables grid_indices and
symmetry_tables, constants of their arguments that clear_caches never cleared, and each graph's
_has_trig list, kept on the graph.)"""

from __future__ import annotations

import numpy as np

SUBDIVIDED: dict = {}  # sub-expression key -> (range, derivative): the same fade in every cell is subdivided once
SPECTRAL: dict[tuple, float] = {}  # spectral's answers by matrix (the same Jacobians recur across boxes)
REPRESENTATIVES: dict[tuple, np.ndarray] = {}  # orbit_representatives' answers (a search's leaves often share them)
ORTHOGONAL: dict = {}  # the structure of a matrix of sines and cosines -> Analysis._orthogonality's answer


def clear_caches() -> None:
    """Forget what analyses remember across programs (subdivisions, spectral norms, orbit
    representatives, orthogonality checks), to time one cold."""
    SUBDIVIDED.clear()
    SPECTRAL.clear()
    REPRESENTATIVES.clear()
    ORTHOGONAL.clear()
