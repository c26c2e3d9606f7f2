"""The readers count lxml's tree before they parse: by its elements and attributes, not
by the file's bytes. A per-byte figure (40) refused the 100 MB POMDPX that `generate`
writes at history 6 (its tree is 0.54 GB) and let a file of empty attributes (47 bytes a
byte) through. Here the count is checked against the tree lxml really builds."""
import subprocess
import sys

import pytest

from momdp_gen.runtime.limits import xml_tree_bytes

SHAPES = {  # what the readers meet, and the worst cases found for lxml's memory
    "tiny elements": "b'<r>' + b'<a/>' * 2_000_000 + b'</r>'",
    "empty attributes": "b'<r>' + (b'<a ' + b' '.join(b'%c=\"\"' % c for c in b'bcdefghijklmnop') + b'/>') * 150_000"
                        " + b'</r>'",
    "APPL entries": "b'<r>' + b'<Entry><Instance>a0 s1 s2</Instance><ProbTable>0.25</ProbTable></Entry>\\n'"
                    " * 300_000 + b'</r>'",
    "long number lists": "b'<r>' + (b'<P>' + b'0.125 0.5 ' * 400_000 + b'</P>\\n') * 5 + b'</r>'",
}

CHILD = """
import resource, sys
from lxml import etree
data = {expr}
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
root = etree.fromstring(data, etree.XMLParser(huge_tree=True, remove_comments=True))
print(len(data), (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) * 1024)
"""


@pytest.mark.parametrize("shape", SHAPES)
def test_the_count_holds_the_tree_lxml_builds(shape):
    out = subprocess.run([sys.executable, "-c", CHILD.format(expr=SHAPES[shape])], capture_output=True, text=True,
                         check=True).stdout.split()
    n_bytes, tree = int(out[0]), int(out[1])
    data = eval(SHAPES[shape])  # the same bytes, here
    assert len(data) == n_bytes
    counted = xml_tree_bytes(data)
    assert counted >= tree, (shape, counted, tree)
    if shape == "long number lists":  # long texts cost about their bytes, not 40 times them
        assert counted < 3 * n_bytes


def test_a_generated_models_file_is_counted_near_its_tree(tmp_path):
    """The paper's full variant at history 2 as POMDPX: counted at a few bytes a byte."""
    from momdp_gen.formats import write_model
    from momdp_gen.tasks import build_model
    from momdp_gen.tasks.config import build_config
    out = tmp_path / "full2.pomdpx"
    write_model(build_model(build_config(variant="full", overrides=["history=2"])), out)
    raw = out.read_bytes()
    assert xml_tree_bytes(raw) < 12 * len(raw)
