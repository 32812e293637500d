r"""Forecasts: push posterior draws through the forward model for any (new) scene.

For each posterior draw θ_s the scene gives R_max(θ_s) and P_d(R; θ_s). Then

* ``model_max_range_m``: R_max per draw (epistemic: parameter uncertainty only);
* ``max_range_m``: posterior-predictive R_max, R_max·exp(σ_obs·ε) (adds the scatter of
  one observation);
* ``p_detect``: E_θ[P_d(R)], the predictive probability that one shot detects; the
  band ``p_detect_lo``/``p_detect_hi`` is the credible interval of P_d(R; θ) over θ;
* the variance of one shot's outcome splits exactly (law of total variance) as
  ``p̄(1-p̄) = Var_θ[P_d] (epistemic) + E_θ[P_d(1-P_d)] (aleatoric, shot to shot)``;
* ``range_at_pd_m``: R where P_d = p per draw; ``range_at_pd_credible_m`` is the range
  within which P_d ≥ p holds with the requested credibility (its (1-c) quantile);
* ``p_exceeds_required``: P(R_max > required range).

Overrides sweep conditions: each override may be a list, which adds a dimension named
after it. Draws are processed in fixed-size chunks (bounded memory, one compile), and
each chunk is sharded over the available devices (``jax.sharding``).
"""

from __future__ import annotations

import functools
import itertools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from lrfcal._io import atomic_write
from lrfcal.detection import detection_probability, range_at_probability
from lrfcal.effects.atmosphere import reported_range_factor
from lrfcal.rmax import max_range
from lrfcal.scene import Scene, SceneError, parse_scene, resolve_field, validate_override
from lrfcal.scene import with_params as _with_params

__all__ = [
    "forecast",
    "posterior_draws",
    "sobol_first_order",
    "uncertainty_budget",
    "check_group",
    "format_forecast",
    "suggest_ranges",
    "forecast_table",
    "write_forecast",
    "ForecastError",
]

PARAMS = ("C", "rho", "alpha_per_km", "cos_phi")


class ForecastError(ValueError):
    """Bad forecast request (unknown field, bad override, unknown group)."""


def scene_from_posterior(posterior) -> Scene:
    import tomllib

    text = posterior.attrs["scene_toml"]
    return parse_scene(tomllib.loads(text), posterior.attrs.get("scene_path", "<posterior>"), text)


def check_group(posterior, group: dict[str, str] | None, where: str = "group") -> dict[str, str]:
    """Validate a group choice against the posterior's group columns and labels.

    Every key must be a group column of the calibration data; every label one of that
    column's labels, or ``"new"`` (where a parameter per that column is partially
    pooled). Raises :class:`ForecastError` naming ``where`` and the bad entry.
    """
    group = {str(k): str(v) for k, v in dict(group or {}).items()}
    known = json.loads(posterior.attrs.get("group_labels", "{}"))
    priors = json.loads(posterior.attrs.get("priors_json", "{}"))
    for col, lab in group.items():
        if col not in known:
            cols = ", ".join(known) or "none"
            raise ForecastError(f"{where} {col}={lab}: unknown group column (known: {cols})")
        labels = [str(x) for x in known[col]]
        pooled = any(p.get("per") == col and p.get("pool") == "partial" for p in priors.values())
        if lab == "new" and pooled:
            continue
        if lab not in labels:
            hint = ", or new" if pooled else ""
            why = "no parameter per " + col + " is partially pooled" if lab == "new" else ""
            raise ForecastError(
                f"{where} {col}={lab}: "
                + (why if why else f"unknown {col} label")
                + f" (known: {', '.join(labels)}{hint})"
            )
    return group


def posterior_draws(
    posterior,
    group: dict[str, str] | None = None,
    *,
    max_draws: int | None = None,
    seed: int = 0,
    skip=(),
) -> dict[str, np.ndarray]:
    """Flat draws {name: (S,)} of C, rho, alpha_per_km, cos_phi, sigma_obs.

    A per-group parameter needs its group chosen (``group={"condition": "haze"}``); a
    partially pooled one may take ``"new"``: fresh draws from the population.
    """
    post = posterior["posterior"].to_dataset()
    free = json.loads(posterior.attrs.get("free_parameters", "[]"))
    priors = json.loads(posterior.attrs.get("priors_json", "{}"))
    group = check_group(posterior, group)
    rng = np.random.default_rng(seed)
    out = {}
    n = post.sizes["chain"] * post.sizes["draw"]
    for name in [*free, "sigma_obs"]:
        if name not in post.data_vars or name in skip:
            continue
        da = post[name]
        dims = [d for d in da.dims if d not in ("chain", "draw")]
        if not dims:
            out[name] = da.values.reshape(n)
            continue
        dim = dims[0]
        labels = [str(x) for x in da.coords[dim].values]
        if dim not in group:
            raise ForecastError(
                f"{name} is per {dim} ({', '.join(labels)}): choose one with "
                f"group {dim}=<label>"
                + (" or new" if priors.get(name, {}).get("pool") else "")
                + f" (command line: --group {dim}=<label>)"
            )
        lab = group[dim]
        if lab == "new":
            if priors.get(name, {}).get("pool") != "partial":
                raise ForecastError(f'{name}: a new {dim} needs partial pooling (pool = "partial")')
            centre = post[f"{name}_pop"].values.reshape(n)
            tau = post[f"{name}_tau"].values.reshape(n)
            from lrfcal.inference.model import _link
            from lrfcal.inference.priors import parse_priors

            pr = parse_priors({name: {"dist": priors[name]["family"], **priors[name]["args"]}})[
                name
            ]
            fwd, inv = _link(pr)
            z = rng.standard_normal(n)
            out[name] = np.asarray(inv(fwd(jnp.asarray(centre)) + tau * z))
        else:
            if lab not in labels:
                raise ForecastError(f"{name}: unknown {dim} {lab!r} (known: {', '.join(labels)})")
            out[name] = da.sel({dim: da.coords[dim].values[labels.index(lab)]}).values.reshape(n)
    if max_draws is not None and n > max_draws:
        idx = rng.choice(n, max_draws, replace=False)
        out = {k: v[idx] for k, v in out.items()}
    return out


def _sweep(scene: Scene, overrides: dict):
    """Validate overrides; return (names, grids, scalars): each grid a 1-D float array
    (a list adds a sweep dimension), scalars {key: float} (no dimension)."""
    names, grids, scalars = [], [], {}
    for key, val in overrides.items():
        try:
            resolve_field(key)
        except SceneError as e:
            raise ForecastError(str(e)) from None
        try:
            raw = np.asarray(val, float)
        except (TypeError, ValueError):
            raise ForecastError(f"{key}: expected a number or a list of numbers") from None
        arr = np.atleast_1d(raw)
        if arr.ndim != 1 or arr.size == 0:
            raise ForecastError(f"{key}: expected a number or a list of numbers")
        for v in arr:
            try:
                validate_override(scene, key, float(v), "override")
            except SceneError as e:
                raise ForecastError(str(e)) from None
        if raw.ndim == 0:
            scalars[key] = float(raw)
            continue
        if np.unique(arr).size != arr.size:
            raise ForecastError(f"{key}: repeated values in the sweep")
        names.append(key)
        grids.append(arr)
    return names, grids, scalars


def _overridden_params(keys) -> tuple[str, ...]:
    """Calibrated parameters that overrides replace (their draws are not used): the
    same field, an extinction/visibility for α, an incidence angle for cos φ."""
    fields = {resolve_field(k) for k in keys}
    out = [k for k in PARAMS if resolve_field(k) in fields]
    if fields & {"atmosphere.extinction_per_km", "atmosphere.visibility_km"}:
        out.append("alpha_per_km")
    if "target.incidence_deg" in fields:
        out.append("cos_phi")
    return tuple(dict.fromkeys(out))


@functools.partial(jax.jit, static_argnames=("p", "has_sigma"))
def _forecast_chunk(scene, ranges, eps, sigma, *, p: float | None, has_sigma: bool):
    """Jitted per-chunk forecast -> arrays (..., S[, R]). jit keys on the scene's
    structure and the static arguments, so each chunk of a call reuses one compile."""
    r = max_range(scene)
    model_r = r.range_m
    if scene.config.refraction:
        model_r = model_r * reported_range_factor(scene)
    pred = model_r * jnp.exp(sigma * eps) if has_sigma else model_r
    pd = (
        detection_probability(
            Scene(
                {k: (v[..., None] if jnp.ndim(v) else v) for k, v in scene.params.items()},
                scene.config,
                scene.source,
            ),
            ranges,
        )
        if ranges is not None
        else None
    )
    rp = range_at_probability(scene, p).range_m if p is not None else None
    return model_r, pred, r.status, pd, rp


def _shard(x, devices):
    if len(devices) <= 1 or x.shape[-1] % len(devices):
        return x
    mesh = Mesh(np.asarray(devices), ("draw",))
    spec = PartitionSpec(*([None] * (x.ndim - 1)), "draw")
    return jax.device_put(x, NamedSharding(mesh, spec))


def forecast(
    posterior,
    scene: Scene | None = None,
    ranges_m=None,
    *,
    p: float | None = 0.9,
    credibility: float = 0.95,
    required_range_m: float | None = None,
    group: dict[str, str] | None = None,
    quantiles=(0.05, 0.5, 0.95),
    max_draws: int | None = 4000,
    chunk: int = 1000,
    seed: int = 0,
    devices=None,
    **overrides,
) -> xr.Dataset:
    """Probabilistic forecast for ``scene`` (default: the calibrated one).

    Args:
        posterior: a DataTree from :func:`lrfcal.calibrate` / :func:`lrfcal.read_posterior`.
        scene: the scene to forecast (another target, receiver, ...).
        ranges_m: ranges [m] for P_d(R); None skips P_d.
        p, credibility: R_p where P_d = p, and the range holding with that credibility.
        required_range_m: adds ``p_exceeds_required``.
        group: choose groups of per-group parameters, e.g. ``{"condition": "haze"}``, or
            ``"new"`` for a partially pooled one.
        chunk: draws per compiled chunk (memory stays O(chunk × ranges × sweep)).
        devices: devices to shard each chunk over (default ``jax.devices()``).
        overrides: scene fields, scalar or list (a list adds a sweep dimension named
            after the field; a scalar adds none and is kept as a scalar coordinate),
            e.g. ``visibility_km=[2, 5, 10]``. An override of a calibrated parameter
            replaces its posterior draws (an extinction/visibility replaces α, an
            incidence angle cos φ).
    """
    if not 0.0 < credibility < 1.0:
        raise ForecastError(f"credibility must be in (0, 1), got {credibility}")
    if p is not None and not 0.0 < p < 1.0:
        raise ForecastError(f"p must be in (0, 1), got {p}")
    scene = scene_from_posterior(posterior) if scene is None else scene
    names, grids, scalars = _sweep(scene, overrides)
    if ranges_m is not None:
        ranges_m = np.asarray(ranges_m, float)
        if (
            ranges_m.ndim != 1
            or ranges_m.size == 0
            or np.any(ranges_m <= 0)
            or np.any(np.diff(ranges_m) <= 0)
        ):
            raise ForecastError("ranges must be positive and strictly increasing")
    overridden = _overridden_params([*names, *scalars])
    if scalars:
        scene = _with_params(scene, **scalars)
    draws = posterior_draws(
        posterior,
        group,
        max_draws=max_draws,
        seed=seed,
        skip=overridden,
    )
    if not draws:
        raise ForecastError("the posterior has no draws of any parameter to forecast from")
    s_total = next(iter(draws.values())).shape[0]
    shape = tuple(g.size for g in grids)
    # sweep grids broadcast against a trailing draw axis
    sweep_vals = {}
    for i, (k, g) in enumerate(zip(names, grids, strict=True)):
        idx = [1] * len(shape) + [1]
        idx[i] = g.size
        sweep_vals[k] = jnp.asarray(g.reshape(idx))
    rng = np.random.default_rng(seed + 1)
    eps_all = rng.standard_normal(s_total)
    devices = list(devices) if devices is not None else jax.devices()
    chunk = max(len(devices), (min(chunk, s_total) // len(devices)) * len(devices))
    outs = {"model": [], "pred": [], "status": [], "pd": [], "rp": []}
    for start in range(0, s_total, chunk):
        stop = min(start + chunk, s_total)
        pad = chunk - (stop - start)
        sl = {k: np.pad(v[start:stop], (0, pad), mode="edge") for k, v in draws.items()}
        vals = {}
        for k in PARAMS:
            if k in sl:
                vals[k] = _shard(jnp.asarray(sl[k]).reshape((1,) * len(shape) + (chunk,)), devices)
        s = _with_params(scene, **vals)
        if sweep_vals:
            s = _with_params(s, **sweep_vals)
        full = (*shape, chunk)
        s = Scene(
            {k: jnp.broadcast_to(v, full) if jnp.ndim(v) else v for k, v in s.params.items()},
            s.config,
            s.source,
        )
        sigma = jnp.asarray(sl.get("sigma_obs", np.zeros(chunk)))
        eps = jnp.asarray(np.pad(eps_all[start:stop], (0, pad)))
        m, pr, st, pd, rp = _forecast_chunk(
            s,
            None if ranges_m is None else jnp.asarray(ranges_m),
            eps,
            sigma,
            p=p,
            has_sigma="sigma_obs" in draws,
        )
        keep = slice(0, stop - start)
        outs["model"].append(np.asarray(m)[..., keep])
        outs["pred"].append(np.asarray(pr)[..., keep])
        outs["status"].append(np.asarray(st)[..., keep])
        if pd is not None:
            outs["pd"].append(np.asarray(pd)[..., keep, :])
        if rp is not None:
            outs["rp"].append(np.asarray(rp)[..., keep])
    cat = {k: np.concatenate(v, axis=len(shape)) for k, v in outs.items() if v}
    sdims = list(names)
    coords = {k: g for k, g in zip(names, grids, strict=True)}
    ds = xr.Dataset(coords=coords)
    # scalar overrides: recorded as scalar coordinates (no dimension)
    ds = ds.assign_coords({k: v for k, v in scalars.items()})
    ds["model_max_range_m"] = (sdims + ["sample"], cat["model"])
    ds["max_range_m"] = (sdims + ["sample"], cat["pred"])
    ds["status"] = (sdims + ["sample"], cat["status"])
    q = np.asarray(quantiles, float)
    ds = ds.assign_coords(quantile=q)
    ds["max_range_quantiles"] = (["quantile"] + sdims, np.quantile(cat["pred"], q, axis=len(shape)))
    ds["model_max_range_quantiles"] = (
        ["quantile"] + sdims,
        np.quantile(cat["model"], q, axis=len(shape)),
    )
    if "pd" in cat:
        pdraw = cat["pd"]  # (*sweep, S, R)
        a = 0.5 * (1.0 - credibility)
        ds = ds.assign_coords(range_m=ranges_m)
        mean = pdraw.mean(axis=len(shape))
        ds["p_detect"] = (sdims + ["range_m"], mean)
        ds["p_detect_lo"] = (sdims + ["range_m"], np.quantile(pdraw, a, axis=len(shape)))
        ds["p_detect_hi"] = (sdims + ["range_m"], np.quantile(pdraw, 1 - a, axis=len(shape)))
        ds["p_detect_var_epistemic"] = (sdims + ["range_m"], pdraw.var(axis=len(shape)))
        ds["p_detect_var_aleatoric"] = (
            sdims + ["range_m"],
            (pdraw * (1 - pdraw)).mean(axis=len(shape)),
        )
        ds["p_detect_var_total"] = (sdims + ["range_m"], mean * (1 - mean))
    if "rp" in cat:
        ds["range_at_pd_m"] = (sdims + ["sample"], cat["rp"])
        ds["range_at_pd_credible_m"] = (
            sdims,
            np.quantile(cat["rp"], 1 - credibility, axis=len(shape)),
        )
    if required_range_m is not None:
        ds["p_exceeds_required"] = (sdims, (cat["model"] > required_range_m).mean(axis=len(shape)))
        ds.attrs["required_range_m"] = float(required_range_m)
    budget = uncertainty_budget(
        draws,
        np.log(cat["model"].reshape(-1, s_total)[0]),
        exclude=overridden,
    )
    ds["budget_first_order"] = (["parameter"], np.array(list(budget.values())))
    ds = ds.assign_coords(parameter=list(budget))
    ds.attrs.update(
        {
            "p": -1.0 if p is None else float(p),
            "credibility": float(credibility),
            "scene": scene.config.name,
            "draws": int(s_total),
            "group": json.dumps(check_group(posterior, group)),
            "budget_method": "first-order Sobol, given-data binning estimator on "
            "posterior draws (see lrfcal.forecast.sobol_first_order)",
        }
    )
    return ds


def sobol_first_order(x: np.ndarray, y: np.ndarray, bins: int | None = None) -> float:
    r"""First-order Sobol index :math:`S = Var(E[Y|X])/Var(Y)` from given samples.

    The "given-data" estimator (Plischke, Borgonovo & Smith 2013): sort by x, split into
    equiprobable bins, and take the variance of the bin means, corrected for the
    sampling noise of each mean (:math:`\sum_b n_b\,s_b^2/n_b / N`). It needs no special
    design, so it works on MCMC draws. Validated on the Ishigami function and on a
    linear model with known indices (tests/test_forecast.py).
    """
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    n = x.size
    vy = y.var()
    if n < 20 or vy == 0:
        return 0.0
    bins = bins or max(2, int(round(math.sqrt(n) / 2)))
    order = np.argsort(x, kind="stable")
    parts = np.array_split(y[order], bins)
    means = np.array([p.mean() for p in parts])
    sizes = np.array([p.size for p in parts])
    within = np.array([p.var(ddof=1) if p.size > 1 else 0.0 for p in parts])
    between = np.sum(sizes * (means - y.mean()) ** 2) / n
    noise = np.sum(within) / n  # E over bins of Var(mean_b)·n_b/n with Var(mean_b)=s²/n_b
    return float(np.clip((between - noise) / vy, 0.0, 1.0))


def uncertainty_budget(draws: dict[str, np.ndarray], log_r: np.ndarray, exclude=()) -> dict:
    """Share of Var(log R_max) (model R_max, at the first swept condition) due to each
    uncertain parameter (first-order Sobol).

    The posterior inputs are correlated (C·ρ·cos φ is a ridge), so first-order indices
    of correlated inputs need not sum to 1; the identified combination is reported as an
    input of its own, which is the honest way to read the ridge.
    """
    out = {}
    for k in PARAMS:
        if k in draws and k not in exclude and np.ptp(draws[k]) > 0:
            out[k] = sobol_first_order(draws[k], log_r)
    comb = [draws[k] for k in ("C", "rho", "cos_phi") if k in draws]
    if len(comb) >= 2:
        out["log_identified"] = sobol_first_order(np.sum(np.log(comb), axis=0), log_r)
    return out


def demo_forecast(posterior, scene: Scene, out_dir) -> None:
    """The end of ``make demo``: a forecast at a new visibility, and one figure."""
    from pathlib import Path

    from lrfcal.plots import plot_forecast_summary

    out_dir = Path(out_dir)
    ranges = np.linspace(500.0, 6000.0, 56)
    ds = forecast(
        posterior,
        scene,
        ranges,
        p=0.9,
        credibility=0.95,
        required_range_m=3000.0,
        visibility_km=[3.0, 5.0, 10.0, 20.0],
    )
    print("\n" + "=" * 78)
    print("Forecast from the reference posterior at new visibilities (Kim model)")
    print("=" * 78)
    print(format_forecast(ds))
    fig = plot_forecast_summary(ds)
    path = out_dir / "forecast_visibility.png"
    from lrfcal.plots import save_figure

    save_figure(fig, path)
    print(f"\nfigure written to {path}")


def _conditions(ds: xr.Dataset, dims) -> list[tuple[str, dict]]:
    """[(label, selection)] for every combination of the swept values (one if none)."""
    dims = list(dims)
    if not dims:
        return [("", {})]
    out = []
    for combo in itertools.product(*(ds[d].values for d in dims)):
        out.append((", ".join(f"{v:g}" for v in combo), dict(zip(dims, combo, strict=True))))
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
    lines = []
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
        lines.append(f"\nP_d (mean [{ds.attrs['credibility']:.0%} band]) at selected ranges:")
        rr = ds.range_m.values
        pick = rr[np.unique(np.linspace(0, rr.size - 1, min(6, rr.size)).astype(int))]
        for key, sel in conds:
            cells = []
            for r in pick:
                s2 = {**sel, "range_m": r}
                cells.append(
                    f"{r / 1e3:.1f} km {float(ds.p_detect.sel(s2)):.2f} "
                    f"[{float(ds.p_detect_lo.sel(s2)):.2f},"
                    f"{float(ds.p_detect_hi.sel(s2)):.2f}]"
                )
            lines.append(f"{key:>{width}}  " + "  ".join(cells))
    if "budget_first_order" in ds and ds.sizes.get("parameter", 0):
        lines.append(
            "\nUncertainty budget of log R_max (first-order Sobol): "
            + ", ".join(
                f"{k} {v:.2f}"
                for k, v in zip(ds.parameter.values, ds.budget_first_order.values, strict=True)
            )
        )
    return "\n".join(lines)


def _nice_step(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 × 10^k that is >= x."""
    k = math.floor(math.log10(x))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10.0**k >= x * (1 - 1e-12):
            return m * 10.0**k
    return 10.0 ** (k + 1)


def suggest_ranges(
    posterior,
    scene: Scene | None = None,
    group: dict[str, str] | None = None,
    n: int = 40,
    **overrides,
) -> np.ndarray:
    """A range grid [m] for P_d: round steps from one step to twice the largest R_max at
    the posterior-median parameters (over every swept value of ``overrides``)."""
    scene = scene_from_posterior(posterior) if scene is None else scene
    names, grids, scalars = _sweep(scene, overrides)
    draws = posterior_draws(
        posterior, group, max_draws=1000, skip=_overridden_params([*names, *scalars])
    )
    med = {k: float(np.median(v)) for k, v in draws.items() if k in PARAMS}
    s = _with_params(scene, **med, **scalars)
    vals = {}
    if grids:
        mesh = np.meshgrid(*grids, indexing="ij")
        vals = {k: jnp.asarray(m.ravel()) for k, m in zip(names, mesh, strict=True)}
    r = np.atleast_1d(np.asarray(jax.jit(max_range)(_with_params(s, **vals)).range_m, float))
    r = r[np.isfinite(r)]
    top = float(r.max()) if r.size else 0.0
    if top <= 0:
        raise ForecastError("no finite R_max at the posterior median: give the ranges")
    step = _nice_step(2.0 * top / n)
    return np.arange(1, int(math.ceil(2.0 * top / step)) + 1) * step


def forecast_table(ds: xr.Dataset) -> list[dict[str, str]]:
    """The forecast as a tidy (long) table: one number per row.

    Columns: each swept field, each scalar override, ``quantity``, ``range_m`` (P_d rows,
    and the required range of ``p_exceeds_required``), ``quantile`` (quantile rows and
    the band edges ``p_detect_lo``/``p_detect_hi``) and ``value``. Quantities:
    ``max_range_m``/``model_max_range_m`` (quantiles), ``range_at_pd_credible_m``,
    ``p_exceeds_required``, ``p_detect``, ``p_detect_lo``, ``p_detect_hi``.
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
    Dataset) or ``.csv`` (:func:`forecast_table`). A temporary file, then rename."""

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".nc", ".csv"):
        raise ForecastError(f"{path}: unknown output suffix {path.suffix!r} (use .csv or .nc)")
    if suffix == ".csv":
        from lrfcal.simulate import write_csv_atomic

        write_csv_atomic(forecast_table(ds), path)
        return path
    return atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"))
