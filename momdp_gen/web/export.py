"""From the study database to `learn`'s CSV log, a participants table and the
paper's measures per condition (the share who reached goal 1 with 95% Wilson
intervals, the trust ratings) with their plots."""
from __future__ import annotations

import io
import json
import math
import re
from pathlib import Path

import pandas as pd

from ..errors import MomdpError
from ..learn import COLUMNS
from ..online.study import wilson
from ..runtime import csvsafe
from ..runtime.atomic import Outputs, outputs
from . import db
from .conditions import PARTICIPANT_COLUMNS, column_clash

def study_meta(store) -> dict:
    """The study as the server last described it (rounds, questions), kept in the database."""
    text = store.meta("study")
    return json.loads(text) if text else {"rounds": None, "questions": []}


def logs_frame(store, only_done: bool = False) -> pd.DataFrame:
    """Every committed step in `learn`'s columns, by participant, round and step."""
    people = {p["id"]: p for p in store.all(db.participants, [db.participants.c.id])}
    keep = {i for i, p in people.items() if not only_done or p["phase"] == "done"}
    rows = [(people[s["participant_id"]]["public_id"], people[s["participant_id"]]["log"], s["round"], s["step"],
             s["action"], s["human"])
            for s in store.all(db.steps, [db.steps.c.participant_id, db.steps.c.round, db.steps.c.step])
            if s["participant_id"] in keep]
    return pd.DataFrame(rows, columns=list(COLUMNS))


def logs_csv(store, only_done: bool = False) -> str:
    return csvsafe.to_csv(logs_frame(store, only_done), index=False, lineterminator="\n")


def participants_frame(store, study_info: dict | None = None) -> pd.DataFrame:
    info = study_info or study_meta(store)
    people = store.all(db.participants, [db.participants.c.id])
    outcomes: dict = {}
    for r in store.all(db.rounds, [db.rounds.c.participant_id, db.rounds.c.round]):
        outcomes.setdefault(r["participant_id"], {})[r["round"]] = (r["outcome"], r["steps"])
    given: dict = {}
    for a in store.all(db.answers, [db.answers.c.participant_id, db.answers.c.round, db.answers.c.item]):
        given.setdefault(a["participant_id"], {})[(a["item"], a["round"])] = a["value"]
    # every round the study has, and any a participant played beyond it (the rounds lowered since)
    played = [r for o in outcomes.values() for r in o] + [r for a in given.values() for _, r in a]
    n_rounds = max([info.get("rounds") or 1] + played)
    items = info.get("questions", [])
    for i, q in enumerate(items):  # the server refuses these at start; a database from before it did not
        why = column_clash(q["id"], q["after"], items[:i])
        if why:
            raise MomdpError(f"{store.shown}: question {q['id']!r} of the study stored in it: {why}, so its "
                             "answers cannot have a column of their own")
    rows = []
    for p in people:
        row = {"user": p["public_id"], "condition": p["condition"], "log_condition": p["log"],
               "external_id": p["external_id"] or "", "completion_code": p["completion_code"],
               "goal_preferred": p["goal_pref"] or "", "phase": p["phase"],
               "complete": p["phase"] == "done"}
        o = outcomes.get(p["id"], {})
        for r in range(1, n_rounds + 1):
            row[f"round{r}_goal"] = o.get(r, ("", ""))[0]
            row[f"round{r}_steps"] = o.get(r, ("", ""))[1]
        a = given.get(p["id"], {})
        for q in items:
            if q["after"] == "round":
                for r in range(1, n_rounds + 1):
                    row[f"{q['id']}_round{r}"] = a.get((q["id"], r), "")
            else:
                row[q["id"]] = a.get((q["id"], 0), "")
        rows.append(row)
    cols = list(PARTICIPANT_COLUMNS)
    return pd.DataFrame(rows, columns=cols + [k for k in (rows[0] if rows else {}) if k not in cols])


def participants_csv(store, study_info: dict | None = None) -> str:
    return csvsafe.to_csv(participants_frame(store, study_info), index=False, lineterminator="\n")


def participants_path(output) -> Path:
    output = Path(output)
    return output.with_name(output.stem + ".participants.csv")


def export(store, output, people_path=None, only_done: bool = False) -> tuple[Path, Path, int, int]:
    """The step log and the participants table, both written or neither."""
    output = Path(output)
    ppath = Path(people_path) if people_path else participants_path(output)
    logs = logs_frame(store, only_done)
    people = participants_frame(store)
    if only_done:
        people = people[people["complete"]]
    with outputs() as out:
        out.write_text(output, csvsafe.to_csv(logs, index=False, lineterminator="\n"))  # no cell a spreadsheet runs
        out.write_text(ppath, csvsafe.to_csv(people, index=False, lineterminator="\n"))
    return output, ppath, len(logs), len(people)


# --- the paper's measures ------------------------------------------------------

def measures(store, include_incomplete: bool = False) -> dict:
    """Per condition and round: goal-1 share with its Wilson interval; per rating item
    and round: n, mean, sd, a normal 95% interval of the mean and the counts."""
    info = study_meta(store)
    people = participants_frame(store, info)
    if not include_incomplete:
        people = people[people["complete"]]
    n_rounds = info.get("rounds") or 1
    likert = [q for q in info.get("questions", []) if q["kind"] == "likert"]
    out = {"participants": int(len(people)), "included": "all" if include_incomplete else "complete sessions",
           "conditions": {}}
    for cond in sorted(set(people["condition"])):
        g = people[people["condition"] == cond]
        c = {"participants": int(len(g)), "rounds": {}}
        for r in range(1, n_rounds + 1):
            goals = g[f"round{r}_goal"]
            played = goals[goals != ""]
            k, n = int((played == "goal1").sum()), int(len(played))
            lo, hi = wilson(k, n)
            rd = {"played": n, "goal1": k, "goal2": int((played == "goal2").sum()),
                  "share_goal1": round(k / n, 4) if n else None, "interval": [round(lo, 4), round(hi, 4)],
                  "ratings": {}}
            for q in likert:
                col = f"{q['id']}_round{r}" if q["after"] == "round" else (q["id"] if r == n_rounds else None)
                if col is None or col not in g:
                    continue
                vals = pd.to_numeric(g[col], errors="coerce").dropna()
                rd["ratings"][q["id"]] = _rating(vals, q.get("scale", 5))
            c["rounds"][str(r)] = rd
        out["conditions"][cond] = c
    return out


def _rating(vals, scale: int) -> dict:
    n = int(len(vals))
    if n == 0:
        return {"n": 0, "mean": None, "sd": None, "interval": None, "counts": [0] * scale}
    mean = float(vals.mean())
    sd = float(vals.std(ddof=1)) if n > 1 else 0.0
    h = 1.96 * sd / math.sqrt(n) if n > 1 else 0.0
    counts = [int((vals == v).sum()) for v in range(1, scale + 1)]
    return {"n": n, "mean": round(mean, 4), "sd": round(sd, 4),
            "interval": [round(mean - h, 4), round(mean + h, 4)], "counts": counts}


REPORT_FILES = ("report.json", "report.md", "goal1.png")


def report(store, folder, include_incomplete: bool = False) -> list[Path]:
    """report.json, report.md and the plots of the paper's figure (goal 1, one per rating
    item): all written or none, so a failed report never leaves a mix of old and new."""
    folder = Path(folder)
    res = measures(store, include_incomplete)
    paths = [folder / "report.json", folder / "report.md"]
    with outputs() as out:
        out.write_text(paths[0], json.dumps(res, indent=2) + "\n")
        out.write_text(paths[1], _markdown(res))
        if res["conditions"]:
            paths += _plots(res, folder, out)
    return paths


def _cell(text) -> str:
    """A name as one Markdown table cell: the study file allows no `|`, but the database
    may hold names that an older or another tool wrote, and a `|` would add a column."""
    return re.sub(r"[\\|`*_<>\[\]]", lambda m: "\\" + m.group(), " ".join(str(text).split()))


def _markdown(res: dict) -> str:
    out = io.StringIO()
    out.write(f"# Study report\n\n{res['participants']} participants ({res['included']}).\n\n")
    out.write("| condition | round | played | goal 1 | share | 95% interval |\n|---|---|---|---|---|---|\n")
    for cond, c in res["conditions"].items():
        for r, rd in c["rounds"].items():
            share = "-" if rd["share_goal1"] is None else f"{rd['share_goal1']:.3f}"
            out.write(f"| {_cell(cond)} | {r} | {rd['played']} | {rd['goal1']} | {share} | "
                      f"{rd['interval'][0]:.3f} - {rd['interval'][1]:.3f} |\n")
    items = sorted({i for c in res["conditions"].values() for rd in c["rounds"].values() for i in rd["ratings"]})
    for item in items:
        out.write(f"\n## Rating {_cell(item)}\n\n| condition | round | n | mean | sd | 95% interval | counts 1.. |\n"
                  "|---|---|---|---|---|---|---|\n")
        for cond, c in res["conditions"].items():
            for r, rd in c["rounds"].items():
                q = rd["ratings"].get(item)
                if q is None:
                    continue
                if q["n"] == 0:
                    out.write(f"| {_cell(cond)} | {r} | 0 | - | - | - | - |\n")
                    continue
                out.write(f"| {_cell(cond)} | {r} | {q['n']} | {q['mean']:.2f} | {q['sd']:.2f} | "
                          f"{q['interval'][0]:.2f} - {q['interval'][1]:.2f} | {' '.join(map(str, q['counts']))} |\n")
    return out.getvalue()


def _plots(res: dict, folder: Path, out: Outputs) -> list[Path]:
    import numpy as np

    from ..runtime.plots import clip, pyplot, save
    plt = pyplot()
    conds = list(res["conditions"])
    n_rounds = max(len(c["rounds"]) for c in res["conditions"].values())
    width = 0.8 / n_rounds
    x = np.arange(len(conds))
    labels = [f"{clip(c)}\n(n={res['conditions'][c]['participants']})" for c in conds]  # drawn after save's guard
    paths = []
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(conds), 3.4))
    for r in range(1, n_rounds + 1):
        share = [res["conditions"][c]["rounds"][str(r)]["share_goal1"] or 0.0 for c in conds]
        iv = [res["conditions"][c]["rounds"][str(r)]["interval"] for c in conds]
        err = np.array([[s - i[0] for s, i in zip(share, iv)], [i[1] - s for s, i in zip(share, iv)]])
        ax.bar(x + (r - 1 - (n_rounds - 1) / 2) * width, share, width, yerr=np.clip(err, 0, None), capsize=3,
               label=f"round {r}", color=["#4c72b0", "#dd8452", "#55a868", "#c44e52"][(r - 1) % 4])
    ax.set_xticks(x, labels)
    ax.set_ylim(0, 1.22)
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel("share who reached goal 1")
    ax.set_title("Goal 1 (95% Wilson intervals)")
    ax.legend(fontsize=8, loc="upper center", ncol=n_rounds, frameon=False)
    fig.tight_layout()
    paths.append(folder / "goal1.png")
    save(fig, paths[-1], out=out)
    items = sorted({i for c in res["conditions"].values() for rd in c["rounds"].values() for i in rd["ratings"]})
    for item in items:
        fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(conds), 3.4))
        for r in range(1, n_rounds + 1):
            qs = [res["conditions"][c]["rounds"][str(r)]["ratings"].get(item) for c in conds]
            mean = [q["mean"] if q and q["n"] else 0.0 for q in qs]
            err = [(q["interval"][1] - q["mean"]) if q and q["n"] else 0.0 for q in qs]
            ax.bar(x + (r - 1 - (n_rounds - 1) / 2) * width, mean, width, yerr=err, capsize=3, label=f"round {r}",
                   color=["#4c72b0", "#dd8452", "#55a868", "#c44e52"][(r - 1) % 4])
        ax.set_xticks(x, labels)
        scale = max(len(q["counts"]) for c in res["conditions"].values() for rd in c["rounds"].values()
                    for k, q in rd["ratings"].items() if k == item)
        ax.set_ylim(0, scale * 1.22)
        ax.set_yticks(range(0, scale + 1))
        ax.set_ylabel(f"mean rating (1-{scale})")
        ax.set_title(f"{clip(item)} (mean, 95% interval)")
        ax.legend(fontsize=8, loc="upper center", ncol=n_rounds, frameon=False)
        fig.tight_layout()
        paths.append(folder / f"rating_{item}.png")
        save(fig, paths[-1], out=out)
    return paths
