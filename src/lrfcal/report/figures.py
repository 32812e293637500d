"""Figures for analysts (matplotlib). Every function returns a Figure; nothing is shown
on import, and the Agg backend is used unless the caller picked another."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import matplotlib

if "MPLBACKEND" not in os.environ:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lrfcal._io import atomic_write  # noqa: E402

__all__ = [
    "label",
    "value_label",
    "target_label",
    "number",
    "plot_fan",
    "plot_pd_bands",
    "plot_budget",
    "plot_forecast_summary",
    "plot_site_map",
    "save_figure",
    "plain_log_axis",
]


def _sweep_dims(ds, var="max_range_quantiles", skip=("quantile",)):
    return [d for d in ds[var].dims if d not in skip]


def _sweep_dim(ds):
    dims = _sweep_dims(ds)
    return dims[0] if dims else None


def _combos(ds, dims):
    """[(label, selection)] for every combination of the values of ``dims``."""
    if not dims:
        return [("", {})]
    out = []
    for combo in itertools.product(*(ds[d].values for d in dims)):
        sel = dict(zip(dims, combo, strict=True))
        out.append((", ".join(value_label(d, v) for d, v in sel.items()), sel))
    return out


# ------------------------------------------------------------------------ labels
#: Human names of the names the figures show, where the name is not its own label: the
#: calibrated parameters (lrfcal.scene.parameters), derived quantities, and the scene
#: fields with a symbol. Every other scene field is labelled from its name, whose unit
#: suffix is the unit of the scene schema (lrfcal.scene.fields; tests/report checks
#: every field against it).
NAMES: dict[str, str] = {
    "C": "C",
    "rho": "ρ",
    "cos_phi": "cos φ",
    "alpha_per_km": "α [1/km]",
    "sigma_obs": "σ_obs",
    "log_identified": "ln(C·ρ·cos φ)",
    "identified": "C·ρ·cos φ",
    "max_range_m": "R_max [m]",
    "max_range_km": "R_max [km]",
    "range_m": "range [m]",
    "range_km": "range [km]",
    "target.reflectance": "ρ",
    "reflectance": "ρ",
    "cos_incidence": "cos φ",
    "incidence_deg": "incidence φ [deg]",
    "extinction_per_km": "extinction α [1/km]",
    "nep_W": "NEP [W]",
    "nei_photons": "NEI [photons]",
    "co2_ppm": "CO₂ [ppm]",
    "threshold_factor": "threshold factor N_f",
    "operational_coefficient": "C",
}

#: Unit suffixes of field names (longest first) and the unit they name.
UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_W_m2_nm", "W/m²/nm"),
    ("_per_km", "1/km"),
    ("_per_m", "1/m"),
    ("_A_W", "A/W"),
    ("_mrad", "mrad"),
    ("_MHz", "MHz"),
    ("_kPa", "kPa"),
    ("_ppm", "ppm"),
    ("_deg", "deg"),
    ("_rad", "rad"),
    ("_km", "km"),
    ("_mm", "mm"),
    ("_nm", "nm"),
    ("_ns", "ns"),
    ("_nA", "nA"),
    ("_Hz", "Hz"),
    ("_m", "m"),
    ("_s", "s"),
    ("_W", "W"),
    ("_J", "J"),
    ("_A", "A"),
    ("_C", "°C"),
)


def label(name: str, units: bool = True) -> str:
    """The axis or legend label of a parameter, a quantity or a scene field.

    ``visibility_km`` -> ``visibility [km]``, ``receiver.aperture_diameter_mm`` ->
    ``aperture diameter [mm]``, ``log_identified`` -> ``ln(C·ρ·cos φ)``,
    ``alpha_per_km[haze]`` -> ``α (haze) [1/km]``, ``receiver.efficiency`` ->
    ``receiver efficiency``. ``units=False`` leaves the ``[unit]`` off.
    """
    name = str(name)
    if name.endswith("]") and "[" in name:  # a per-group parameter: alpha_per_km[haze]
        base, _, group = name[:-1].partition("[")
        stem, unit = _split_unit(label(base))
        out = f"{stem} ({group})" + (f" [{unit}]" if unit else "")
    elif name in NAMES:
        out = NAMES[name]
    elif "." in name:
        section, _, key = name.rpartition(".")
        if key in NAMES:
            out = NAMES[key]
        elif "_" not in key:  # one word (efficiency, reflectance): name its table too
            out = f"{section.rpartition('.')[2]} {key}"
        else:
            out = label(key)
    else:
        out = name.replace("_", " ")
        for suffix, unit in UNIT_SUFFIXES:
            if name.endswith(suffix) and len(name) > len(suffix):
                out = f"{name[: -len(suffix)].replace('_', ' ')} [{unit}]"
                break
    return out if units else _split_unit(out)[0]


def _split_unit(text: str) -> tuple[str, str]:
    """``"visibility [km]"`` -> ``("visibility", "km")``; no unit: ``(text, "")``."""
    if text.endswith("]") and " [" in text:
        stem, _, unit = text[:-1].rpartition(" [")
        return stem, unit
    return text, ""


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def number(v: float, digits: int = 3) -> str:
    """A number for a label: ``3``, ``0.25``, ``4500``; ``3.37×10⁶`` outside 10⁻³..10⁵."""
    if v == 0 or not np.isfinite(v) or 1e-3 <= abs(v) < 1e5:
        return f"{float(f'{v:.{digits}g}'):g}"
    m, e = f"{v:.{digits - 1}e}".split("e")
    m = m.rstrip("0").rstrip(".")
    power = f"10{str(int(e)).translate(_SUPERSCRIPT)}"
    return power if m == "1" else f"{m}×{power}"


def value_label(name: str, value) -> str:
    """``visibility_km``, 3 -> ``visibility = 3 km`` (a legend entry of one condition)."""
    stem, unit = _split_unit(label(name))
    try:
        text = number(float(value))
    except (TypeError, ValueError):
        text = str(value)
    unit = {"deg": "°", "1": ""}.get(unit, unit)
    sep = "" if unit == "°" else " "
    return f"{stem} = {text}{sep + unit if unit else ''}"


def target_label(text: str) -> str:
    """A plan target (``rmax:visibility_km=10``, ``r_pd:0.9,condition=haze``, ``eig``)
    in words: ``ln R_max at visibility = 10 km``."""
    head, _, rest = str(text).partition(":")
    items = [i.strip() for i in rest.split(",") if i.strip()]
    if head == "eig":
        return "information gain on the parameters"
    if head == "r_pd" and items and "=" not in items[0]:
        what, items = f"ln R(P_d = {items[0]})", items[1:]
    else:
        what = {"rmax": "ln R_max", "r_pd": "ln R(P_d)"}.get(head, head)
    where = []
    for item in items:
        k, _, v = item.partition("=")
        try:
            where.append(value_label(k.strip(), float(v)))
        except ValueError:
            where.append(f"{k.strip()} {v.strip()}")
    return what + (" at " + ", ".join(where) if where else "")


def _tick(v: float, _pos=None, plain: bool = True) -> str:
    """A log-axis tick: a plain number (3, 20, 0.5) where ``plain``, else m×10ⁿ."""
    if v == 0 or (plain and 1e-3 <= abs(v) < 1e5):
        return f"{v:g}"
    m, e = f"{v:.0e}".split("e")
    return f"$10^{{{int(e)}}}$" if m == "1" else f"${m}\\times10^{{{int(e)}}}$"


def plain_log_axis(ax, x, axis: str = "x") -> None:
    """A log axis labelled with plain numbers (3, 5, 10, 20; not 3×10⁰), or with m×10ⁿ
    throughout where a value is below 10⁻³ or from 10⁵ on: ticks at the swept values
    when there are few of them, else at 1-2-5 steps (powers of ten only over more than
    three decades, 1-1.5-2-3-5-7 within one). ``axis``: ``"x"`` or ``"y"``."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    x = np.asarray(x, float)
    x = x[np.isfinite(x) & (x > 0)]
    which = ax.xaxis if axis == "x" else ax.yaxis
    (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
    decades = float(np.log10(x.max() / x.min())) if x.size else 0.0
    if 0 < x.size <= 8 and np.unique(x).size == x.size:
        which.set_ticks(x)
    else:
        subs = (1.0,) if decades > 3 else (1.0, 2.0, 5.0) if decades > 1 else (1, 1.5, 2, 3, 5, 7)
        which.set_major_locator(LogLocator(base=10.0, subs=subs))
    # one style per axis: plain numbers only where every value has a short plain form
    plain = bool(x.size) and 1e-3 <= x.min() and x.max() < 1e5
    which.set_major_formatter(FuncFormatter(lambda v, pos: _tick(v, pos, plain)))
    which.set_minor_formatter(NullFormatter())


def _new_axes(ax, figsize):
    if ax is not None:
        return ax.figure, ax
    return plt.subplots(figsize=figsize, layout="constrained")


def _fixed_note(ds) -> str:
    """The scalar scene overrides of a forecast (``visibility = 10 km``), or ``""``."""
    fixed = [c for c in ds.coords if ds[c].ndim == 0 and c not in ("quantile",)]
    return ", ".join(value_label(c, ds[c].item()) for c in fixed)


def plot_fan(ds, ax=None):
    """Fan chart of R_max against the swept condition (probabilistic Voxtel Fig. 3).

    With no sweep (or a single swept value) it is a histogram of the draws; with two or
    more swept fields, the first is the x axis and each combination of the others gets
    its own fan. Bands: 5–95 % and 25–75 % of the posterior predictive draws."""
    fig, ax = _new_axes(ax, (6, 4))
    dims = _sweep_dims(ds)
    title = "Maximum range, posterior predictive"
    note = _fixed_note(ds)
    if not dims or ds.sizes[dims[0]] < 2:
        combos = _combos(ds, dims)
        for i, (lab, sel) in enumerate(combos):
            vals = ds["max_range_m"].sel(sel).values.ravel() / 1e3
            ax.hist(vals[np.isfinite(vals)], bins=50, color=f"C{i}", alpha=0.6, label=lab or None)
        ax.set_xlabel(label("max_range_km"))
        ax.set_ylabel("posterior draws")
        ax.set_title(title + (f"\n{note}" if note else ""), fontsize=10)
        if len(combos) > 1:
            ax.legend(fontsize=8)
        return fig
    dim, rest = dims[0], dims[1:]
    x = ds[dim].values
    combos = _combos(ds, rest)
    for i, (lab, sel) in enumerate(combos):
        draws = ds["max_range_m"].sel(sel).transpose(dim, "sample").values / 1e3
        for lo, hi, alpha in ((0.05, 0.95, 0.25), (0.25, 0.75, 0.45)):
            ax.fill_between(
                x,
                np.nanquantile(draws, lo, axis=1),
                np.nanquantile(draws, hi, axis=1),
                color=f"C{i}",
                alpha=alpha,
                lw=0,
                label=f"{lo * 100:.0f}–{hi * 100:.0f} % of draws" if i == 0 else None,
            )
        ax.plot(
            x,
            np.nanmedian(draws, axis=1),
            color=f"C{i}",
            lw=2,
            label=f"median, {lab}" if lab else "median",
        )
    if np.all(x > 0):
        plain_log_axis(ax, x)
    ax.set_xlabel(label(dim))
    ax.set_ylabel(label("max_range_km"))
    ax.set_title(title + (f"\n{note}" if note else ""), fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def plot_pd_bands(ds, ax=None, index=None):
    """P_d against range: mean and credible band (one curve per swept condition), and
    the line P_d = p of the forecast's R(P_d ≥ p).

    ``index``: plot only these positions (ints) of the list of swept conditions."""
    fig, ax = _new_axes(ax, (6, 4))
    r = ds.range_m.values / 1e3
    combos = _combos(ds, _sweep_dims(ds, "p_detect", skip=("range_m",)))
    if index is not None:
        combos = [combos[i] for i in np.atleast_1d(index)]
    c = f"{ds.attrs.get('credibility', 0.95):.0%}"
    hard = ds.attrs.get("p_detect_model") == "hard_threshold"
    for i, (lab, sel) in enumerate(combos):
        ax.fill_between(
            r,
            ds.p_detect_lo.sel(sel).values,
            ds.p_detect_hi.sel(sel).values,
            color=f"C{i}",
            alpha=0.2,
            lw=0,
        )
        ax.plot(r, ds.p_detect.sel(sel).values, color=f"C{i}", label=lab or "P_d (mean)")
    band = f"{c} Monte Carlo interval" if hard else f"{c} credible band"
    ax.fill_between([np.nan], [np.nan], [np.nan], color="0.5", alpha=0.3, lw=0, label=band)
    p = float(ds.attrs.get("p", 0.9))
    if 0.0 < p < 1.0:
        ax.axhline(p, color="k", ls=":", lw=1, label=f"P_d = {p:g}")
    ax.set_xlabel(label("range_km"))
    ax.set_ylim(-0.02, 1.02)
    note = _fixed_note(ds)
    if hard:
        ax.set_title("P(R_max ≥ R), hard threshold" + (f"\n{note}" if note else ""), fontsize=10)
        ax.set_ylabel("P_d = P(R_max ≥ R)")
    else:
        ax.set_title("Detection probability" + (f"\n{note}" if note else ""), fontsize=10)
        ax.set_ylabel("detection probability P_d")
    ax.legend(fontsize=8, loc="center right")  # P_d is 0 or 1 at the ends, banded between
    ax.grid(alpha=0.3)
    return fig


#: The budget's label of each input: the first-order Sobol index of a one-to-one
#: function of an input is that of the input, so ln(C·ρ·cos φ) is shown as C·ρ·cos φ.
_BUDGET_NAMES = {"log_identified": "identified"}


def plot_budget(ds, ax=None):
    """Bar chart of the first-order uncertainty budget of ln R_max."""
    fig, ax = _new_axes(ax, (5, 3.6))
    if "budget_first_order" in ds and ds.sizes.get("parameter", 0):
        names = [label(_BUDGET_NAMES.get(str(x), str(x)), units=False) for x in ds.parameter.values]
        vals = ds.budget_first_order.values
        bars = ax.bar(names, vals, color="C2")
        ax.bar_label(bars, fmt="%.2f", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no uncertain parameters", ha="center", va="center")
    ax.set_ylabel("first-order Sobol index of ln R_max")
    ax.set_ylim(0, 1.08)
    ax.set_title("What drives the R_max uncertainty", fontsize=10)
    return fig


def plot_forecast_summary(ds, budget: bool = True):
    """Fan chart, P_d bands and (``budget``) the uncertainty budget on one figure."""
    n = 3 if budget else 2
    fig, axes = plt.subplots(1, n, figsize=(5 * n, 4.2), layout="constrained")
    plot_fan(ds, axes[0])
    if "p_detect" in ds:
        plot_pd_bands(ds, axes[1])
    else:
        axes[1].set_axis_off()
    if budget:
        plot_budget(ds, axes[2])
    return fig


def plot_site_map(ds, level: float | None = None):
    """A site map (``lrfcal map``): the range reached at availability ``level`` (default
    the first of the map's levels), posterior median, per site. Left, where the sites
    have ``lat`` and ``lon`` coordinates: the sites at their place, coloured by it.
    Right: the sites sorted by it, each with its credible band (the map's outer range
    quantiles)."""
    q = ds["range_at_availability_quantiles"]
    lev = float(ds["level"].values[0]) if level is None else float(level)
    q = q.sel(level=lev, method="nearest")
    qs = ds["quantile"].values
    mid = q.sel(quantile=0.5, method="nearest").values / 1e3
    lo, hi = q.sel(quantile=qs.min()).values / 1e3, q.sel(quantile=qs.max()).values / 1e3
    what = f"range reached {lev:.0%} of the time [km]"
    placed = "lat" in ds.coords and "lon" in ds.coords
    fig, axes = plt.subplots(
        1, 2 if placed else 1, figsize=(10.5 if placed else 5.5, 4.2), layout="constrained"
    )
    axes = np.atleast_1d(axes)
    if placed:
        ax = axes[0]
        dots = ax.scatter(ds["lon"].values, ds["lat"].values, c=mid, cmap="viridis", s=28)
        fig.colorbar(dots, ax=ax, label=f"{what}, median")
        ax.set_xlabel("longitude [°]")
        ax.set_ylabel("latitude [°]")
        ax.set_title(f"{ds.sizes['site']} sites")
    ax = axes[-1]
    order = np.argsort(mid, kind="stable")
    rank = np.arange(1, len(order) + 1)
    band = np.vstack([mid[order] - lo[order], hi[order] - mid[order]])
    ax.errorbar(rank, mid[order], yerr=band, fmt="o", ms=3, lw=0.8, color="C0")
    ax.set_xlabel("site, sorted by the median")
    ax.set_ylabel(what)
    ax.set_title(f"median and {qs.min():g}–{qs.max():g} quantiles over the posterior")
    scene = ds.attrs.get("scene")
    if scene:
        fig.suptitle(f"site map: {scene}")
    return fig


def save_figure(fig, path, dpi: int = 110) -> Path:
    """Save a figure whole or not at all (temporary file, then rename), and close it."""
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi))
    finally:
        plt.close(fig)
