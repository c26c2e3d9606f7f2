"""Without stormpy (its import blocked), `momdp-gen verify` says in one line how to get it
(issue 27). Runs whether or not stormpy is installed."""
import os
import subprocess
import sys

from tests.helpers import POLICIES, ROOT

FULL = [str(POLICIES / "full.pomdpx"), str(POLICIES / "full.policy")]


def test_without_stormpy_one_line_says_how_to_get_it():
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'stormpy' or name.startswith('stormpy.'):\n"
            "            raise ImportError('blocked')\n"
            "sys.meta_path.insert(0, Block())\n"
            "from momdp_gen.cli.gen import main\n"
            f"main(['verify', {FULL[0]!r}, {FULL[1]!r}, 'P=? [F \"goal1\"]'])\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                       env={**os.environ, "MOMDP_DEBUG": ""})
    assert r.returncode == 2 and r.stdout == "", r.stdout
    assert r.stderr.strip() == ("error: verify needs Storm's Python bindings: pip install 'momdp-gen[verify]' "
                                "(the stormpy wheel)")
