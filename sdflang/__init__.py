"""sdflang: a small language for signed distance functions of microstructures.

``load(path)`` checks a .sdf file and lowers it to the IR; ``Program.evaluate`` runs the
numpy reference evaluator on it. ``sdfc`` (see :mod:`sdflang.cli`) is the command line.
"""

from .diagnostics import Diagnostic, SdfError, Source, Span
from .program import Program, load, loads

__version__ = "0.1.0"

__all__ = ["Diagnostic", "Program", "SdfError", "Source", "Span", "load", "loads", "__version__"]
