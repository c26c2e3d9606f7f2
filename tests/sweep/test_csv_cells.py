"""results.csv holds text from the sweep's points (labels, solver errors naming a model):
written with no cell a spreadsheet runs, and read back by sweep-plot as it was (issue 24)."""
import csv

import pandas as pd

from momdp_gen.runtime.csvsafe import to_csv
from momdp_gen.sweep.plot import plot, read_results

from tests.runtime.test_csvsafe import dangerous


def test_sweep_plot_reads_escaped_results_back(tmp_path):
    labels = ["=1+2;=HYPERLINK(\"x\")", "-run"]
    df = pd.DataFrame({"label": labels * 2, "verbal_cost": [1.0, 1.0, 2.0, 2.0], "hash": ["a", "b", "c", "d"],
                       "status": ["ok"] * 4, "lb": [1.0, 2.0, 1.5, 2.5], "ub": [1.1, 2.1, 1.6, 2.6],
                       "goal1": [0.5] * 4, "verbal": [1.0] * 4, "seconds": [0.1] * 4, "solver": ["native"] * 4,
                       "error": ["", "@model", "", ""]})
    (tmp_path / "results.csv").write_text(to_csv(df, index=False))
    cells = [c for row in csv.reader((tmp_path / "results.csv").open()) for c in row]
    assert not any(dangerous(c) for c in cells)
    back = read_results(tmp_path)
    assert back["label"].tolist() == df["label"].tolist() and back["error"].fillna("").tolist() == df["error"].tolist()
    got = plot(tmp_path, "verbal_cost", "lb", tmp_path / "p.svg", by="label", where=[f"label={labels[1]}"])
    assert got["lines"] == 1 and got["points"] == 2
