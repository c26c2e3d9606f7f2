"""The import direction: no circles among the project's modules (imports inside
functions count), and import-linter's layers contract of pyproject.toml kept, checked
on the layout a user installs (cli/ and external/ as momdp_gen.cli, momdp_gen.external)."""
import ast
import shutil
import subprocess
import sys
from pathlib import Path

import networkx as nx
import pytest

from tests.helpers import ROOT

# pip builds from the tree in its build/ folder: two builds at once (this module's and
# test_packaging's, on two workers) trip over each other's files, so both run on one worker
pytestmark = pytest.mark.xdist_group("wheel")

FOLDERS = {"momdp_gen": "momdp_gen", "cli": "momdp_gen.cli", "external": "momdp_gen.external"}


def modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for folder, name in FOLDERS.items():
        for f in (ROOT / folder).rglob("*.py"):
            parts = [*name.split("."), *f.relative_to(ROOT / folder).with_suffix("").parts]
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return out


def import_graph() -> nx.DiGraph:
    """Module -> module for every import of the project's own modules, at any depth of the
    code, but those under `if TYPE_CHECKING:` (annotations only)."""
    mods = modules()

    def owner(name):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    g = nx.DiGraph()
    for m, (f, is_pkg) in mods.items():
        g.add_node(m)
        tree = ast.parse(f.read_text())
        hidden = {id(s) for n in ast.walk(tree) if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
                  for s in ast.walk(n)}
        for n in ast.walk(tree):
            if id(n) in hidden:
                continue
            if isinstance(n, ast.Import):
                targets = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom):
                base = n.module or ""
                if n.level:
                    pkg = m.split(".") if is_pkg else m.split(".")[:-1]
                    base = ".".join(pkg[:len(pkg) - n.level + 1] + ([n.module] if n.module else []))
                targets = [f"{base}.{a.name}" for a in n.names]
            else:
                continue
            for t in targets:
                o = owner(t)
                if o and o != m and not m.startswith(o + "."):  # a module's own package is not an edge
                    g.add_edge(m, o)
    return g


def test_no_import_circles_counting_imports_inside_functions():
    g = import_graph()
    assert g.number_of_edges() > 150  # the walk sees the project (cli and external mapped in)
    assert "momdp_gen.external.appl" in g["momdp_gen.solve"]
    circles = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    assert circles == []


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The package as pip lays it out, without its dependencies."""
    target = tmp_path_factory.mktemp("layout")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-compile", "--target",
                        str(target), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return target


def lint(tree: Path):
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.fail(f"{exe} missing: import-linter is in the [test] extra")
    return subprocess.run([str(exe), "--no-cache", str(ROOT / "pyproject.toml")], cwd=tree,
                          env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(tree)}, capture_output=True, text=True,
                          timeout=300)


def test_the_floors_are_kept(installed):
    r = lint(installed)
    assert r.returncode == 0 and "floors KEPT" in r.stdout, r.stdout[-3000:] + r.stderr[-1000:]
    assert "Analyzed" in r.stdout


def test_a_wrong_way_import_breaks_the_floors(installed, tmp_path):
    """The check can fail: a format that reaches up into the tasks (inside a function)."""
    tree = tmp_path / "tree"
    shutil.copytree(installed / "momdp_gen", tree / "momdp_gen")
    sniff = tree / "momdp_gen" / "formats" / "sniff.py"
    sniff.write_text(sniff.read_text() + "\n\ndef _up():\n    from ..tasks import build_model\n    return build_model\n")
    r = lint(tree)
    assert r.returncode == 1 and "floors BROKEN" in r.stdout and "momdp_gen.formats.sniff" in r.stdout, r.stdout[-2000:]
