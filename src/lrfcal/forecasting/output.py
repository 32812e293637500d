"""Forecast tables and files: the text summary, the tidy (long) table, and the writer.

Nothing here computes physics: every function reads a forecast Dataset made by
:func:`lrfcal.forecast` (see ``lrfcal.forecast`` for its variables and attributes).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import xarray as xr

from lrfcal._io import atomic_netcdf, set_cf_attributes
from lrfcal.errors import ForecastError, SceneError
from lrfcal.physics.rmax import Status
from lrfcal.scene.fields import RANGE_UNITS, field_units
from lrfcal.scene.parameters import TEXT_NAMES
from lrfcal.scene.scene import resolve_field

__all__ = [
    "format_forecast",
    "forecast_table",
    "write_forecast",
    "detection_model_note",
    "cf_attributes",
    "FORECAST_ATTRS",
]

#: (CF units in UDUNITS spelling, or None; long_name) of the forecast's variables and
#: fixed coordinates. Swept and scalar scene overrides take their field's unit
#: (:func:`lrfcal.scene.fields.field_units`).
FORECAST_ATTRS = {
    "model_max_range_m": ("m", "reported maximum range per posterior draw (parameters only)"),
    "max_range_m": ("m", "posterior-predictive reported maximum range per draw"),
    "status": (None, "status of the maximum-range solve per draw"),
    "max_range_quantiles": ("m", "quantiles of the posterior-predictive maximum range"),
    "model_max_range_quantiles": ("m", "quantiles of the per-draw model maximum range"),
    "p_detect": ("1", "predictive single-shot detection probability"),
    "p_detect_lo": ("1", "lower end of the band of the detection probability"),
    "p_detect_hi": ("1", "upper end of the band of the detection probability"),
    "p_detect_var_epistemic": ("1", "variance of one shot's outcome: parameter part"),
    "p_detect_var_aleatoric": ("1", "variance of one shot's outcome: shot-to-shot part"),
    "p_detect_var_total": ("1", "variance of one shot's outcome"),
    "range_at_pd_m": ("m", "reported range where the detection probability is p, per draw"),
    "range_at_pd_credible_m": (
        "m",
        "reported range within which the detection probability is at least p, at the "
        "requested credibility",
    ),
    "p_exceeds_required": ("1", "probability that the model maximum range exceeds the required"),
    "budget_first_order": ("1", "first-order Sobol index of ln(maximum range)"),
    "quantile": ("1", "quantile level"),
    "parameter": (None, "parameter of the uncertainty budget"),
    "range_m": ("m", "reported range"),
    "sample": (None, "posterior draw"),
}


def _override_attrs(name: str) -> tuple[str | None, str] | None:
    try:
        return field_units(resolve_field(name))
    except (SceneError, KeyError, ValueError):
        return None


def cf_attributes(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` (a shallow copy) with CF attributes: ``units`` (UDUNITS spelling, ``1`` for
    a dimensionless number) on every variable and coordinate with a unit and a
    ``long_name`` on each; a swept or scalar override takes its scene field's unit, and
    ``status`` its codes as ``flag_values`` / ``flag_meanings``."""
    out = ds.copy()
    set_cf_attributes(out, lambda name, _coord: FORECAST_ATTRS.get(name) or _override_attrs(name))
    if "status" in out.variables:
        out["status"].attrs["flag_values"] = np.array([int(s) for s in Status], np.int32)
        out["status"].attrs["flag_meanings"] = " ".join(s.name.lower() for s in Status)
    return out


def _conditions(ds: xr.Dataset, dims) -> list[tuple[str, dict]]:
    """[(label, selection)] for every combination of the swept values (one if none)."""
    dims = list(dims)
    if not dims:
        return [("", {})]
    out = []
    for combo in itertools.product(*(ds[d].values for d in dims)):
        out.append((", ".join(f"{v:g}" for v in combo), dict(zip(dims, combo, strict=True))))
    return out


def _pd_heading(ds: xr.Dataset) -> str:
    """What the P_d lines are: the noise model's P_d, or the hard-threshold P(R_max ≥ R)."""
    c = f"{float(ds.attrs['credibility']):.0%}"
    if ds.attrs.get("p_detect_model") == "hard_threshold":
        return (
            "P_d = P(R_max ≥ R) over the posterior (hard threshold: the scene has no noise "
            f"model), with its {c} Monte Carlo interval (Wilson), at selected ranges:"
        )
    return f"P_d (mean [{c} credible band]) at selected ranges:"


def detection_model_note(ds: xr.Dataset) -> str:
    """One Markdown sentence: which detection model the forecast's P_d uses."""
    a = ds.attrs
    if a.get("p_detect_model") == "hard_threshold":
        return (
            "**Detection model: hard threshold.** The scene has no noise model (no "
            "`receiver.threshold_factor`), so P_d(R) is the probability P(R_max ≥ R) over "
            f"the posterior predictive R_max; its band is the {a['p_detect_band']}."
        )
    return (
        "**Detection model: receiver noise** (`receiver.threshold_factor`). P_d(R) is the "
        f"posterior mean of P_d(R; θ); its band is the {a.get('p_detect_band', 'credible band')}."
    )


def _knob_line(ds: xr.Dataset) -> str:
    """The cost knobs the forecast ran with (attributes set by lrfcal.forecast)."""
    a = ds.attrs
    out = f"{a.get('draws')} posterior draws (max_draws {a.get('max_draws')}), {a.get('dtype')}"
    out += f", newton_steps {a['newton_steps']}"
    for k in ("ellipse_nodes", "fading_nodes"):
        if a.get(k, "n/a") != "n/a":
            out += f", {k} {a[k]}"
    return out


def format_forecast(ds: xr.Dataset) -> str:
    """A text summary: R_max quantiles, R at P_d (credible), P_d at a few ranges, budget."""
    sweep = [d for d in ds["max_range_quantiles"].dims if d != "quantile"]
    conds = _conditions(ds, sweep)
    label = ", ".join(sweep)
    width = max(14, len(label), *(len(k) for k, _ in conds))
    q = ds["max_range_quantiles"]
    head = "  ".join(f"{v:>8.0%}" for v in ds["quantile"].values)
    has_rp = "range_at_pd_credible_m" in ds
    has_req = "p_exceeds_required" in ds
    lines = [_knob_line(ds)] if "newton_steps" in ds.attrs else []
    fixed = [c for c in ds.coords if ds[c].ndim == 0]
    if fixed:
        lines.append("scene overrides: " + ", ".join(f"{c} = {float(ds[c]):g}" for c in fixed))
    title = f"{label:>{width}}  R_max quantiles [m] {head}"
    if has_rp:
        title += f"   R(P_d≥{ds.attrs['p']:g}) @{ds.attrs['credibility']:.0%}"
    if has_req:
        title += f"   P(R_max > {ds.attrs['required_range_m']:g} m)"
    lines.append(title)
    for key, sel in conds:
        row = f"{key:>{width}}  {'':19} " + "  ".join(
            f"{v:8.0f}" for v in np.ravel(q.sel(sel).values)
        )
        if has_rp:
            row += f"   {float(ds['range_at_pd_credible_m'].sel(sel)):>14.0f}"
        if has_req:
            row += f"   {float(ds['p_exceeds_required'].sel(sel)):>10.2f}"
        lines.append(row)
    if "p_detect" in ds:
        lines.append("\n" + _pd_heading(ds))
        rr = ds.range_m.values
        pick = rr[np.unique(np.linspace(0, rr.size - 1, min(6, rr.size)).astype(int))]
        for key, sel in conds:
            cells = []
            for r in pick:
                s2 = {**sel, "range_m": r}
                cells.append(
                    f"{r / RANGE_UNITS['km']:.1f} km {float(ds.p_detect.sel(s2)):.2f} "
                    f"[{float(ds.p_detect_lo.sel(s2)):.2f},"
                    f"{float(ds.p_detect_hi.sel(s2)):.2f}]"
                )
            lines.append(f"{key:>{width}}  " + "  ".join(cells))
    if "budget_first_order" in ds and ds.sizes.get("parameter", 0):
        lines.append(
            "\nUncertainty budget of log R_max (first-order Sobol): "
            + ", ".join(
                f"{TEXT_NAMES.get(str(k), k)} {v:.2f}"
                for k, v in zip(ds.parameter.values, ds.budget_first_order.values, strict=True)
            )
        )
    return "\n".join(lines)


def forecast_table(ds: xr.Dataset) -> list[dict[str, str]]:
    """The forecast as a tidy (long) table: one number per row.

    Columns: each swept field, each scalar override, ``quantity``, ``range_m`` (P_d rows,
    and the required range of ``p_exceeds_required``), ``quantile`` (quantile rows and
    the band edges ``p_detect_lo``/``p_detect_hi``) and ``value``. Quantities:
    ``max_range_m``/``model_max_range_m`` (quantiles), ``range_at_pd_credible_m``,
    ``p_exceeds_required``, ``p_detect``, ``p_detect_lo``, ``p_detect_hi``. For a
    hard-threshold forecast (``attrs["p_detect_model"]``) the band edges are those of
    the Wilson interval, at the same two-sided levels.
    """
    sweep = [d for d in ds["max_range_quantiles"].dims if d != "quantile"]
    fixed = {c: f"{float(ds[c]):.10g}" for c in ds.coords if ds[c].ndim == 0}
    a = 0.5 * (1.0 - float(ds.attrs["credibility"]))
    rows: list[dict[str, str]] = []
    for _key, sel in _conditions(ds, sweep):
        base = {k: f"{float(v):.10g}" for k, v in sel.items()} | fixed

        def add(quantity, value, range_m="", quantile="", base=base):
            rows.append(
                base
                | {
                    "quantity": quantity,
                    "range_m": "" if range_m == "" else f"{float(range_m):.10g}",
                    "quantile": "" if quantile == "" else f"{float(quantile):.10g}",
                    "value": f"{float(value):.10g}",
                }
            )

        for name, var in (
            ("max_range_m", "max_range_quantiles"),
            ("model_max_range_m", "model_max_range_quantiles"),
        ):
            qv = ds[var].sel(sel)
            for qq in ds["quantile"].values:
                add(name, qv.sel(quantile=qq), quantile=qq)
        if "range_at_pd_credible_m" in ds:
            add(
                "range_at_pd_credible_m",
                ds["range_at_pd_credible_m"].sel(sel),
                quantile=1.0 - float(ds.attrs["credibility"]),
            )
        if "p_exceeds_required" in ds:
            add(
                "p_exceeds_required",
                ds["p_exceeds_required"].sel(sel),
                range_m=ds.attrs["required_range_m"],
            )
        if "p_detect" in ds:
            for name, qq in (("p_detect", ""), ("p_detect_lo", a), ("p_detect_hi", 1.0 - a)):
                vals = ds[name].sel(sel).values
                for r, v in zip(ds.range_m.values, vals, strict=True):
                    add(name, v, range_m=r, quantile=qq)
    return rows


def write_forecast(ds: xr.Dataset, path) -> Path:
    """Write a forecast whole or not at all: ``.nc`` (netCDF via h5netcdf, the whole
    Dataset, with its CF attributes: :func:`cf_attributes`) or ``.csv``
    (:func:`forecast_table`). A temporary file, then rename."""

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".nc", ".csv"):
        raise ForecastError(f"{path}: unknown output suffix {path.suffix!r} (use .csv or .nc)")
    if suffix == ".csv":
        from lrfcal.inference.simulate import write_csv_atomic

        # set by lrfcal forecast
        prov = ("scene_name", "scene_sha256", "posterior_path", "posterior_gate")
        note = "; ".join(f"{k} = {ds.attrs[k]}" for k in prov if k in ds.attrs)
        write_csv_atomic(forecast_table(ds), path, f"lrfcal forecast: {note}" if note else "")
        return path
    return atomic_netcdf(path, cf_attributes(ds))  # built in memory: a full disk is one error
