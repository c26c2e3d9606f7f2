"""A metric of a sweep against one key, one line per value of another (`sweep-plot`)."""
from __future__ import annotations

from pathlib import Path

from ..errors import MomdpError
from ..runtime import csvsafe
from .plan import COLUMNS, DONE

LABELS = {"lb": "lower bound at the initial belief", "ub": "upper bound at the initial belief",
          "goal1": "P(goal 1), over the prior", "verbal": "expected verbal actions, over the prior",
          "seconds": "seconds per point (generate, solve, evaluate)"}
EXTENSIONS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}


def read_results(results_dir):
    import pandas as pd
    f = Path(results_dir) / "results.csv"
    if not f.is_file():
        raise MomdpError(f"{results_dir}: no results.csv (run `momdp-gen sweep` first)")
    try:
        df = pd.read_csv(f, keep_default_na=False, na_values=[""])
        df = df.map(csvsafe.unescape)  # what the sweep's writer escaped (runtime.csvsafe)
        df.columns = [csvsafe.unescape(c) for c in df.columns]
    except (ValueError, pd.errors.ParserError) as err:
        raise MomdpError(f"{f}: not a results table ({err})") from None
    missing = [c for c in ("hash", "status") if c not in df.columns]
    if missing:
        raise MomdpError(f"{f}: not a sweep's results table (no {missing[0]!r} column)")
    return df


def swept_keys(df) -> list[str]:
    return list(df.columns[:list(df.columns).index("hash")])


def plot(results_dir, x: str, y: str, output, by: str | None = None, where=(), fmt: str | None = None) -> dict:
    """Draw y against x for the solved points, a line per value of `by` (and of any other
    swept key that still varies, so no line mixes two settings); `where` keeps rows
    whose KEY equals VALUE. Returns what was drawn."""
    import pandas as pd

    from ..runtime import outputs, plots
    fmt = fmt or outputs.format_for(output, None, EXTENSIONS, text=("svg",), default="svg", option=None)
    outputs.check([output], [Path(results_dir) / "results.csv"])
    df = read_results(results_dir)
    keys = swept_keys(df)
    known = keys + [c for c in COLUMNS if c in df.columns]
    for opt, col in (("--x", x), ("--y", y), ("--by", by)):
        if col is not None and col not in df.columns:
            raise MomdpError(f"{opt} {col!r}: no such column (columns: {', '.join(known)})")
    for item in where:
        if "=" not in item:
            raise MomdpError(f"--where {item!r}: expected KEY=VALUE")
        key, value = (s.strip() for s in item.split("=", 1))
        if key not in df.columns:
            raise MomdpError(f"--where {key!r}: no such column (columns: {', '.join(known)})")
        sel = df[key].astype(str) == value
        if not sel.any() and pd.api.types.is_numeric_dtype(df[key]):
            try:
                sel = df[key] == float(value)
            except ValueError:
                pass
        df = df[sel]
    if not pd.api.types.is_numeric_dtype(df[y]):
        raise MomdpError(f"--y {y!r}: not a number column")
    df = df[df["status"].isin(DONE) & df[y].notna()]
    if df.empty:
        raise MomdpError(f"{results_dir}: no solved points to plot (after --where)" if where else
                         f"{results_dir}: no solved points to plot")
    fixed = {x, by} | {i.split("=", 1)[0].strip() for i in where}
    split = [k for k in keys if k not in fixed and df[k].nunique() > 1]
    groups = ([by] if by else []) + split
    numeric = pd.api.types.is_numeric_dtype(df[x])
    ticks = list(dict.fromkeys(df[x].astype(str))) if not numeric else None
    plt = plots.pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    lines = 0
    for name, part in (df.groupby(groups, sort=False) if groups else [((), df)]):
        name = name if isinstance(name, tuple) else (name,)
        part = part.sort_values(x) if numeric else part
        xs = part[x] if numeric else [ticks.index(v) for v in part[x].astype(str)]
        label = ", ".join(f"{k}={v}" for k, v in zip(groups, name)) or None
        # markers shrink and styles change from line to line, so that lines on top of
        # each other (two variants that act alike) still show
        ax.plot(xs, part[y], marker="osD^vPX"[lines % 7], markersize=max(9 - 1.2 * lines, 3.5),
                linestyle=("-", "--", ":", "-.")[lines % 4], label=label)
        lines += 1
    if not numeric:
        ax.set_xticks(range(len(ticks)), [plots.clip(t) for t in ticks],
                      rotation=20 if max(map(len, ticks)) > 8 else 0)
        ax.margins(x=0.1)
    ax.set_xlabel(x)
    ax.set_ylabel(LABELS.get(y, y))
    ax.set_title(f"{y} against {x}" + (f", one line per {', '.join(groups)}" if groups else ""), fontsize=10)
    ax.grid(alpha=0.3)
    if groups:
        ax.legend(fontsize=8, title=None)
    fig.tight_layout()
    plots.save(fig, output, fmt)
    return {"lines": lines, "points": len(df), "split": split}
