"""What the test modules share, imported as `from tests.helpers import ...`: every path
(the repository, the data folders of tests/, ../shared beside the clone), the paper's
variants with MODEL.md's numbers, and the real APPL binary when there is one. Hooks and
fixtures are in conftest.py; a test that reads ../shared is marked `shared`
(`@pytest.mark.shared`, or `pytestmark` for a module) and skips without it."""
import os
import shutil
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent  # the repository
POLICIES = ROOT / "policies"
EXAMPLES = ROOT / "examples"

# the data folders of tests/
MODELS = TESTS / "models"  # small models written by hand
BROKEN = TESTS / "broken"  # broken model files; EXPECTED.tsv: file, message
BROKEN_POLICIES = TESTS / "broken_policies"  # EXPECTED.tsv: file, model, message
BROKEN_TASKS = TESTS / "broken_tasks"  # EXPECTED.tsv: a header, then file, message

# ../shared, beside the clone, not in a clone of the repository alone: a test that reads
# it is marked `shared`, and reads it when it runs, never at import (such a clone must
# still collect cleanly)
SHARED = ROOT.parent / "shared"
APPL_MODELS = SHARED / "appl" / "models"
APPL_OUT = SHARED / "appl" / "outputs"

VARIANTS = ("baseline", "compliance", "state_conveying", "full")
# MODEL.md's table: observable states and APPL's value at precision 1e-3
EXPECTED = {"baseline": (34, 5, 10.485), "compliance": (66, 25, 10.565),
            "state_conveying": (38, 5, 10.486), "full": (70, 25, 10.565)}


def real_pomdpsol():
    cand = os.environ.get("MOMDP_POMDPSOL") or shutil.which("pomdpsol")
    return cand if cand and os.access(cand, os.X_OK) else None


needs_appl = pytest.mark.skipif(real_pomdpsol() is None,
                                reason="no real APPL pomdpsol (set MOMDP_POMDPSOL or put it on PATH)")


def real_tool(env: str, name: str):
    """Another solver built by hand outside the repository (ZMDP, pomdp-solve), found as
    pomdpsol is: its variable, then PATH."""
    cand = os.environ.get(env) or shutil.which(name)
    return cand if cand and os.access(cand, os.X_OK) else None


needs_zmdp = pytest.mark.skipif(real_tool("MOMDP_ZMDP", "zmdp") is None,
                                reason="no real ZMDP (set MOMDP_ZMDP or put zmdp on PATH)")
needs_pomdp_solve = pytest.mark.skipif(real_tool("MOMDP_POMDP_SOLVE", "pomdp-solve") is None,
                                       reason="no real pomdp-solve (set MOMDP_POMDP_SOLVE or put it on PATH)")


def text_file(tmp_path_factory, name: str, text: str) -> Path:
    """`text` written to a file `name` in a folder of its own, for a module's fixture."""
    path = tmp_path_factory.mktemp(Path(name).stem) / name
    path.write_text(text)
    return path
