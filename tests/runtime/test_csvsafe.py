"""CSV injection (issue 24): the one helper every CSV writer uses, and `learn` reading its
own escaped logs back."""
import csv
import io
import re
import subprocess
import sys

import pandas as pd
import pytest

from momdp_gen import learn
from momdp_gen.runtime.csvsafe import cell, to_csv, unescape

RUNS = re.compile(r"[ \"]*[=+\-@]")  # a cell (or a ;-separated piece) that a spreadsheet runs
NUMBER = re.compile(r"[ \"]*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\Z")

HOSTILE = ["=1+2", "+cmd", "-x", "@SUM(A1)", "\t=1", "\r=1", "a;=HYPERLINK(\"x\")", "ok, =cmd|' /C calc'!A0",
           "a\n=b", " =x", '"=x', "a|=b", "x;@y", "1;-2;+z"]
PLAIN = ["u0001", "-0.25", "+3", "1e-3", "a;b", "ok, fine", "", "it's", "0.1,-0.2"]


def dangerous(text: str) -> bool:
    """Some cell as a spreadsheet splitting on `,` `;` tab `|` or a line end would read it."""
    return any(RUNS.match(p) and not NUMBER.match(p) for p in re.split(r"[;,\t|\r\n]", text))


@pytest.mark.parametrize("v", HOSTILE)
def test_hostile_cells_are_escaped_and_come_back(v):
    c = cell(v)
    assert c != v and not dangerous(c) and unescape(c) == v


@pytest.mark.parametrize("v", PLAIN)
def test_plain_cells_are_kept(v):
    assert cell(v) == v and unescape(v) == v


def test_non_text_is_kept():
    df = pd.DataFrame({"n": [-1, 2], "x": [-0.5, 1.0], "s": ["=a", "b"]})
    back = pd.read_csv(io.StringIO(to_csv(df, index=False)))
    assert back["n"].tolist() == [-1, 2] and back["x"].tolist() == [-0.5, 1.0] and back["s"].tolist() == ["'=a", "b"]


HAND = """user,condition,round,step,robot,human
A,action,1,1,rotate_cw,ccw
A,action,1,2,rotate_cw,ccw
B,verbal,1,1,say_cw,ccw
B,verbal,1,2,rotate_cw,cw
"""
IDS = {"A": "=HYPERLINK(\"http://x\";\"y\")", "B": "b;=cmd()"}


def test_learn_reads_its_own_escaped_logs_back(tmp_path):
    src = tmp_path / "hand.csv"
    src.write_text(HAND)
    df = learn.read_logs(src)
    df["user"] = df["user"].map(IDS)
    logs = tmp_path / "logs.csv"
    learn.write_logs(df, logs)
    rows = list(csv.reader(logs.open()))
    assert all(not dangerous(c) for r in rows for c in r), rows
    back = learn.read_logs(logs)
    assert back["user"].tolist() == df["user"].tolist()
    assert learn.learn(back).to_toml() == learn.learn(df).to_toml()
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "learn", str(logs), "--quiet", "-o",
                        str(tmp_path / "p.toml"), "--report", str(tmp_path / "rep")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "rep" / "estimates.csv").read_text()
    cells = [c for row in csv.reader(io.StringIO(text)) for c in row]
    assert all(not dangerous(c) for c in cells), cells
    assert {unescape(c) for c in cells} >= set(IDS.values())
