"""Property tests of the front end, the evaluator and `sdfc check` on generated and mangled input.

a. A typed generator of random valid programs (params, consts, functions calling each other,
   entries whose bodies are random expression trees of every type, cell reductions): every
   program must load and evaluate, in float32 and float64, without raising. The generator is
   tests/program_gen.py, which other tests import too.
b. Random text, token soup, mutations of the examples and of generated programs, random bytes:
   the front end either succeeds or raises SdfError whose error diagnostics render as
   `FILE:LINE:COL: error: ...` (or `sdfc: error: ...` without a span); nothing else escapes.
c. `sdfc check` / `sdfc eval` in-process on random bytes: exit 0 or 1, never a traceback.

Every test is derandomized (a fixed seed, no example database), so CI is reproducible.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, note
from hypothesis import strategies as st
from program_gen import GenProgram, fuzz_settings, param_overrides, point_arrays, programs, seeded_programs
from sizes import examples

import sdflang
from sdflang.cli import main as sdfc_main
from sdflang.parser import decode_source
from sdflang.program import Program, load_source

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_PATHS = sorted((ROOT / "examples").rglob("*.sdf")) + sorted((ROOT / "stdlib").glob("*.sdf"))
EXAMPLE_TEXTS = [p.read_text(encoding="utf-8") for p in EXAMPLE_PATHS]


# ==================================================================================================
# a. Generated valid programs (the generator, Gen, is in program_gen.py)
# ==================================================================================================
def _check_params(prog: Program, gp: GenProgram) -> None:
    assert [p.name for p in prog.params] == [s.name for s in gp.params]
    for info, spec in zip(prog.params, gp.params):
        assert str(info.type) == spec.type
        assert info.default == pytest.approx(spec.default, rel=1e-15, abs=0)
        if spec.lo is None:
            assert info.lo is None and info.hi is None
        else:
            assert info.lo == pytest.approx(spec.lo) and info.hi == pytest.approx(spec.hi)


@fuzz_settings(300, shrink=False)
@given(gp=programs(), data=st.data())
def test_generated_programs_load_and_evaluate(gp, data):
    note(gp.text)
    try:
        prog = sdflang.loads(gp.text, path="<generated>")
    except sdflang.SdfError as exc:  # the generator makes only valid programs: this is a compiler bug
        pytest.fail(f"a valid generated program was rejected:\n{exc}\n--- program ---\n{gp.text}")
    assert [e.name for e in prog.entries] == gp.entries
    _check_params(prog, gp)
    pts = data.draw(point_arrays(), label="points")
    overrides = param_overrides(data.draw, gp.params)
    note(f"params={overrides}")
    for double, dtype in ((False, np.float32), (True, np.float64)):
        for pts_in in (pts, pts.astype(np.float32)):
            for entry in gp.entries:
                with warnings.catch_warnings():
                    warnings.simplefilter("error")  # the evaluator computes under errstate: no RuntimeWarnings
                    out = prog.evaluate(pts_in, entry=entry, params=overrides, double=double)
                assert isinstance(out, np.ndarray)
                assert out.shape == (len(pts),)
                assert out.dtype == dtype  # any float value is fine: nan, and inf (exp(100) in float32)
    # params given their defaults explicitly change nothing, bit for bit
    defaults = {s.name: list(s.default) for s in gp.params}
    for entry in gp.entries:
        a = prog.evaluate(pts, entry=entry, double=True)
        b = prog.evaluate(pts, entry=entry, params=defaults, double=True)
        np.testing.assert_array_equal(a, b)


def test_the_generator_makes_valid_programs_of_every_kind():
    """A fixed sample of generated programs: all load, and the features we aim at do occur.

    The features are looked for in a seeded sample (seeded_programs), which is the same in every run; a sample
    drawn by hypothesis is loaded too, but what it holds depends on what else pytest imported (see seeded_programs)."""
    drawn = []

    @fuzz_settings(200, shrink=False)
    @given(gp=programs())
    def collect(gp):
        drawn.append(gp.text)

    collect()
    assert len(drawn) >= 0.75 * examples(200)
    texts = [gp.text for gp in seeded_programs(200, seed=1)]
    failures = []
    for text in drawn + texts:
        try:
            sdflang.loads(text, path="<generated>")
        except sdflang.SdfError as exc:
            failures.append((text, str(exc)))
    assert not failures, f"{len(failures)} generated programs rejected; first:\n{failures[0][1]}\n{failures[0][0]}"
    joined = "\n".join(texts)
    for feature in ("param ", ": mat3 = mat3(", ": vec3 = vec3(", "const ", "fn ", " in cells2(", " in cells3(",
                    " where ", " else ", "let ", " ? ", ".rand3(", ".hash", "hash3(", "rnd(", "rotate_", " << ",
                    "transpose(", "cross(", "u ", "import "):
        assert feature in joined, f"the generator never produced {feature!r}"


# Each operator form the generator emits, alone, with the value the language defines (at p = (0.5, -1, 0)).
FORMS = [
    ("float(6 << 2)", 24.0), ("float(-16 >> 2)", -4.0), ("float(0xFFFFFFF0u >> 28)", 15.0), ("float(1 << 33)", 2.0),
    ("float(1u << 31)", 2.0**31), ("float(7 & 3 | 8 ^ 1)", 11.0), ("float(~0)", -1.0), ("float(-7 / 2)", -3.0),
    ("float(-7 % 3)", -1.0), ("float(7u % 4)", 3.0), ("1 < 2 == 3 > 2 ? 1.0 : 0.0", 1.0), ("p.x - -p.y", -0.5),
    ("(p.x > 0.0 && !(p.y > 0.0) || false) ? 1 : 2u", 1.0), ("vec2(p.x, 2).yx.y", 0.5), ("(mat3(2.0) * p).x", 1.0),
    ("(p * rotate_z(0.0)).x", 0.5), ("(mat3(1,2,3, 4,5,6, 7,8,9) * vec3(1, 0, 0)).y", 4.0), ("{ let a: float = 1; a / 2 }", 0.5),
    ("sum c in cells2(p) { 1 }", 8.0), ("min c in cells3(p) where c.ix > 100 { 1.0 } else 0.5", 0.5),
]


@pytest.mark.parametrize("expr, want", FORMS, ids=[f[0] for f in FORMS])
def test_each_operator_form_compiles_alone(expr, want):
    prog = sdflang.loads(f"sdf s(p) = {expr};")
    assert prog.evaluate(np.array([[0.5, -1.0, 0.0]]), double=True)[0] == want


# ==================================================================================================
# b. Random and mutated text and bytes: SdfError with well-formed diagnostics, or success
# ==================================================================================================
TOKEN_RE = re.compile(r'\s+|//[^\n]*|/\*.*?\*/|"[^"\n]*"|[0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?[uU]?|\w+|'
                      r"&&|\|\||==|!=|<=|>=|<<|>>|->|.", re.S)
VOCAB = (
    "import param const fn sdf let in where else true false min max sum cells2 cells3 cells4 c p x y "
    "float int uint bool vec2 vec3 mat3 cell sin length normalize mat3 rotate_y smin hash3 rnd rand rand3 ix hash "
    "PI TAU shapes tpms sd_sphere gyroid"
).split() + [
    "(", ")", "{", "}", "[", "]", ",", ";", ":", ".", "=", "?", "->", "+", "-", "*", "/", "%", "!", "~", "&", "|",
    "^", "<", ">", "<=", ">=", "==", "!=", "&&", "||", "<<", ">>", "0", "1", "1.0", ".5", "1e-3", "1u", "0x1F",
    "0xFFFFFFFFu", "4294967296u", "2147483648", "99999999999999999999", "1e999", "0x", "1e", '"', '"shapes"',
    '"nope.sdf"', '""', '"."', "/*", "*/", "//", "\n", "\t", "\r", "é", "\ufeff", "\u2028", "\x00", "$", "@", "#",
    "`", "\\", "'",
]
WEIRD_CHARS = "(){}[];:,.=?!~+-*/%<>&|^\"'\n\t\r\x00\x0b é\u2028\ufeff#$@\\0123456789eExXuU_aZ"


def _tokens(text: str) -> list[str]:
    return TOKEN_RE.findall(text)


@st.composite
def mutations(draw, base: str) -> str:
    text = base
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["del_char", "ins_char", "swap_char", "del_span", "dup_span", "del_tok", "ins_tok",
                                     "swap_tok", "repl_tok", "dup_tok", "truncate", "name_tok", "name_tok"]))
        if kind.endswith("_tok"):
            toks = _tokens(text) or [""]
            i = draw(st.integers(0, len(toks) - 1))
            if kind == "name_tok":  # a name of the program itself in a new place: self references, wrong kinds
                names = sorted({t for t in toks if re.fullmatch(r"[A-Za-z_]\w*", t)}) or ["p"]
                word = [j for j, t in enumerate(toks) if re.fullmatch(r"[A-Za-z_0-9.]+", t)] or [i]
                toks[draw(st.sampled_from(word))] = draw(st.sampled_from(names))
            elif kind == "del_tok":
                del toks[i]
            elif kind == "ins_tok":
                toks.insert(i, draw(st.sampled_from(VOCAB)) + draw(st.sampled_from(["", " "])))
            elif kind == "swap_tok":
                j = draw(st.integers(0, len(toks) - 1))
                toks[i], toks[j] = toks[j], toks[i]
            elif kind == "repl_tok":
                toks[i] = draw(st.sampled_from(VOCAB))
            else:
                toks.insert(i, toks[i])
            text = "".join(toks)
            continue
        n = len(text)
        i = draw(st.integers(0, max(n - 1, 0)))
        if kind == "del_char":
            text = text[:i] + text[i + 1:]
        elif kind == "ins_char":
            text = text[:i] + draw(st.sampled_from(WEIRD_CHARS)) + text[i:]
        elif kind == "swap_char" and n > 1:
            j = draw(st.integers(0, n - 1))
            chars = list(text)
            chars[i], chars[j] = chars[j], chars[i]
            text = "".join(chars)
        elif kind == "del_span":
            text = text[:i] + text[i + draw(st.integers(1, 40)):]
        elif kind == "dup_span":
            j = min(n, i + draw(st.integers(1, 40)))
            text = text[:j] + text[i:j] + text[j:]
        elif kind == "truncate":
            text = text[:i]
    return text


mutated_examples = st.sampled_from(EXAMPLE_TEXTS).flatmap(mutations)
mutated_generated = programs().map(lambda gp: gp.text).flatmap(mutations)
token_soup = st.lists(st.sampled_from(VOCAB), max_size=40).map(" ".join)
random_text = st.text(max_size=200)
grammar_text = st.text(alphabet=WEIRD_CHARS, max_size=200)
any_text = st.one_of(mutated_examples, mutated_examples, mutated_generated, token_soup, random_text, grammar_text)

HEAD_RE = re.compile(r"^(?P<file>.+):(?P<line>\d+):(?P<col>\d+): error: \S")
# Internals that must never leak into a message: lark terminal and rule names, Python and numpy reprs.
LEAKS = re.compile(r"__ANON|\$END|Token\(|Tree\(|<class |np\.(float|int)\d+\(|Traceback|\bNone\b|\bRULE\b|[A-Z]+_OP\b")


def check_error(exc: sdflang.SdfError) -> None:
    """Every diagnostic of a front-end error is well formed: a located or an unlocated error line."""
    assert isinstance(exc.diagnostics, list) and exc.diagnostics
    assert any(d.severity == "error" for d in exc.diagnostics), exc.diagnostics
    str(exc)
    for d in exc.diagnostics:
        json.dumps(d.to_json())
        assert d.message and "\n" not in d.message, repr(d.message)
        assert not LEAKS.search(re.sub(r"'[^']*'", "''", d.message)), d.message  # quoted user text may say anything
        if d.severity != "error":
            continue
        rendered = d.render()
        head = rendered.split("\n")[0]
        if d.span is None:
            assert head == f"sdfc: error: {d.message}", rendered
            continue
        line, col = d.span.source.line_col(d.span.start)
        assert head == f"{d.span.source.path}:{line}:{col}: error: {d.message}", rendered
        m = HEAD_RE.match(head)
        assert m is not None, head
        n_lines = d.span.source.text.count("\n") + 1
        assert 1 <= line <= n_lines and col >= 1, (line, col, n_lines)
        assert 0 <= d.span.start <= d.span.end <= len(d.span.source.text) + 1, (d.span.start, d.span.end)
        lines = rendered.split("\n")
        assert len(lines) >= 3 and set(lines[2].strip()) == {"^"}, rendered


def front_end(load) -> Program | None:
    try:
        prog = load()
    except sdflang.SdfError as exc:
        check_error(exc)
        return None
    assert isinstance(prog, Program) and prog.entries
    pts = np.array([[0.1, -0.2, 0.3], [1.5, 2.5, -3.5]])
    for e in prog.entries:
        for double in (False, True):
            out = prog.evaluate(pts, entry=e.name, double=double)
            assert out.shape == (2,) and out.dtype == (np.float64 if double else np.float32)
    return prog


@fuzz_settings(800)
@given(text=any_text)
@example(text="")
@example(text="sdf s(p) = length(p) - 1.0;")
@example(text="sdf s(p) = 1 / 0;")
@example(text='import "";\nsdf s(p) = 1.0;')
@example(text="import nope.sdf;\nsdf s(p) = 1.0;")
@example(text="sdf s(p) = 1.0 /* never closed")
@example(text='import "unterminated\nsdf s(p) = 1.0;')
@example(text="sdf s(p) = 99999999999999999999;")
@example(text="sdf s(p) = 1e999;")
@example(text="\ufeffsdf s(p) = 1.0;")
@example(text="sdf s(p) = 1.0;\x00")
@example(text="sdf s(p) = \u00e9;")
def test_front_end_on_random_text(text):
    note(repr(text))
    front_end(lambda: sdflang.loads(text, path="<fuzz>"))


@pytest.mark.parametrize("ch", ["\\", "'", "@", "$", "#", "`", "\u00e9", "\x07", "\u2028", "\ufeff", "\x7f"],
                         ids=lambda c: f"U+{ord(c):04X}")
def test_unexpected_character_is_named_as_typed(ch):
    """`unexpected character 'X'` names the character at the caret as it is (U+XXXX when unprintable)."""
    with pytest.raises(sdflang.SdfError) as info:
        sdflang.loads(f"sdf s(p) = {ch} 1.0;", path="<chars>")
    check_error(info.value)
    (d,) = info.value.diagnostics
    assert (d.span.start, d.span.end) == (11, 12)
    shown = ch if ch.isprintable() else f"U+{ord(ch):04X}"
    assert d.message == f"unexpected character '{shown}'", d.message


def _inject(data: bytes, junk: bytes, at: int) -> bytes:
    at = at % (len(data) + 1)
    return data[:at] + junk + data[at:]


example_bytes = st.sampled_from([t.encode("utf-8") for t in EXAMPLE_TEXTS])
junk_bytes = st.sampled_from([b"\x00", b"\xff", b"\xfe", b"\xc3", b"\xc3(", b"\xed\xa0\x80", b"\xf4\x90\x80\x80",
                              b"\xef\xbb\xbf", b"\x80", b"\xe2\x82", b"\r\n", b"\x1b[31m"])
any_bytes = st.one_of(
    st.binary(max_size=300),
    st.builds(_inject, example_bytes, junk_bytes, st.integers(0, 10**6)),
    st.builds(_inject, example_bytes, st.binary(min_size=1, max_size=8), st.integers(0, 10**6)),
    any_text.map(lambda t: t.encode("utf-8")),
)


@fuzz_settings(500)
@given(data=any_bytes)
@example(data=b"")
@example(data=b"\x00")
@example(data=b"\xef\xbb\xbf")
@example(data=b"\xef\xbb\xbfsdf s(p) = 1.0;")
@example(data=b"sdf s(p) = 1.0;\xff")
@example(data=b"sdf s(p) = \xc3;")
@example(data=b"\xff\xfes\x00d\x00f\x00")  # UTF-16
def test_front_end_on_random_bytes(data):
    note(repr(data))

    def load():
        return load_source(decode_source("<bytes>", data))

    front_end(load)


@fuzz_settings(25)
@given(n=st.integers(1, 1500), op=st.sampled_from(["+", "-", "*", "min", "neg", "not", "paren", "ternary"]))
@example(n=1000, op="+")
@example(n=1000, op="neg")
@example(n=1000, op="min")
def test_long_and_deep_expressions_compile(n, op):
    """Machine-written programs have long operator chains; they compile like short ones."""
    if op in "+-*":
        body, want = f" {op} ".join(["p.x"] * n), {"+": n * 0.5, "-": 0.5 - (n - 1) * 0.5, "*": 0.5**n}[op]
    elif op == "min":
        body, want = "p.x", 0.5
        for k in range(n):
            body = f"min({body}, {k + 1}.0)"
    elif op == "neg":
        body, want = "-" * n + "p.x", 0.5 * (-1) ** n
    elif op == "not":
        body, want = "(" + "!" * n + "(p.x > 0.0)) ? 1.0 : 2.0", 1.0 if n % 2 == 0 else 2.0
    elif op == "paren":
        body, want = "(" * n + "p.x" + ")" * n, 0.5
    else:
        body, want = "p.x", 0.5
        for k in range(n):
            body = f"(p.y > {k}.0 ? 0.0 : {body})"
    text = f"sdf s(p) = {body};"
    try:
        prog = sdflang.loads(text)
    except RecursionError:
        pytest.fail(f"RecursionError on a {n}-long '{op}' expression (expected it to compile)")
    out = prog.evaluate(np.array([[0.5, -1.0, 0.0]]), double=True)
    assert out[0] == pytest.approx(want, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("depth", [20_000])
@pytest.mark.parametrize("shape", ["neg", "paren", "block", "chain"])
def test_absurdly_deep_expressions_fail_cleanly(depth, shape):
    """Beyond any sensible size, the front end may refuse, but with a diagnostic, not a crash."""
    body = {"neg": "-" * depth + "1.0", "paren": "(" * depth + "1.0" + ")" * depth,
            "block": "{" * depth + "1.0" + "}" * depth, "chain": " + ".join(["1.0"] * depth)}[shape]
    text = f"sdf s(p) = {body};"
    try:
        front_end(lambda: sdflang.loads(text, path="<deep>"))
    except RecursionError:
        pytest.fail(f"RecursionError on a {depth}-deep '{shape}' expression (expected a program or an SdfError)")


# Bugs the fuzzers found, kept as plain tests so that each has a precise, named failure.
PARAM_SELF_REFERENCES = {
    "range_refers_to_itself": "param a: float = 1.0 in [a, 2.0];\nsdf s(p) = p.x * a;\n",
    "default_refers_to_itself": "param a: float = a;\nsdf s(p) = p.x * a;\n",
    "range_refers_to_a_later_param": "param a: float = 1.0 in [0.0, b];\nparam b: float = 1.0;\nsdf s(p) = p.x * a * b;\n",
    "default_refers_to_a_later_param": "param a: float = b;\nparam b: float = 1.0;\nsdf s(p) = p.x * a;\n",
    "default_refers_to_an_earlier_param": "param b: float = 1.0;\nparam a: float = b;\nsdf s(p) = p.x * a * b;\n",
}


@pytest.mark.parametrize("text", PARAM_SELF_REFERENCES.values(), ids=PARAM_SELF_REFERENCES.keys())
def test_param_defaults_and_ranges_that_use_params_are_errors(text, tmp_path, capsys):
    """Defaults and ranges are constant expressions; naming a param there is a located error, not a KeyError."""
    with pytest.raises(sdflang.SdfError) as info:
        sdflang.loads(text, path="<params>")
    check_error(info.value)
    assert any("constant expression" in d.message for d in info.value.diagnostics), info.value
    src = tmp_path / "params.sdf"
    src.write_text(text)
    capsys.readouterr()
    rc = sdfc_main(["check", str(src)])
    out, err = capsys.readouterr()
    assert rc == 1 and err.startswith(f"{src}:") and ": error: " in err and "Traceback" not in err


@pytest.mark.parametrize("text", [
    "sdf s(p) = sum c in cells2(p) { float(c.ix.rand(0)) };",
    "sdf s(p) = float((1).x);",
])
def test_messages_say_an_int(text):
    with pytest.raises(sdflang.SdfError) as info:
        sdflang.loads(text)
    (d,) = info.value.diagnostics
    assert d.message.startswith("an int has no"), d.message


# ==================================================================================================
# c. `sdfc check` and `sdfc eval` in-process on random files
# ==================================================================================================
cli_bytes = st.one_of(any_bytes, example_bytes, programs().map(lambda gp: gp.text.encode("utf-8")))


@fuzz_settings(250)
@given(data=cli_bytes)
@example(data=b"")
@example(data=b"\x00\x01\x02")
def test_sdfc_check_on_random_files(data, tmp_path, capsys):
    note(repr(data))
    src = tmp_path / "input.sdf"
    src.write_bytes(data)
    capsys.readouterr()
    rc = sdfc_main(["check", str(src)])
    out, err = capsys.readouterr()
    assert rc in (0, 1)
    assert "Traceback" not in out + err
    if rc == 0:
        assert out.startswith(f"{src}: ok: ")
    else:
        assert err, "exit 1 without a diagnostic"
        first = err.split("\n")[0]
        assert first.startswith(f"{src}:") and ": error: " in first or first.startswith("sdfc: error: "), err

    rc_json = sdfc_main(["check", str(src), "--json"])
    out, err = capsys.readouterr()
    assert rc_json == rc
    assert "Traceback" not in out + err
    report = json.loads(out)
    assert set(report) == {"file", "entries", "diagnostics"}
    assert any(d["severity"] == "error" for d in report["diagnostics"]) == (rc == 1)


@fuzz_settings(100)
@given(data=cli_bytes)
def test_sdfc_eval_on_random_files(data, tmp_path, capsys):
    note(repr(data))
    src = tmp_path / "input.sdf"
    src.write_bytes(data)
    pts = tmp_path / "pts.npy"
    np.save(pts, np.array([[0.0, 0.1, 0.2], [1.0, -2.0, 3.0]], dtype=np.float32))
    out_path = tmp_path / "out.npy"
    if out_path.exists():
        out_path.unlink()
    capsys.readouterr()
    rc = sdfc_main(["eval", str(src), "--points", str(pts), "-o", str(out_path)])
    out, err = capsys.readouterr()
    assert rc in (0, 1)
    assert "Traceback" not in out + err
    assert out_path.exists() == (rc == 0)
    if rc == 0:
        values = np.load(out_path)
        assert values.shape == (2,) and values.dtype == np.float32
    else:
        assert "error: " in err
