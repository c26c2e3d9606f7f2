"""The package a user gets is the wheel, not this tree: build it from the tree (as
pypa/build's self-packaging test does), check that every module and template is in
it, install it into a fresh virtual environment (not editable) and run the commands
from there, outside the tree."""
import os
import subprocess
import sys
import venv
import zipfile

import pytest

from tests.helpers import ROOT

# folders of the repository -> where they install (pyproject.toml and setup.py)
INSTALLED_AS = {"momdp_gen": "momdp_gen", "cli": "momdp_gen/cli", "external": "momdp_gen/external"}
DATA = ("*.py", "templates/*.html", "static/*")
pytestmark = pytest.mark.xdist_group("wheel")  # one worker: one build of the wheel, and none beside test_layers' (`--dist loadgroup`)


def tree_files() -> set[str]:
    """Every module, template and static file of the tree, by its path in the wheel."""
    out = set()
    for folder, target in INSTALLED_AS.items():
        base = ROOT / folder
        for path in base.rglob("*"):
            rel = path.relative_to(base)
            if path.is_file() and "__pycache__" not in rel.parts and any(rel.match(p) for p in DATA):
                out.add(f"{target}/{rel.as_posix()}")
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = out.glob("momdp_gen-*.whl")
    return whl


def test_the_wheel_holds_every_module_and_template_of_the_tree(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = tree_files()
    assert {"momdp_gen/sarsop/solver.py", "momdp_gen/cli/gen.py", "momdp_gen/external/appl.py",
            "momdp_gen/policygraph/templates/report.html", "momdp_gen/web/templates/consent.html"} <= expected
    missing = expected - names
    assert not missing, f"not in the wheel: {sorted(missing)}"
    tops = {n.split("/")[0] for n in names}
    assert tops == {"momdp_gen", "-".join(wheel.name.split("-")[:2]) + ".dist-info"}, tops  # no top-level cli
    entry = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "momdp-gen = momdp_gen.cli.gen:main" in entry and "momdp-run = momdp_gen.cli.run:main" in entry


@pytest.mark.long(75)  # a fresh venv, its dependencies installed from the index
def test_the_wheel_installed_in_a_fresh_venv_solves_and_serves(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    bin_ = env_dir / "bin"
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    # --no-compile: the dependencies' bytecode (pandas, numpy) is most of the install's CPU
    # and no part of what is checked
    r = subprocess.run([str(bin_ / "python"), "-m", "pip", "install", "-q", "--no-compile", str(wheel)],
                       capture_output=True, text=True, timeout=900, env=clean)
    assert r.returncode == 0, r.stderr[-2000:]
    work = tmp_path / "elsewhere"  # outside the tree: nothing of it on the path
    work.mkdir()
    # the embedded solver, as the README's main job uses it, wherever a pomdpsol is found
    nosol = {k: v for k, v in clean.items() if k != "MOMDP_POMDPSOL"}
    r = subprocess.run([str(bin_ / "momdp-gen"), "solve", "paper", "--solver", "native", "-o", "paper.policy"],
                       cwd=work, capture_output=True, text=True, timeout=300, env=nosol)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "native" in r.stdout and "value in [10.56" in r.stdout and (work / "paper.policy").stat().st_size > 0
    r = subprocess.run([str(bin_ / "momdp-run"), "web", "--help"], cwd=work, capture_output=True, text=True,
                       timeout=120, env=clean)
    assert r.returncode == 0 and "Usage: momdp-run web" in r.stdout, r.stderr
    code = ("import momdp_gen, momdp_gen.sarsop, momdp_gen.cli.gen, momdp_gen.external.appl, importlib.util\n"
            "assert 'site-packages' in momdp_gen.__file__, momdp_gen.__file__\n"
            "assert importlib.util.find_spec('cli') is None and importlib.util.find_spec('external') is None\n"
            "from momdp_gen import load_model, read_policy, Executor\n"
            "m = load_model('paper'); ex = Executor(m, read_policy('paper.policy')); print(m.action_names[ex.act()])")
    r = subprocess.run([str(bin_ / "python"), "-c", code], cwd=work, capture_output=True, text=True, timeout=120,
                       env=clean)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() in ("rotate_cw", "rotate_ccw", "say_cw", "say_ccw", "say_state")
