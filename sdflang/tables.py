"""The lists every part of sdflang reads: targets, evaluators, math modes, tracer strategies, fit
methods and file formats, each written once here. The command line's choices, help and errors,
the modules that implement them, the benches and the tests all read these tables, so that adding
an entry is one line (and the test of its module says what it is missing). No imports: the
command line reads it before it loads anything else.
"""

from __future__ import annotations

# --- the generated code (backends/) ---------------------------------------------------------------
TARGETS = ("c", "opencl", "glsl", "cuda", "wgsl")  # sdfc compile --target
FLOAT_ONLY_TARGETS = ("glsl", "wgsl")  # no --double
GLSL_VERSIONS = ("450", "300es")  # sdfc compile --glsl-version
GLSL_MODES = ("standalone", "include", "shadertoy", "vulkan")  # sdfc compile --glsl-mode (spec/abi.md, "GLSL hosts")
MATH_MODES = ("precise", "fast", "native")  # --math (spec/abi.md, "Math modes")
DEFAULT_MATH = "fast"
EVAL_BACKENDS = ("numpy", "c", "opencl", "glsl", "wgsl")  # sdfc eval --backend: the reference, then generated code
FUNCTIONS = ("eval", "normalized", "lipschitz", "param-grad")  # sdfc eval --function

# --- the tracer (sdflang/render.py, backends/opencl/tracer.cl) ------------------------------------
# name -> (the kernel's code, what it does); "every-N" takes its N from the name (every-10, ...)
STRATEGIES = {
    "fixed": (0, "steps of f / L with the static bound"),
    "bisection": (1, "over-relaxed steps with an overlap check"),
    "adaptive": (2, "gradient-scaled steps, the gradient checked at every step"),
    "every-N": (3, "gradient-scaled steps, the gradient checked every N steps"),
    "gated-fmod": (4, "gradient-scaled steps, checked where the seed's eq. 12 gate opens"),
    "gated-level": (5, "gradient-scaled steps, checked where the seed's eq. 13 gate opens"),
    "reference": (6, "quarter steps, for comparisons"),
    "local": (7, "steps of f / Lmax with Lmax from the box bound over bricks of the box; skips sign-definite bricks"),
}
EVERY_EXAMPLES = (10, 100, 500)  # the N of every-N that the benches and tests run


def strategy_names(every=EVERY_EXAMPLES, reference: bool = False) -> list[str]:
    """The strategies in table order, every-N expanded to each N in ``every``."""
    out = []
    for name in STRATEGIES:
        if name == "every-N":
            out += [f"every-{n}" for n in every]
        elif name != "reference" or reference:
            out.append(name)
    return out


def strategy_choices() -> str:
    """The --strategy choices as the command line names them."""
    return ", ".join("every-N (e.g. every-10)" if n == "every-N" else n for n in STRATEGIES)


# --- fitting (sdflang/fit.py) ---------------------------------------------------------------------
FIT_METHODS = ("cmaes", "powell", "basinhopping", "shgo", "lbfgs", "spectral")
FIT_LOSSES = ("fourier", "l2")

# --- geometry (sdflang/geometry/) -----------------------------------------------------------------
GEOMETRY_BACKENDS = ("auto", "c", "opencl", "numpy")  # --backend of mesh, voxelize, slice, measure
MESH_FORMATS = {".stl": "stl", ".obj": "obj", ".ply": "ply", ".glb": "glb", ".3mf": "3mf"}
VOLUME_FORMATS = {".npy": "npy", ".zarr": "zarr", ".vti": "vti", ".tif": "tif", ".tiff": "tif"}
VOLUME_KINDS = ("sdf", "occupancy")
VOLUME_DTYPES = ("float32", "float16", "uint8")
