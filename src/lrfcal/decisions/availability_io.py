"""Availability outputs: the tidy table, the writer (netCDF/CSV) and the plot.

Nothing here computes physics: every function reads a Dataset made by
:func:`lrfcal.decisions.availability.availability` (see there for its variables).
"""

from __future__ import annotations

from pathlib import Path

import xarray as xr

from lrfcal._io import atomic_netcdf
from lrfcal.forecast import ForecastError

__all__ = ["availability_table", "write_availability", "plot_availability", "format_availability"]


def availability_table(ds: xr.Dataset) -> list[dict[str, str]]:
    """One number per row: ``quantity`` (``availability``, ``availability_lo``,
    ``availability_hi``, ``availability_mc_se`` at ``range_m``;
    ``range_at_availability_m`` at ``level`` and ``quantile``), ``value``."""
    a = 0.5 * (1.0 - float(ds.attrs["credibility"]))
    rows = []

    def add(quantity, value, range_m="", level="", quantile=""):
        fmt = lambda x: "" if x == "" else f"{float(x):.10g}"  # noqa: E731
        rows.append(
            {
                "quantity": quantity,
                "range_m": fmt(range_m),
                "level": fmt(level),
                "quantile": fmt(quantile),
                "value": fmt(value),
            }
        )

    for name, q in (
        ("availability", ""),
        ("availability_lo", a),
        ("availability_hi", 1.0 - a),
        ("availability_mc_se", ""),
    ):
        for r, v in zip(ds.range_m.values, ds[name].values, strict=True):
            add(name, v, range_m=r, quantile=q)
    qv = ds["range_at_availability_quantiles"]
    for lev in ds.level.values:
        for q in ds["quantile"].values:
            add("range_at_availability_m", qv.sel(level=lev, quantile=q), level=lev, quantile=q)
    return rows


def format_availability(ds: xr.Dataset) -> str:
    """A text summary: range reached at each availability, and A(R) at a few ranges."""
    c = f"{float(ds.attrs['credibility']):.0%}"
    what = "R_max" if ds.attrs["quantity"] == "max_range" else f"R(P_d={ds.attrs['p']:g})"
    lines = [
        f"availability over {ds.attrs['conditions']} conditions of {ds.attrs['climatology']}"
        f" ({ds.attrs['zero_weight_conditions']} with weight 0), {ds.attrs['draws']} draws,"
        f" quantity {what}",
    ]
    head = "  ".join(f"{q:>8.0%}" for q in ds["quantile"].values)
    lines.append(f"range reached with availability a [m]   {head}")
    for lev in ds.level.values:
        vals = ds["range_at_availability_quantiles"].sel(level=lev).values
        lines.append(f"  a = {lev:<6g}{'':27}" + "  ".join(f"{v:8.0f}" for v in vals))
    if ds.attrs.get("method", "histogram") == "histogram":
        err = ds.attrs["range_at_availability_rel_error_max"]
        lines.append(f"(histogram error <= {err:.2%})")
    else:
        lines.append(f"({ds.attrs['method']}: exact to the solver)")
    lines.append(f"\nA(R) mean [{c} band] (MC s.e.):")
    r = ds.range_m.values
    for i in sorted(set(int(x) for x in range(0, r.size, max(1, r.size // 6)))):
        lines.append(
            f"  {r[i] / 1e3:8.2f} km  {float(ds.availability[i]):.3f} "
            f"[{float(ds.availability_lo[i]):.3f}, {float(ds.availability_hi[i]):.3f}] "
            f"({float(ds.availability_mc_se[i]):.1e})"
        )
    return "\n".join(lines)


def write_availability(ds: xr.Dataset, path) -> Path:
    """Write whole or not at all: ``.nc`` (the Dataset) or ``.csv`` (the tidy table)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".nc", ".csv"):
        raise ForecastError(f"{path}: unknown output suffix {path.suffix!r} (use .csv or .nc)")
    if suffix == ".csv":
        from lrfcal.simulate import write_csv_atomic

        note = f"lrfcal availability: climatology = {ds.attrs.get('climatology')}"
        for key in ("posterior_gate", "orientation_caveat"):
            if ds.attrs.get(key):
                note += f"; {key} = {ds.attrs[key]}"
        write_csv_atomic(availability_table(ds), path, note)
        return path
    return atomic_netcdf(path, ds)


def plot_availability(ds: xr.Dataset):
    """A(R) (mean and credible band) against range, with the range at each availability."""
    import matplotlib.pyplot as plt

    from lrfcal.plots import plain_log_axis

    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    r = ds.range_m.values / 1e3
    c = f"{float(ds.attrs['credibility']):.0%}"
    ax.fill_between(r, ds.availability_lo, ds.availability_hi, alpha=0.25, lw=0, label=c)
    ax.plot(r, ds.availability, color="C0", label="posterior mean")
    for i, lev in enumerate(ds.level.values):
        med = float(ds["range_at_availability_m"].sel(level=lev).median())
        ax.axhline(lev, color="k", ls=":", lw=1)
        ax.axvline(med / 1e3, color=f"C{i + 1}", ls="--", lw=1, label=f"a = {lev:g}: {med:.0f} m")
    plain_log_axis(ax, r)
    ax.set_xlabel("range [km]")
    what = "R_max" if ds.attrs["quantity"] == "max_range" else f"R(P_d={ds.attrs['p']:g})"
    ax.set_ylabel(f"availability: share of time {what} ≥ R")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"Site availability over {ds.attrs['conditions']} conditions", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig
