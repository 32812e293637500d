"""Tables, files and the figure of a plan (:func:`lrfcal.decisions.plan.plan`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from lrfcal.decisions.plan import ZERO_SE, within_mc_error
from lrfcal.decisions.target import ALPHA_SOURCES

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
    "within_mc_error",
    "alpha",
    "alpha_per_km_stated",
)

#: The printed and plotted value of a score within Monte Carlo error of 0.
ZERO = "≈ 0"


def plan_table(ds: xr.Dataset):
    """One row per candidate, best first (a pandas DataFrame)."""
    import pandas as pd

    df = pd.DataFrame({c: ds[c].values for c in COLUMNS if c in ds})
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
    zero = within_mc_error(df["score"].values, df["score_se"].values)
    eig_zero = within_mc_error(df["eig"].values, df["eig_se"].values)
    lines = [
        f"target: {a['target']}; score: {a['score']} ({knobs} of {a['posterior_draws']} draws)",
        f"{'rank':>4}  {'candidate':<28} {'score':>11} {'± se':>10} "
        + (f"{'shrink':>8} " if var else "")
        + f"{'EIG nats':>9}  {'α from':<10}  description",
    ]
    for i, r in df.iterrows():
        score = f"{ZERO:>11}" if zero[i] else f"{r['score']:11.4g}"
        shrink = f"{ZERO:>8} " if zero[i] else f"{r['var_reduction_fraction']:8.2%} "
        eig = f"{ZERO:>9}" if eig_zero[i] else f"{r['eig']:9.4f}"
        lines.append(
            f"{int(r['rank']):4d}  {str(r['name'])[:28]:<28} {score} {r['score_se']:10.2g} "
            + (shrink if var else "")
            + f"{eig}  {str(r.get('alpha', '')):<10}  {r['description']}"
        )
    if var:
        lines.append("shrink: expected fraction of the target's posterior variance removed")
    if zero.any() or eig_zero.any():
        lines.append(
            f"{ZERO} (within MC error): the estimate is at most {ZERO_SE:g} s.e. above 0 (it "
            "cannot be negative; --out keeps the raw estimate and its s.e.)"
        )
    used = [w for w in ALPHA_SOURCES if w in set(df.get("alpha", ()))]
    if used and used != ["calibrated"]:
        lines.append("α from: " + "; ".join(f"{w}: {ALPHA_SOURCES[w]}" for w in used))
    return "\n".join(lines)


def write_plan(ds: xr.Dataset, path: str | Path) -> Path:
    """``.nc``: the Dataset; ``.csv``: the ranked table after one ``# lrfcal plan:``
    comment line (read it with ``pandas.read_csv(f, comment="#")``). Atomic."""
    from lrfcal._io import atomic_netcdf, atomic_text

    path = Path(path)
    if path.suffix.lower() == ".nc":
        return atomic_netcdf(path, ds)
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
    zero = within_mc_error(df["score"].values, df["score_se"].values)
    vals = np.where(zero, 0.0, vals)  # a score that cannot be negative: no negative bar
    fig = Figure(figsize=(7.5, 0.9 + 0.32 * len(df)), layout="constrained")
    ax = fig.add_subplot()
    y = np.arange(len(df))[::-1]
    ax.barh(y, vals, xerr=2 * se if np.any(se > 0) else None, color="C0", capsize=2)
    ax.set_yticks(y, [f"{int(r)}. {n}" for r, n in zip(df["rank"], df["name"], strict=True)])
    ax.axvline(0, color="k", lw=0.8)
    for yi in y[zero]:
        ax.annotate(f"{ZERO} (within MC error)", (0, yi), xytext=(4, 0), va="center",
                    textcoords="offset points", fontsize=7)  # fmt: skip
    what = "expected variance reduction [%]" if var else "expected information gain [nats]"
    ax.set_xlabel(what)
    ax.set_title(f"lrfcal plan: {ds.attrs['target']} ({ds.attrs['method']})", fontsize=10)
    return fig
