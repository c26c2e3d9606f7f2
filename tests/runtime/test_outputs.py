"""Outputs never replace what they name: links, devices, fifos, folders and the
command's own inputs are refused before any work, errors name the
user's path, several outputs are written all or none, `-` is standard output."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.cli.run import main as run
from momdp_gen.errors import MomdpError
from momdp_gen.runtime import atomic

from tests.helpers import POLICIES

MODEL, POLICY = POLICIES / "compliance.pomdpx", POLICIES / "compliance.policy"


def call(cli, *args):
    r = CliRunner().invoke(cli, [str(a) for a in args])
    return r.exit_code, r.stdout, r.stderr


def unwritable_folder():
    """A folder this process cannot create files in, also as root (sysfs)."""
    for d in ("/sys", "/proc"):
        try:
            open(os.path.join(d, ".momdp-probe"), "w").close()
        except OSError:
            return Path(d)
    pytest.skip("no folder that refuses new files here")


def test_a_link_is_refused_and_its_target_kept(tmp_path):
    """Writing through a link replaced a file the user did not name (a model kept
    elsewhere was lost that way): a link, even a dangling one, is refused in one line,
    and the path it points at is written as any file."""
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "m.pomdpx"
    target.write_text("old")
    os.chmod(target, 0o640)
    link = tmp_path / "link.pomdpx"
    link.symlink_to(target)
    dangling = tmp_path / "dangling.pomdp"
    dangling.symlink_to(tmp_path / "real" / "new.pomdp")
    for out in (link, dangling):
        code, _, err = call(gen, "generate", "--variant", "baseline", "-o", out)
        assert code == 2 and f"{out}: is a link to " in err and "never replaces a link" in err, err
        assert len(err.strip().splitlines()) == 1
    assert target.read_text() == "old" and not (tmp_path / "real" / "new.pomdp").exists()
    assert link.is_symlink() and dangling.is_symlink()
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["m.pomdpx"]  # no temporary left
    code, _, err = call(gen, "generate", "--variant", "baseline", "-o", target)
    assert code == 0, err
    assert target.read_bytes().startswith(b"<?xml")
    assert oct(os.stat(target).st_mode & 0o777) == oct(0o640)  # the replaced file keeps its mode
    linked = tmp_path / "linked"
    linked.symlink_to(tmp_path / "real", target_is_directory=True)
    assert call(gen, "generate", "--variant", "baseline", "-o", linked / "n.pomdp")[0] == 0  # a folder link is a folder
    assert (tmp_path / "real" / "n.pomdp").read_text().startswith("# table_baseline")


@pytest.mark.parametrize("device", ["/dev/null", "/dev/full", "/dev/zero"])
def test_devices_are_refused_and_kept(device):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    before = os.stat(device)
    code, _, err = call(gen, "generate", "--variant", "baseline", "-o", device)
    assert code == 2
    assert err.startswith(f"error: {device}: exists and is a") and "regular file" in err
    assert os.stat(device).st_rdev == before.st_rdev and os.stat(device).st_ino == before.st_ino


def test_dev_stdout_on_a_pipe_is_refused():
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "generate", "-o", "/dev/stdout"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == ("error: /dev/stdout: exists and is a fifo or pipe; an output replaces only a regular "
                        "file (use - for standard output)\n")


def test_fifo_and_folder_are_refused(tmp_path):
    fifo = tmp_path / "pipe.pomdpx"
    os.mkfifo(fifo)
    code, _, err = call(gen, "generate", "-o", fifo)
    assert code == 2 and "is a fifo or pipe" in err and str(fifo) in err
    assert Path(fifo).is_fifo()
    folder = tmp_path / "d.policy"
    folder.mkdir()
    code, _, err = call(gen, "solve", MODEL, "--quiet", "-o", folder)
    assert code == 2 and "is a folder" in err and folder.is_dir()


def test_the_input_itself_is_refused_before_any_work(tmp_path):
    m = tmp_path / "m.pomdpx"
    shutil.copy(MODEL, m)
    p = tmp_path / "m.policy"
    shutil.copy(POLICY, p)
    before = m.read_bytes(), p.read_bytes()
    (tmp_path / "alias.pomdpx").symlink_to(m)
    (tmp_path / "alias.json").symlink_to(p)
    for cli, args in ((gen, ["solve", m, "--quiet", "-o", m]),
                      (gen, ["solve", m, "--quiet", "-o", tmp_path / "alias.pomdpx"]),
                      (gen, ["convert", m, "-o", tmp_path / "alias.pomdpx"]),
                      (gen, ["graph", m, p, "--format", "dot", "-o", p]),
                      (gen, ["learn", p, "-o", p]),
                      (gen, ["polgraph-import", p, "-o", tmp_path / "alias.json"])):
        code, _, err = call(cli, *args)
        assert code == 2 and len(err.strip().splitlines()) == 1, (args, err)
        assert ("is the input" in err and "never replaces an input" in err
                or "is a link to" in err and "never replaces a link" in err), (args, err)
    assert (m.read_bytes(), p.read_bytes()) == before


def test_unwritable_folder_is_refused_before_the_solve(tmp_path):
    ro = unwritable_folder()
    code, out, err = call(gen, "solve", MODEL, "-o", ro / "sub" / "m.policy")
    assert code == 2
    assert err.startswith(f"error: {ro / 'sub' / 'm.policy'}: cannot write in {ro}")
    assert "solver:" not in err  # refused before the solver started


def test_learn_report_all_or_none(tmp_path):
    logs = tmp_path / "logs.csv"
    assert call(run, "collect", "--users", "30", "--steps", "40", "-o", logs)[0] == 0
    ro = unwritable_folder()
    out = tmp_path / "p.toml"
    code, _, err = call(gen, "learn", logs, "--report", ro / "rep", "-o", out)
    assert code == 2 and f"{ro / 'rep'}" in err
    assert not out.exists()
    # a failure while writing (here: a plot) leaves none of the outputs, nor the report folder
    import momdp_gen.learn as ln
    orig = ln.report_plots

    def failing(res, folder, out=None):
        orig(res, folder, out)
        raise MomdpError("disk full (simulated)")
    ln.report_plots = failing
    try:
        code, _, err = call(gen, "learn", logs, "--report", tmp_path / "rep", "-o", out)
    finally:
        ln.report_plots = orig
    assert code == 2 and "disk full" in err
    assert not out.exists() and not (tmp_path / "rep").exists()
    code, _, err = call(gen, "learn", logs, "--report", tmp_path / "rep", "-o", out)
    assert code == 0, err
    assert out.exists() and sorted(p.name for p in (tmp_path / "rep").iterdir()) == [
        "estimates.csv", "histograms.png", "t_alpha.png"]


def test_error_names_the_users_path_not_the_temporary(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise OSError(30, "Read-only file system")
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(MomdpError) as e:
        atomic.write_text(tmp_path / "full.pomdpx", "x")
    assert str(e.value) == f"{tmp_path / 'full.pomdpx'}: cannot write: Read-only file system"
    assert list(tmp_path.iterdir()) == []


def test_dash_is_stdout_for_text_formats(tmp_path):
    code, out, err = call(gen, "generate", "--variant", "baseline", "--format", "pomdp", "-o", "-")
    assert code == 0 and "\ndiscount: 0.9\n" in out and err.startswith("-: pomdp")
    code, out, err = call(gen, "graph", MODEL, POLICY, "--max-depth", "2", "-o", "-")
    assert code == 0 and out.startswith("digraph")
    code, out, err = call(gen, "graph", MODEL, POLICY, "--format", "png", "-o", "-")
    assert code == 2 and "png cannot go to standard output" in err
    assert list(tmp_path.iterdir()) == []


def test_formats_follow_extensions(tmp_path):
    code, _, err = call(run, "figure", MODEL, POLICY, "-o", tmp_path / "run.svg")
    assert code == 0, err
    assert (tmp_path / "run.svg").read_bytes().lstrip().startswith(b"<?xml")
    assert b"<svg" in (tmp_path / "run.svg").read_bytes()[:2000]
    assert call(run, "figure", MODEL, POLICY, "-o", tmp_path / "run.png")[0] == 0
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for cli, args in ((gen, ["graph", MODEL, POLICY, "-o", tmp_path / "g.jpg"]),
                      (run, ["figure", MODEL, POLICY, "-o", tmp_path / "run.jpeg"]),
                      (gen, ["generate", "-o", tmp_path / "m.txt"]),
                      (gen, ["graph", MODEL, POLICY, "--format", "dot", "-o", tmp_path / "g.png"])):
        code, _, err = call(cli, *args)
        assert code == 2 and "extension" in err, (args, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.png", "run.svg"]
    assert call(gen, "generate", "--variant", "baseline", "--format", "pomdp", "-o", tmp_path / "m.txt")[0] == 0
