"""Tables, files and the figure of a plan (:func:`lrfcal.decisions.plan.plan`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["plan_table", "format_plan", "write_plan", "plot_plan"]

COLUMNS = (
    "rank",
    "name",
    "row",
    "description",
    "score",
    "score_se",
    "var_reduction_fraction",
    "var_before",
    "var_after",
    "eig",
    "eig_se",
)


def plan_table(ds: xr.Dataset):
    """One row per candidate, best first (a pandas DataFrame)."""
    import pandas as pd

    df = pd.DataFrame({c: ds[c].values for c in COLUMNS})
    return df.sort_values("rank", kind="stable").reset_index(drop=True)


def format_plan(ds: xr.Dataset, top: int | None = None) -> str:
    """The ranked table as text (``top``: the best K only)."""
    a = ds.attrs
    df = plan_table(ds)
    if top is not None:
        df = df.head(top)
    var = np.isfinite(df["var_reduction_fraction"]).any()
    knobs = f"{a['method']}, {a['inner_draws']} inner"
    if a["method"] == "nmc":
        knobs += f" x {a['outer_draws']} outer"
    lines = [
        f"target: {a['target']}; score: {a['score']} ({knobs} of {a['posterior_draws']} draws)",
        f"{'rank':>4}  {'candidate':<28} {'score':>11} {'± se':>10} "
        + (f"{'shrink':>8} " if var else "")
        + f"{'EIG nats':>9}  description",
    ]
    for _, r in df.iterrows():
        lines.append(
            f"{int(r['rank']):4d}  {str(r['name'])[:28]:<28} {r['score']:11.4g} "
            f"{r['score_se']:10.2g} "
            + (f"{r['var_reduction_fraction']:8.2%} " if var else "")
            + f"{r['eig']:9.4f}  {r['description']}"
        )
    if var:
        lines.append("shrink: expected fraction of the target's posterior variance removed")
    return "\n".join(lines)


def write_plan(ds: xr.Dataset, path: str | Path) -> Path:
    """``.nc``: the Dataset; ``.csv``: the ranked table after one ``# lrfcal plan:``
    comment line (read it with ``pandas.read_csv(f, comment="#")``). Atomic."""
    from lrfcal._io import atomic_text, atomic_write

    path = Path(path)
    if path.suffix.lower() == ".nc":
        return atomic_write(path, lambda tmp: ds.to_netcdf(tmp))
    a = ds.attrs
    head = (
        f"# lrfcal plan: target {a['target']!r}; score {a['score']}; method {a['method']}; "
        f"inner_draws {a['inner_draws']}; outer_draws {a['outer_draws']}; candidates "
        f"{a['candidates_path']}; posterior {a.get('posterior_path', '')}; scene "
        f"{a.get('scene_name', '')} sha256 {a.get('scene_sha256', '')}\n"
    )
    return atomic_text(path, head + plan_table(ds).to_csv(index=False))


def plot_plan(ds: xr.Dataset, top: int | None = None):
    """Ranked horizontal bar chart of the score (with ±2 se bars where nested MC gave
    one); returns a matplotlib Figure."""
    from matplotlib.figure import Figure

    df = plan_table(ds)
    if top is not None:
        df = df.head(top)
    var = np.isfinite(df["var_reduction_fraction"]).any()
    vals = df["var_reduction_fraction"].values * 100 if var else df["score"].values
    se = df["score_se"].values
    if var:
        se = se / ds["var_before"].values[0] * 100
    fig = Figure(figsize=(7.5, 0.9 + 0.32 * len(df)), layout="constrained")
    ax = fig.add_subplot()
    y = np.arange(len(df))[::-1]
    ax.barh(y, vals, xerr=2 * se if np.any(se > 0) else None, color="C0", capsize=2)
    ax.set_yticks(y, [f"{int(r)}. {n}" for r, n in zip(df["rank"], df["name"], strict=True)])
    ax.axvline(0, color="k", lw=0.8)
    what = "expected variance reduction [%]" if var else "expected information gain [nats]"
    ax.set_xlabel(what)
    ax.set_title(f"lrfcal plan: {ds.attrs['target']} ({ds.attrs['method']})", fontsize=10)
    return fig
