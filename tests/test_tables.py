"""The lists of sdflang/tables.py are the ones every part uses: the command line's choices, the
modules' own names, the tracer kernel's strategy codes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sdflang import tables
from sdflang.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent


def _choices(argv: list[str], option: str) -> list[str] | None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[argv[0]]
    action = next(a for a in sub._actions if option in a.option_strings)
    return list(action.choices) if action.choices is not None else None


@pytest.mark.parametrize("command, option, table", [
    (["compile"], "--target", tables.TARGETS), (["compile"], "--glsl-version", tables.GLSL_VERSIONS),
    (["compile"], "--glsl-mode", tables.GLSL_MODES),
    (["compile"], "--math", tables.MATH_MODES), (["eval"], "--math", tables.MATH_MODES),
    (["eval"], "--backend", tables.EVAL_BACKENDS), (["eval"], "--function", tables.FUNCTIONS),
    (["fit"], "--method", tables.FIT_METHODS), (["fit"], "--loss", tables.FIT_LOSSES),
    (["mesh"], "--backend", tables.GEOMETRY_BACKENDS), (["voxelize"], "--math", tables.MATH_MODES),
    (["voxelize"], "--kind", tables.VOLUME_KINDS), (["voxelize"], "--dtype", tables.VOLUME_DTYPES),
])
def test_the_command_line_offers_the_tables(command, option, table):
    assert _choices(command, option) == list(table)


def test_every_strategy_parses_and_has_the_kernels_code():
    from sdflang import render

    kernel = (ROOT / "backends/opencl/tracer.cl").read_text()
    doc = " ".join(re.search(r"-D SDF_STRATEGY=n(.*?)\n \*   -D", kernel, re.S).group(1).replace("*", " ").split())
    for name, (code, _) in tables.STRATEGIES.items():
        assert re.search(rf"\b{code} {re.escape(name)}\b", doc), (name, code, doc)
        text = "every-7" if name == "every-N" else name
        parsed, n = render.parse_strategy(text)
        assert parsed == text and render.RenderOptions(strategy=parsed).strategy_code() == code
    assert tables.strategy_names() == ["fixed", "bisection", "adaptive", "every-10", "every-100", "every-500",
                                       "gated-fmod", "gated-level", "local"]


def test_a_bad_strategy_names_every_choice():
    from sdflang import render
    from sdflang.diagnostics import SdfError

    with pytest.raises(SdfError) as exc:
        render.parse_strategy("fast")
    message = exc.value.diagnostics[0].message
    for name in tables.STRATEGIES:
        assert name in message


def test_every_target_has_its_renderer_class():
    from sdflang.backends.emitter import CLikeRenderer, renderers

    classes = renderers()
    assert list(classes) == list(tables.TARGETS)
    for name, cls in classes.items():
        assert issubclass(cls, CLikeRenderer) and cls.target == name
        assert (ROOT / "backends" / f"target_{name}.py").exists()
