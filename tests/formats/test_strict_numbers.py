"""Numbers in other tools' files (issue 24): every reader takes only C's syntax, the one
APPL and pomdp-solve read numbers in, and refuses at the file and line what Python's
float() and int() would read with another meaning (`1_0`, `١`, a Unicode space, inf, nan).
numtext is checked against the C library's own strtod; each reader with hostile numbers
put in place of any of its numbers, and with other spellings of the same number."""
import ctypes
import ctypes.util
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from momdp_gen.cli.gen import main as gen
from momdp_gen.errors import ParseError
from momdp_gen.formats import numtext, read_model
from momdp_gen.formats.cassandra import write as cassandra_write
from momdp_gen.formats.policy import appl as appl_policy, imported, polgraph

from tests.helpers import APPL_MODELS, APPL_OUT, SHARED

CORPUS = SHARED / "corpus"

# --- numtext against C's strtod ------------------------------------------------------
_libc = ctypes.CDLL(ctypes.util.find_library("c"))
_libc.strtod.restype = ctypes.c_double
_libc.strtod.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_char_p)]


def strtod_whole(s: str):
    """C's reading of s when strtod takes all of it as a decimal number, else None (its
    hex, inf and nan forms, and the spaces it skips before a number, are left out)."""
    raw = s.encode("utf-8")
    if not raw or raw[:1].isspace() or re.search(rb"[xXiInN]", raw):
        return None
    buf = ctypes.create_string_buffer(raw)
    end = ctypes.c_char_p()
    v = _libc.strtod(buf, ctypes.byref(end))
    used = ctypes.cast(end, ctypes.c_void_p).value - ctypes.addressof(buf)
    return v if used == len(raw) else None


NUMBERISH = st.lists(st.sampled_from(list("0123456789+-.eE_ \t\x1c") + ["١", "٣", "１", "\u00a0", "\u2003", "inf",
                                                                        "nan", "x", "p", "999"]),
                     max_size=9).map("".join)


@settings(max_examples=1000, deadline=None)
@given(NUMBERISH)
def test_numtext_reads_exactly_what_c_reads(s):
    c = strtod_whole(s)
    assert numtext.is_number(s) == (c is not None), (s, c)
    if c is not None:
        assert numtext.c_float(s) == c
    else:
        with pytest.raises(ValueError):
            numtext.c_float(s)
    if c is not None and np.isfinite(c):  # the readers' one-token parser: the same, finite
        assert numtext.number(s, "f", 1) == c
    else:
        with pytest.raises(ParseError, match=r"^f:1: .*(is not a number|is not a finite number)"):
            numtext.number(s, "f", 1)


@settings(max_examples=500, deadline=None)
@given(NUMBERISH)
def test_integers_are_ascii_digits(s):
    assert numtext.is_integer(s) == bool(re.fullmatch(r"[0-9]+", s, re.ASCII))
    assert numtext.plain(s) == all(ch in "0123456789+-.eE \t\n\r\f\v" for ch in s)


def test_python_reads_more_than_c():
    """The cases of the issue: float() and int() take them, C and numtext do not."""
    for tok, python in (("1_0", 10), ("-١", -1), ("٣", 3), ("0.9_5", 0.95), ("1_9.37", 19.37), ("１", 1)):
        assert float(tok) == python and strtod_whole(tok) != python
        assert not numtext.is_number(tok)
        with pytest.raises(ParseError, match=r"^f:7: .* is not a number as APPL and pomdp-solve read one"):
            numtext.number(tok, "f", 7)
    for tok in ("inf", "-Infinity", "nan", "1e400"):
        with pytest.raises(ParseError, match=r"^f:7: .* is not a finite number$"):
            numtext.number(tok, "f", 7)
    assert not numtext.is_integer("²") and "²".isdigit()  # int('²') raises: it was a crash


def test_floats_names_the_line_of_the_bad_number():
    text = "0.5 0.25\n0.25 1\n0.3 0.8_5\n"
    assert numtext.floats("0.5 0.25\n.25 1e0", "f", 4).tolist() == [0.5, 0.25, 0.25, 1.0]
    with pytest.raises(ParseError, match=r"^f:6: '0.8_5' is not a number"):
        numtext.floats(text, "f", 4)
    with pytest.raises(ParseError, match=r"^f:5: '0.25\\xa01' is not a number$"):
        numtext.floats(text.replace("0.25 1", "0.25\u00a01"), "f", 4)
    with pytest.raises(ParseError, match=r"^f:5: '1e5e3' is not a number$"):
        numtext.floats(text.replace(" 1\n", " 1e5e3\n"), "f", 4)
    with pytest.raises(ParseError, match=r"^f:6: 'nan' is not a finite number$"):
        numtext.floats(text.replace("0.8_5", "nan"), "f", 4)
    with pytest.raises(ParseError, match=r"^f:4: '1e999' is not a finite number$"):
        numtext.floats("1e999 1", "f", 4)


# --- every reader, with any of its numbers replaced ------------------------------------------
def _digit_to(t, base):
    return re.sub(r"[0-9]", lambda m: chr(base + int(m.group())), t, count=1)


HOSTILE = {  # what Python's float() or int() reads, C does not (or reads otherwise)
    "underscore": lambda t: re.sub(r"([0-9])([0-9])", r"\1_\2", t, count=1) if re.search(r"[0-9]{2}", t) else t + "_0",
    "arabic digit": lambda t: _digit_to(t, 0x660),
    "fullwidth digit": lambda t: _digit_to(t, 0xFF10),
    "devanagari digit": lambda t: _digit_to(t, 0x966),
    "no-break space after": lambda t: t + "\u00a0",
    "em space before": lambda t: "\u2003" + t,
    "inf": lambda t: "inf",
    "-Infinity": lambda t: "-Infinity",
    "nan": lambda t: "nan",
    "overflow": lambda t: "1e999",
    "two exponents": lambda t: t + "e1e2",
}
SAME = {  # other spellings of the same number in C's syntax: read as the original
    "plus": lambda t: t if t[0] in "+-" else "+" + t,
    "exponent": lambda t: t + "e0",
    "leading zero": lambda t: ("-0" + t[1:]) if t[0] == "-" else "0" + t,
}
NUM = r"(?<![\w.+-])[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?(?![\w.])"


def _read_model(p):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cassandra_write.to_text(read_model(p))  # the model, as text to compare


def _arrays(*xs):
    return repr([np.asarray(x).tolist() for x in xs])


def _one_line_pomdp():
    """Tiger with every T, O, R cell on its own line: the reader's bulk path (runs)."""
    lines = ["discount: 0.95", "values: reward", "states: 2", "actions: 3", "observations: 2", "start: 0.5 0.5"]
    for a in range(3):
        for s in range(2):
            for s2 in range(2):
                lines.append(f"T: {a} : {s} : {s2} {(1.0 if s == s2 else 0.0) if a == 0 else 0.5}")
                lines.append(f"O: {a} : {s2} : {s} {(0.85 if s == s2 else 0.15) if a == 0 else 0.5}")
                lines.append(f"R: {a} : {s} : {s2} : * {-1 if a == 0 else (-100 if a - 1 == s else 10)}")
    return "\n".join(lines) + "\n"


def _sites(text, pattern, group=0):
    """The (start, end) spans of the numbers within the matches of `pattern`."""
    out = []
    for m in re.finditer(pattern, text):
        a, b = m.span(group)
        out += [(a + n.start(), a + n.end()) for n in re.finditer(NUM, text[a:b])]
    return out


def _cases():
    """name -> (file name, text, reader giving something comparable, the spans of its
    numbers, the spans of those that are values, not indices or counts)."""
    tiger_pomdp = (APPL_MODELS / "Tiger.pomdp").read_text()
    tiger_pomdpx = (APPL_MODELS / "Tiger.pomdpx").read_text()
    policy = (APPL_OUT / "tiger.policy").read_text()
    dot = (APPL_OUT / "tiger.dot").read_text()
    alpha = (CORPUS / "outputs/pomdp-solve/tiger.95.alpha").read_text()
    pg = (CORPUS / "outputs/pomdp-solve/tiger.95.pg").read_text()
    zmdp = (CORPUS / "outputs/zmdp/tiger.95.zmdp.policy").read_text()
    one = _one_line_pomdp()
    pomdp = _sites(tiger_pomdp, r"(?m)^[^#\n]*$")
    pomdpx = _sites(tiger_pomdpx, r"<(Discount|ProbTable|ValueTable)>([^<]*)<", 2)
    vectors = _sites(policy, r"<Vector[^>]*>([^<]*)<", 1)
    labels = _sites(dot, r"\) ([^\\]*)\\l", 1)
    return {
        "pomdp": ("t.pomdp", tiger_pomdp, _read_model, pomdp, pomdp),
        "pomdp one-line": ("t.pomdp", one, _read_model, _sites(one, r"(?m)^.*$"),
                           _sites(one, r"(?m)^(?:start:|[TOR]: .* )(.*)$", 1)),
        "pomdpx": ("t.pomdpx", tiger_pomdpx, _read_model, pomdpx, pomdpx),
        "appl policy": ("t.policy", policy, lambda p: _arrays(*(lambda q: (q.vectors, q.actions, q.obs_values))(
            appl_policy.read(p))), vectors, vectors),
        "appl policy attributes": ("t.policy", policy, lambda p: _arrays(appl_policy.read(p).vectors),
                                   _sites(policy, r'(?:action|obsValue|vectorLength|numObsValue|numVectors)="([^"]*)"',
                                          1), []),
        "alpha": ("t.alpha", alpha, lambda p: _arrays(*imported.read_alpha(p, 2, 3)), _sites(alpha, r"(?s).+"),
                  _sites(alpha, r"(?m)^.* .*$")),
        "pg": ("t.pg", pg, lambda p: _arrays((c := imported.read_pg(p, 2, 3)).actions, c.succ),
               _sites(pg, r"(?s).+"), []),
        "zmdp": ("t.policy", zmdp, lambda p: _arrays(*imported.read_zmdp(p, 2, 3)),
                 _sites(zmdp, r"(?m)^[^#\n]*$"), _sites(zmdp, r"(?m)^ *[0-9]+, ([^,\n]+)", 1)),
        "polgraph": ("t.dot", dot, lambda p: polgraph.polgraph_to_json(polgraph.import_polgraph_dot(p)),
                     labels, labels),
    }


@pytest.fixture(scope="module")
def cases():
    out = _cases()
    for name, (_, _, _, spans, values) in out.items():
        assert len(spans) >= 2 and set(values) <= set(spans), name  # every case has numbers to replace
    return out


def _read(case, text):
    fname, _, reader, _, _ = case
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / fname
        p.write_text(text, encoding="utf-8")
        return p, reader(p)


@pytest.mark.shared
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_hostile_number_in_any_reader_is_refused_at_its_line(cases, data):
    name = data.draw(st.sampled_from(sorted(cases)), label="reader")
    case = cases[name]
    text, spans = case[1], case[3]
    a, b = data.draw(st.sampled_from(spans), label="number")
    how = data.draw(st.sampled_from(sorted(HOSTILE)), label="hostile")
    bad = HOSTILE[how](text[a:b])
    assume(not (name in ("pomdp", "pomdp one-line") and re.fullmatch(r"[A-Za-z][\w-]*", bad)))  # `states: inf` names a state
    with pytest.raises(ParseError) as err:
        _read(case, text[:a] + bad + text[b:])
    msg, line = str(err.value), text.count("\n", 0, a) + 1
    assert "\n" not in msg and re.search(rf"/{re.escape(case[0])}:{line}: ", msg), (name, bad, msg)


@pytest.mark.shared
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_the_same_number_spelled_otherwise_reads_the_same(cases, data):
    name = data.draw(st.sampled_from(sorted(n for n, c in cases.items() if c[4])), label="reader")
    case = cases[name]
    text, spans = case[1], case[4]
    a, b = data.draw(st.sampled_from(spans), label="number")
    how = data.draw(st.sampled_from(sorted(SAME)), label="spelling")
    other = text[:a] + SAME[how](text[a:b]) + text[b:]
    assume(other != text)  # `plus` of a signed number
    assert _read(case, other)[1] == _read(case, text)[1]


# --- one test per reader: the reproductions of the issue --------------------------------------


def _refused(call, f, line, *words):
    with pytest.raises(ParseError) as err:
        call(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}:{line}: ") and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


@pytest.mark.shared
def test_cassandra_reader(tmp_path):
    text = (APPL_MODELS / "Tiger.pomdp").read_text()
    ln = text[:text.index("R:listen")].count("\n") + 1
    for bad, what in (("-1_0", "'-1_0' is not a number as APPL"), ("-١", "'-١' is not a number as APPL"),
                      ("-1\u00a0", "'-1\\xa0' is not a number"), ("-inf", "'-inf' is not a finite number")):
        f = tmp_path / "t.pomdp"
        f.write_text(text.replace("R:listen : * : * : * -1", "R:listen : * : * : * " + bad), encoding="utf-8")
        _refused(read_model, f, ln, what)
    f.write_text(text.replace("discount: 0.95", "discount: 0.9_5"))
    _refused(read_model, f, text[:text.index("discount")].count("\n") + 1, "discount: '0.9_5' is not a number")
    # counts and indices: ASCII digits (str.isdigit took `²`, then int() crashed; `٣` was 3)
    states, t = (text[:text.index(w)].count("\n") + 1 for w in ("states:", "T:listen"))
    f.write_text(text.replace("states: tiger-left tiger-right", "states: ²"), encoding="utf-8")
    _refused(read_model, f, states, "'²' is not a valid name")
    f.write_text(text.replace("T:listen\n", "T:٠\n"), encoding="utf-8")
    _refused(read_model, f, t, "'٠' is not a known action")
    f.write_text(text.replace("states: tiger-left tiger-right", "states: " + "9" * 5000))
    _refused(read_model, f, states, "count 99999999999999999999... is out of range (5000 digits)")


@pytest.mark.shared
def test_pomdpx_reader(tmp_path):
    text = (APPL_MODELS / "Tiger.pomdpx").read_text()
    f = tmp_path / "t.pomdpx"
    f.write_text(text.replace("<Discount>0.95<", "<Discount>0.9_5<"))
    _refused(read_model, f, text[:text.index("<Discount>")].count("\n") + 1, "'0.9_5' is not a number as APPL")
    k = text.index("0.85", text.index("<ObsFunction>"))
    f.write_text(text[:k] + "0.8_5" + text[k + 4:])
    _refused(read_model, f, text[:k].count("\n") + 1, "'0.8_5' is not a number as APPL")
    f.write_text(text[:k] + "0.8&#160;5" + text[k + 4:])  # a no-break space, in the file's ISO-8859-1
    _refused(read_model, f, text[:k].count("\n") + 1, "'0.8\\xa05' is not a number")
    f.write_text(text.replace("<ValueEnum>tiger-left tiger-right</ValueEnum>", "<NumValues>&#x662;</NumValues>"))
    _refused(read_model, f, text[:text.index("tiger-left tiger-right")].count("\n") + 1,
             "NumValues '٢' is not a non-negative integer")


@pytest.mark.shared
@pytest.mark.parametrize("parser", ["numpy", "pandas"])  # (pandas for the largest policies only)
def test_appl_policy_reader(tmp_path, monkeypatch, parser):
    if parser == "pandas":
        numpy_read = appl_policy.read(APPL_OUT / "rocksample_7_8.eval10000.policy")
        monkeypatch.setattr(appl_policy, "PANDAS_FROM", 0)
        pandas_read = appl_policy.read(APPL_OUT / "rocksample_7_8.eval10000.policy")
        assert np.array_equal(numpy_read.vectors, pandas_read.vectors) and numpy_read.vectors.shape == (3124, 256)
    text = (APPL_OUT / "tiger.policy").read_text()
    ln = text[:text.index("19.3711")].count("\n") + 1
    for bad, what in (("1_9.3711", "'1_9.3711' is not a number as APPL"), ('"19.3711"', "is not a number"),
                      ("19.3711\u2003", "is not a number")):
        f = tmp_path / "t.policy"
        f.write_text(text.replace("19.3711 19.3711", f"{bad} 19.3711"), encoding="utf-8")
        _refused(appl_policy.read, f, ln, what)  # pandas read `"19.3711"` as a number
    f.write_text(text.replace('numVectors="5"', 'numVectors="&#x665;"'))  # ٥, in the file's ISO-8859-1
    _refused(appl_policy.read, f, 3, "numVectors '٥' is not a non-negative integer")
    f.write_text(text.replace('<Vector action="0" obsValue="0">19.3711 19.3711 </Vector>',
                              '<SparseVector action="0" obsValue="0"><Entry>0 19.3711</Entry>\n'
                              '<Entry>1 19.3711</Entry><Entry>0 1</Entry></SparseVector>'))
    _refused(appl_policy.read, f, ln + 1, "index 0 is given twice in this SparseVector (first at line 8)")
    f.write_text(text.replace('<Vector action="0" obsValue="0">19.3711 19.3711 </Vector>',
                              '<SparseVector action="0" obsValue="0"><Entry>-1 19.3711</Entry></SparseVector>'))
    _refused(appl_policy.read, f, ln, "an Entry must be 'index value'")  # v[-1] was the last entry


@pytest.mark.shared
def test_pomdp_solve_readers(tmp_path):
    alpha = (CORPUS / "outputs/pomdp-solve/tiger.95.alpha").read_text()
    f = tmp_path / "t.alpha"
    f.write_text(alpha.replace("1\n", "1_0\n", 1))
    _refused(lambda p: imported.read_alpha(p, 2, 3), f, 1, "'1_0' is not a number as APPL")
    f.write_text(alpha.replace("1\n", "٣\n", 1), encoding="utf-8")
    _refused(lambda p: imported.read_alpha(p, 2, 3), f, 1, "'٣' is not a number as APPL")
    f.write_text(alpha.replace("-81.5972", "-8_1.5972", 1))
    _refused(lambda p: imported.read_alpha(p, 2, 3), f, 2, "'-8_1.5972000443493357124680188' is not a number")
    pg = (CORPUS / "outputs/pomdp-solve/tiger.95.pg").read_text()
    first = pg.split("\n", 1)[0]
    f = tmp_path / "t.pg"
    f.write_text(pg.replace(first, re.sub(r" [0-9]+ *$", " ٤", first), 1), encoding="utf-8")
    _refused(lambda p: imported.read_pg(p, 2, 3), f, 1, "'٤' is not a number as APPL")


@pytest.mark.shared
def test_zmdp_reader_refuses_a_state_listed_twice(tmp_path):
    """The issue's case: the first `0, 28.4025` made `1, 28.4025` gave a 16-node controller
    worth -17.69 instead of 19.37; now the repeat is refused at its line."""
    text = (CORPUS / "outputs/zmdp/tiger.95.zmdp.policy").read_text()
    f = tmp_path / "z8.policy"
    f.write_text(text.replace("0, 28.4025", "1, 28.4025", 1))
    ln = text[:text.index("1, -81.5975")].count("\n") + 1
    _refused(lambda p: imported.read_zmdp(p, 2, 3), f, ln, f"state 1 is listed twice in this plane (first at line {ln - 1})")
    r = CliRunner().invoke(gen, ["audit", str(CORPUS / "pomdp-solve/tiger.95.POMDP"), str(f)])
    assert r.exit_code == 2 and f"z8.policy:{ln}: state 1 is listed twice" in r.stderr, r.output
    f.write_text(text.replace("0, 28.4025", "0, 2_8.4025", 1))
    _refused(lambda p: imported.read_zmdp(p, 2, 3), f, ln - 1, "'2_8.4025' is not a number as APPL")


@pytest.mark.shared
def test_polgraph_reader(tmp_path):
    """`1_0.5` was read as 1, `0.٥` and `0.5_5` as 0.5: the number is all after the name."""
    text = (APPL_OUT / "tiger.dot").read_text()
    for bad in ("1_0.5", "0.٥", "0.5_5", "0.5 x", "0.5\u00a0"):
        f = tmp_path / "t.dot"
        f.write_text(text.replace("Y (tiger-left) 0.85", f"Y (tiger-left) {bad}"), encoding="utf-8")
        _refused(polgraph.import_polgraph_dot, f, 4, "is not a number")
    g = polgraph.import_polgraph_dot(APPL_OUT / "tiger.dot")
    assert g.nodes["x0row1"]["belief_label"] == ("tiger-left", 0.85)
