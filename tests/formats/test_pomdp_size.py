"""How small a .pomdp can be (issue 28): the writer's shortest number text, and the
format's lower bound (formats/cassandra/bound.py) never above a file that holds the
model, ours or one written by hand as short as we could."""
import re
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from momdp_gen.formats import numtext
from momdp_gen.formats.cassandra import bound, read as pomdp_read, write as pomdp_write
from momdp_gen.tasks import build_model
from momdp_gen.tasks.config import build_config

from tests.formats.test_wild import _rocks
from tests.helpers import MODELS


@settings(max_examples=3000, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_num_is_the_shortest_exact_text(x):
    t = pomdp_write.num(x)
    assert float(t) == x and numtext.is_number(t) and re.match(r"-?[0-9]", t)  # a digit first: pomdp-solve's lexer
    # no other spelling of 1 to 17 significant digits, fixed or with an exponent, is shorter
    for digits in range(1, 18):
        for other in (f"{x:.{digits}g}", f"{x:.{digits - 1}e}"):
            if float(other) == x:
                assert len(t) <= len(other.replace("e+", "e").replace("e-0", "e-").replace("e0", "e"))


def test_num_examples():
    assert [pomdp_write.num(v) for v in (1e-5, 1.5e-7, 0.25, 120000.0, 100.0, -0.0, 1.0, 0.962715)] == \
        ["1e-5", "15e-8", "0.25", "12e4", "100", "0", "1", "0.962715"]


def _statement_bytes(text: str) -> int:
    """The bytes of a file's T and O statements (what the bound counts)."""
    return sum(len(line) for line in text.splitlines() if line[:1] in "TO")


@pytest.mark.parametrize("make", [
    lambda: _rocks(), lambda: _rocks(n_x=40), lambda: build_model(build_config(variant="compliance")),
    lambda: pomdp_read.read(MODELS / "tiny_entries.pomdp"), lambda: pomdp_read.read(MODELS / "tiger_start_off.pomdp")],
    ids=["rocks", "rocks40", "compliance", "tiny_entries", "tiger"])
def test_the_bound_is_below_our_export(make):
    m = make()
    text = pomdp_write.to_text(m)
    b = bound.lower_bound(m)
    assert 0 < b.statements <= _statement_bytes(text)
    assert b.total <= len(text)


TIGER_SHORT = """discount: 0.95
values: reward
states: 2
actions: 3
observations: 2
start: uniform
T:0 identity
T:1 uniform
T:2 uniform
O:*:*:* 0.5
O:0:0:0 0.85
O:0:0:1 0.15
O:0:1:0 0.15
O:0:1:1 0.85
R:0:*:*:* -1
R:1:*:*:* 10
R:1:0:*:* -100
R:2:*:*:* 10
R:2:1:*:* -100
"""


def test_the_bound_is_below_a_short_file_written_by_hand(tmp_path):
    """Tiger, written as short as we could (wildcards first, then what differs)."""
    f = tmp_path / "t.pomdp"
    f.write_text(TIGER_SHORT)
    m = pomdp_read.read(f)
    assert bound.lower_bound(m).statements <= _statement_bytes(TIGER_SHORT)


def test_what_no_wildcard_can_share_is_counted():
    """A RockSample in small: its check's rows differ at every state (the observation
    carries x), so the bound grows with the states, as the export does; a model whose
    every row is the same is nearly free."""
    small, large = (bound.lower_bound(_rocks(n_x=n)) for n in (100, 400))
    assert large.pairs == 4 * small.pairs and large.statements > 3.5 * small.statements
    flat = _rocks(n_x=100)
    alike = np.zeros_like(flat.obs)
    alike[..., 0] = 1  # every row the same: one `O:*:*:0 1`
    flat.obs = alike
    assert bound.lower_bound(flat).statements < small.statements / 2
