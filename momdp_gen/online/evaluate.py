"""`momdp-run evaluate`: policies of any solver run on the true model, many episodes at
once (`batch`), on common random numbers, with their mean returns, 95% intervals and
paired differences, and each policy's exact value where it is known.

What the figures mean: an episode's discounted return is sum over t < H of
discount^t r_t, the first reward counted in full (as APPL's pomdpeval and pomdpsim
count it), H the step limit; its expectation is the policy's H-step value, which is
below its value (the solver's bound) by discount^H times the expected value at the
belief reached at step H. `exact_steps` is that H-step value, computed exactly where
the beliefs the policy reaches are finitely many; `exact` the value itself."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..belief import TINY
from ..fsc import evaluate as fsc_evaluate
from ..model import distinct
from .batch import Beliefs, TrueModel, absorbing, check_size, forward_many, run

CHUNK = 10_000  # episodes per chunk: a chunk is the unit of work, of the stream and of progress
EXACT_ROWS = 2000  # reachable beliefs up to this are evaluated exactly (RockSample_7_8: 740)
DENSE_EXACT = 600  # (belief, y) pairs up to this are solved as one dense system (Tiger: a few dozen)
Z = 1.96


def chunks(episodes: int, size: int = CHUNK) -> list[tuple[int, int]]:
    """(chunk number, episodes in it): fixed by the number of episodes alone, so the
    results do not depend on how many workers run them."""
    return [(k, min(size, episodes - k * size)) for k in range(math.ceil(episodes / size))]


def interval(v: np.ndarray) -> tuple[float, float, float]:
    """Mean and normal 95% interval of a sample."""
    n = len(v)
    mean = float(np.mean(v)) if n else float("nan")
    half = Z * float(np.std(v, ddof=1)) / math.sqrt(n) if n > 1 else float("inf")
    return mean, mean - half, mean + half


_cache: dict = {}


def _prepared(model, policy, lookahead):
    """The belief table and the true model of (model, policy), kept for the chunks that
    follow in this process (a Dask worker gets the same scattered objects each time)."""
    key = (id(model), id(policy), lookahead)
    got = _cache.get(key)
    if got is None or got[0] is not model or got[1] is not policy:
        if len(_cache) > 8:
            _cache.clear()
        got = _cache[key] = (model, policy, Beliefs(model, policy, lookahead), TrueModel(model))
    return got[2], got[3]


def warm(model, policy, lookahead) -> Beliefs | None:
    """The belief table a local run of (model, policy) has filled, if there was one."""
    got = _cache.get((id(model), id(policy), lookahead))
    return got[2] if got is not None and got[0] is model and got[1] is policy else None


def run_job(model, policy, lookahead: bool, seed: int, chunk: int, episodes: int, steps: int,
            stop_x=None, start=None, count=None, should_stop=None) -> dict:
    """One chunk of one policy (a Dask task, or a local call): its episodes' arrays."""
    t0 = time.process_time()
    beliefs, truth = _prepared(model, policy, lookahead)
    ep = run(model, beliefs, truth, episodes, steps, seed, chunk=chunk, start=start, stop_x=stop_x, count=count,
             should_stop=should_stop)
    return {"episodes": ep, "seconds": time.process_time() - t0, "complete": ep.steps_done == steps,
            "reentered": beliefs.reentered}


@dataclass
class Result:
    """One policy's episodes (their discounted returns, the same at the belief, the
    undiscounted returns, lengths and ends, in episode order), its CPU seconds and its
    exact values where known."""

    policy: str
    episodes: int
    steps: int
    discounted: np.ndarray
    believed: np.ndarray
    total: np.ndarray
    length: np.ndarray
    ended: np.ndarray
    seconds: float
    exact: float | None = None
    exact_steps: float | None = None
    exact_from: str = ""
    extra: dict = field(default_factory=dict)

    def as_dict(self, absorbing: bool) -> dict:
        mean, lo, hi = interval(self.discounted)
        bm, blo, bhi = interval(self.believed)
        out = {"policy": self.policy, "episodes": self.episodes, "steps": self.steps,
               "mean": mean, "ci_low": lo, "ci_high": hi,
               "belief_mean": bm, "belief_ci_low": blo, "belief_ci_high": bhi,
               "undiscounted": float(np.mean(self.total)), "length": float(np.mean(self.length)),
               "absorbed": float(np.mean(self.ended)) if absorbing else None,
               "seconds": round(self.seconds, 3)}
        out.update(exact=self.exact, exact_steps=self.exact_steps, exact_from=self.exact_from or None)
        out.update(self.extra)
        return {k: _finite(v) for k, v in out.items()}


def _finite(v):
    """JSON has no infinity: an interval of one episode has no width to give (None)."""
    return None if isinstance(v, float) and not math.isfinite(v) else v


def paired(results: list[Result]) -> list[dict]:
    """Per pair of policies (i < j), the mean paired difference j - i of the episodes'
    discounted returns (the same starts, the same stream) and its 95% interval, and the
    same for the returns at the belief."""
    out = []
    for i in range(len(results)):
        for j in range(i + 1, len(results)):
            a, b = results[i], results[j]
            d, lo, hi = interval(b.discounted - a.discounted)
            bd, blo, bhi = interval(b.believed - a.believed)
            out.append({"first": a.policy, "second": b.policy, "difference": d, "ci_low": lo, "ci_high": hi,
                        "belief_difference": bd, "belief_ci_low": blo, "belief_ci_high": bhi})
    return out


def evaluate(model, policies: list, names: list[str], episodes: int, steps: int, seed: int = 0,
             lookahead: bool = False, stop_x=None, start=None, count=None, chunk_size: int = CHUNK,
             mapper=None, progress=None, stop=None) -> tuple[list[Result], bool]:
    """Every policy on the same chunks of the same stream. `mapper(jobs)` runs job dicts
    (run_job's keyword arguments but the model and the policy, given by `policy`'s index)
    and yields (job, result) as they finish (default: here, in order); `progress()` is
    called per chunk and policy done; `stop` is true once the run should end. Returns the
    results and whether every episode was run (False: partial, the chunks finished)."""
    check_size(model, episodes, steps, len(policies), chunk_size)
    for p in policies:
        p.check_against(model)
    jobs = [{"policy": k, "seed": seed, "chunk": c, "episodes": n, "steps": steps, "lookahead": lookahead,
             "stop_x": stop_x, "start": start, "count": count}
            for c, n in chunks(episodes, chunk_size) for k in range(len(policies))]
    got: dict = {}
    seconds = [0.0] * len(policies)
    reentered = [0] * len(policies)
    if mapper is None:
        def mapper(todo):
            for job in todo:
                if stop:
                    return
                args = {k: v for k, v in job.items() if k != "policy"}
                yield job, run_job(model, policies[job["policy"]], should_stop=lambda: bool(stop), **args)
    for job, res in mapper(jobs):
        if not res["complete"]:
            continue
        got[(job["chunk"], job["policy"])] = res["episodes"]
        seconds[job["policy"]] += res["seconds"]
        reentered[job["policy"]] = max(reentered[job["policy"]], res["reentered"])
        if progress is not None:
            progress()
        if stop:
            break
    done = [c for c, _ in chunks(episodes, chunk_size) if all((c, k) in got for k in range(len(policies)))]
    results = []
    for k, name in enumerate(names):
        parts = [got[(c, k)] for c in done]
        cat = (lambda f, dt=float: np.concatenate([getattr(p, f) for p in parts]) if parts  # noqa: E731
               else np.zeros(0, dt))
        extra = {"reentered": reentered[k]} if policies[k].controller is not None else {}
        results.append(Result(name, sum(len(p.discounted) for p in parts), steps, cat("discounted"),
                              cat("believed"), cat("total"), cat("length", np.int64), cat("ended", bool),
                              seconds[k], extra=extra))
    return results, len(done) == len(chunks(episodes, chunk_size))


# --- exact values ---------------------------------------------------------------
def exact_values(model, policy, lookahead: bool, steps: int, stop_x=None, max_rows: int = EXACT_ROWS,
                 beliefs: Beliefs | None = None):
    """(value, H-step value, how) of the policy as the Executor runs it, from the initial
    belief: a pomdp-solve controller's by fsc's policy evaluation (its H-step value is
    then not computed); otherwise by closing the set of beliefs it reaches (the belief
    table of `batch`) and solving over (belief, y). None where the beliefs the policy
    reaches pass max_rows (they need not be finitely many). `beliefs`: a table the
    simulation has filled already (`warm`), whose rows need not be computed again."""
    if policy.controller is not None and not lookahead:
        values, leak = fsc_evaluate(model, policy.controller)
        if values is None:
            return None, None, ""
        b0 = model.initial.ravel()
        how = "the controller's policy evaluation"
        if leak is not None and float(leak[policy.controller.start] @ b0) > 0:
            how += " (observations without a successor counted as 0)"
        return float(values[policy.controller.start] @ b0), None, how
    beliefs = beliefs or Beliefs(model, policy, lookahead)
    table = _close(model, beliefs, max_rows)
    if table is None:
        return None, None, ""
    R, rows, cols, ws = table
    n, g = R.size, model.discount
    R = R.ravel()
    if stop_x is not None:  # a stop state ends the episode once its reward is counted
        ends = np.isin(beliefs.xs[:len(R) // model.n_y], list(stop_x))
        keep = ~np.repeat(ends, model.n_y)[rows]
        rows, cols, ws = rows[keep], cols[keep], ws[keep]

    if n <= DENSE_EXACT:  # small: one dense solve instead of hundreds of sweeps
        P = np.zeros((n, n))
        np.add.at(P, (rows, cols), ws)

        def backup(V):
            return R + g * (P @ V)
    else:
        def backup(V):
            return R + g * np.bincount(rows, weights=ws * V[cols], minlength=n)
    V = np.zeros(n)
    for _ in range(steps):
        V = backup(V)
    at_steps = _at_start(model, beliefs, V)
    value = None
    if g < 1 and n <= DENSE_EXACT:
        value = _at_start(model, beliefs, np.linalg.solve(np.eye(n) - g * P, R))
    elif g < 1:
        W = np.zeros(n)
        for _ in range(int(np.log(1e-13) / np.log(g)) + 10 if g > 0 else 1):
            W2 = backup(W)
            settled = np.max(np.abs(W2 - W)) <= 1e-11 * max(1.0, np.max(np.abs(W2)))
            W = W2
            if settled:
                break
        value = _at_start(model, beliefs, W)
    return value, at_steps, "the reachable beliefs, solved exactly"


def _at_start(model, beliefs, V) -> float:
    px, n_y = model.initial.sum(axis=1), model.n_y
    return float(sum(px[x] * (V[r * n_y:(r + 1) * n_y] @ beliefs.B[r]) for x, r in beliefs.root_rows.items()))


def _close(model, beliefs: Beliefs, max_rows: int):
    """Every belief row reachable from the start: R(a, x, .) per row, and the links
    (row, y) -> (child, y') with their weights T O, as flat indices; None beyond max_rows.
    Level by level: the rows of a level that share (a, x) are moved through each branch
    at once, and all their children found in one call, as the simulation finds them."""
    n_y, n_x = model.n_y, model.n_x
    for x in np.flatnonzero(model.initial.sum(axis=1) > 0):
        beliefs.root(int(x))
    rows, cols, ws = [], [], []
    done = 0
    while done < beliefs.n:
        if beliefs.n > max_rows:
            return None
        level = np.arange(done, beliefs.n)
        done = beliefs.n
        keys = beliefs.act[level] * n_x + beliefs.xs[level]
        links = []  # (the level's rows that reach the branch, the branch)
        for key in distinct(keys):
            grp = level[keys == key]
            for br in beliefs.dyn.branches(*divmod(int(key), n_x)):
                live = grp[forward_many(br, beliefs.B[grp]).sum(axis=1) > TINY]
                if len(live):
                    links.append((live, br))
        if not links:
            continue
        live = np.concatenate([lv for lv, _ in links])
        x2s = np.concatenate([np.full(len(lv), br.x2) for lv, br in links])
        os_ = np.concatenate([np.full(len(lv), br.o) for lv, br in links])
        kids = np.empty(len(live), dtype=np.int64)
        for k in range(0, len(live), max_rows):  # in pieces: the new rows stay within the bound
            kids[k:k + max_rows] = beliefs.next_rows(live[k:k + max_rows], x2s[k:k + max_rows], os_[k:k + max_rows])
            if beliefs.n > max_rows:
                return None
        at = 0
        for lv, br in links:
            c = kids[at:at + len(lv)]
            at += len(lv)
            if br.m is not None:
                ys, y2s = np.nonzero(br.m)
                w = br.m[ys, y2s]
            else:
                ys, y2s, w = br.ys, br.y2s, br.w
            rows.append((lv[:, None] * n_y + ys).ravel()), cols.append((c[:, None] * n_y + y2s).ravel())
            ws.append(np.tile(w, len(lv)))
    n = beliefs.n
    cat = (lambda v, dt: np.concatenate(v).astype(dt) if v else np.zeros(0, dt))  # noqa: E731
    R = model.reward[beliefs.act[:n], beliefs.xs[:n]]
    return R, cat(rows, np.int64), cat(cols, np.int64), cat(ws, np.float64)


def labels(paths) -> list[str]:
    """Each policy's name in the tables: its file name, or the path as given where two
    policies share a file name."""
    from pathlib import Path
    names = [Path(p).name for p in paths]
    return [n if names.count(n) == 1 else str(p) for n, p in zip(names, paths)]


def rows_of(results: list[Result], absorbing: bool) -> list[dict]:
    """One dict per policy (`--json`'s objects): its figures and its paired differences
    with every other policy (this one minus the other), on the same episodes."""
    rows = [r.as_dict(absorbing) for r in results]
    for row, r in zip(rows, results):
        row["paired"] = []
        for other in results:
            if other is r:
                continue
            d, lo, hi = interval(r.discounted - other.discounted)
            bd, blo, bhi = interval(r.believed - other.believed)
            row["paired"].append({k: _finite(v) for k, v in {
                "with": other.policy, "difference": d, "ci_low": lo, "ci_high": hi,
                "belief_difference": bd, "belief_ci_low": blo, "belief_ci_high": bhi}.items()})
    return rows


def _num(v, w=9, p=4) -> str:
    return f"{'-':>{w}}" if v is None else f"{v:>{w}.{p}f}"


def _ci(lo, hi) -> str:
    return "-" if lo is None or hi is None else "(%.4f, %.4f)" % (lo, hi)


def text(rows: list[dict], pairs: list[dict], head: str) -> str:
    """The side-by-side table, then the paired differences."""
    w = max([6] + [len(r["policy"]) for r in rows])
    lines = [head,
             f"{'policy':<{w}} {'mean':>9} {'95% interval':>20} {'at belief':>9} {'95% interval':>20} "
             f"{'undisc.':>9} {'length':>7} {'absorbed':>8} {'exact':>9} {'exact(H)':>9} {'seconds':>7}"]
    for r in rows:
        ab = "-" if r["absorbed"] is None else f"{r['absorbed']:.3f}"
        lines.append(f"{r['policy']:<{w}} {r['mean']:>9.4f} {_ci(r['ci_low'], r['ci_high']):>20} "
                     f"{r['belief_mean']:>9.4f} {_ci(r['belief_ci_low'], r['belief_ci_high']):>20} "
                     f"{r['undiscounted']:>9.3f} {r['length']:>7.2f} {ab:>8} {_num(r.get('exact'))} "
                     f"{_num(r.get('exact_steps'))} {r['seconds']:>7.2f}")
    if pairs:
        w2 = max([6] + [len(p["second"]) + len(p["first"]) + 3 for p in pairs])
        lines += ["", "paired differences (the same starts and random stream):",
                  f"{'second - first':<{w2}} {'mean':>9} {'95% interval':>20} {'at belief':>9} {'95% interval':>20}"]
        for p in pairs:
            lines.append(f"{p['second'] + ' - ' + p['first']:<{w2}} {p['difference']:>9.4f} "
                         f"{_ci(_finite(p['ci_low']), _finite(p['ci_high'])):>20} {p['belief_difference']:>9.4f} "
                         f"{_ci(_finite(p['belief_ci_low']), _finite(p['belief_ci_high'])):>20}")
    return "\n".join(lines)


CSV_COLUMNS = ("policy", "episodes", "steps", "mean", "ci_low", "ci_high", "belief_mean", "belief_ci_low",
               "belief_ci_high", "undiscounted", "length", "absorbed", "exact", "exact_steps",
               "vs_first", "vs_first_ci_low", "vs_first_ci_high")


def csv_text(rows: list[dict]) -> str:
    """`--csv`: one row per policy, its difference with the first policy beside it (no
    times, so that the same run gives the same bytes)."""
    import pandas as pd

    from ..runtime.csvsafe import to_csv
    table = []
    for k, r in enumerate(rows):
        vs = r["paired"][0] if k and r["paired"] else None
        table.append({**{c: r.get(c) for c in CSV_COLUMNS[:14]},
                      "vs_first": vs and vs["difference"], "vs_first_ci_low": vs and vs["ci_low"],
                      "vs_first_ci_high": vs and vs["ci_high"]})
    return to_csv(pd.DataFrame(table, columns=list(CSV_COLUMNS)), index=False, lineterminator="\n",
                  float_format="%.10g")


def ends(model) -> tuple[list | None, bool]:
    """(stop states, whether the share of ended episodes means anything): a task's goals
    end an episode once their reward is counted; any model's absorbing states end it."""
    if model.task is not None:
        return sorted(model.terminal_states()), True
    return None, bool(absorbing(model).any())


def on_cluster(cluster, model, policies):
    """A mapper for `evaluate` on the sweep's Dask path (`sweep.run.jobs`): the model and
    the policies scattered once, each chunk a task."""
    shared_model = cluster.scatter(model)
    shared = [cluster.scatter(p) for p in policies]

    def mapper(todo):
        calls = [((shared_model, shared[j["policy"]]), {k: v for k, v in j.items() if k != "policy"})
                 for j in todo]
        for i, res in cluster.map(run_job, calls):
            yield todo[i], res
    return mapper
