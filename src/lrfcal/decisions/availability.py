r"""Site availability over a climatology: how often a range is reached.

For each posterior draw s and condition t of a :class:`~lrfcal.decisions.climatology.
Climatology` (weights w_t) let R_{s,t} be the reported model R_max of draw s in
condition t (or, with ``p``, the reported R_p where P_d = p: the receiver noise model,
or R_max·exp(−σ_obs z_p) for a hard threshold; :func:`lrfcal.inference.observation.
reported_range_at_probability`). Then

.. math:: A_s(R) = \sum_t w_t\,\mathbb 1[R_{s,t} \ge R] \big/ \sum_t w_t

is the share of time that range R is reached. Outputs: the posterior mean of A(R), its
credible band (quantiles over draws) and the Monte Carlo standard error of the mean,
sd_s(A_s(R))/√S (independent draws; for MCMC draws with ESS < S it is somewhat too
small); and the range reached with availability a, r_{a,s} = sup{R : A_s(R) ≥ a} (the
weighted (1 − a) quantile over t of R_{s,t}), with its posterior quantiles.

Two paths (``attrs["method"]``, with ``attrs["method_reason"]``):

* ``"exact extinction CDF"`` (:mod:`lrfcal.decisions.availability_exact`), when the
  climatology varies only the extinction (visibility or extinction columns): A_s(R) is
  the climatology's weighted CDF of σ at a closed-form σ*_s(R), and r_{a,s} is R_s at
  the weighted quantile of σ: exact, one solve per draw and level.
* ``"histogram"`` (otherwise, or ``method="histogram"``): R_{s,t} solved for every
  (draw, condition) in chunks (draws sharded over the devices), keeping per draw only
  a weighted histogram of R_{s,t} over fine log-spaced edges (a scatter-add). The
  edges are ``bins`` log-spaced ranges from half the smallest to twice the largest R
  of a pilot of 8 draws, merged with the output ranges, so A_s(R) at every output
  range is exact (a count of R_{s,t} ≥ R). The range r_{a,s} is interpolated in log R
  inside the bin that holds it; its error is at most that bin's width, reported per
  draw as ``range_at_availability_rel_error`` (0 on the exact path).
"""

from __future__ import annotations

import functools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from lrfcal.decisions.availability_exact import (
    EXACT,
    HISTOGRAM,
    exact_blocks,
    exact_path,
    progress_bar,
    range_at_availability_method,
    reported_ranges,
)
from lrfcal.decisions.availability_io import (
    availability_table,
    format_availability,
    plot_availability,
    write_availability,
)
from lrfcal.decisions.climatology import Climatology, load_climatology
from lrfcal.forecast import ForecastError, check_group
from lrfcal.forecast_plan import (
    Plan,
    check_request,
    make_plan,
    overridden_params,
    pad_draws,
    shard,
)
from lrfcal.parameters import PHYSICAL_PARAMETERS, RIDGE_PARAMETERS
from lrfcal.scene import Scene

__all__ = [
    "availability",
    "orientation_caveat",
    "plot_availability",
    "availability_table",
    "format_availability",
    "write_availability",
]

_PILOT = 8  # draws of the pilot that places the fine edges


@functools.partial(jax.jit, static_argnames=("p", "newton_steps", "has_sigma"))
def _bounds(scene, cond, sigma, w, *, p, newton_steps, has_sigma):
    """min and max of R over the positive-weight conditions (the pilot)."""
    r = reported_ranges(scene, cond, sigma, p=p, newton_steps=newton_steps, has_sigma=has_sigma)
    ok = (w[:, None] > 0) & jnp.isfinite(r) & (r > 0)
    return jnp.min(jnp.where(ok, r, jnp.inf)), jnp.max(jnp.where(ok, r, -jnp.inf))


@functools.partial(
    jax.jit, static_argnames=("p", "newton_steps", "has_sigma"), donate_argnames=("acc",)
)
def _accumulate(scene, cond, sigma, w, edges, acc, *, p, newton_steps, has_sigma):
    """Add one (conditions × draws) block to the per-draw histograms (E+1, S), the
    per-draw min/max of R and the count of non-finite R (positive weights only)."""
    hist, lo, hi, bad = acc
    r = reported_ranges(scene, cond, sigma, p=p, newton_steps=newton_steps, has_sigma=has_sigma)
    r = jnp.broadcast_to(r, (w.shape[0], hist.shape[1]))
    pos = jnp.broadcast_to(w[:, None] > 0, r.shape)
    fin = jnp.isfinite(r) & (r > 0)
    k = jnp.searchsorted(edges, jnp.where(fin, r, edges[0]), side="right")
    # one scatter per draw column (vmap): a batched scatter that stays local to each
    # device's share of the draws; a 2-D scatter over (bin, draw) is slower and grows
    # with the number of bins (benchmarks/availability.py)
    add = jnp.where(fin, w[:, None], 0.0)
    hist = jax.vmap(lambda h, kk, a: h.at[kk].add(a), in_axes=1, out_axes=1)(hist, k, add)
    lo = jnp.minimum(lo, jnp.min(jnp.where(pos & fin, r, jnp.inf), axis=0))
    hi = jnp.maximum(hi, jnp.max(jnp.where(pos & fin, r, -jnp.inf), axis=0))
    return hist, lo, hi, bad + jnp.sum(pos & ~fin, axis=0, dtype=bad.dtype)


@jax.jit
def _finish(hist, lo, hi, edges, out_idx, levels):
    """Per draw: A at the output ranges (J, S), r_a and its log-width bound (L, S)."""
    tail = jnp.cumsum(hist[::-1], axis=0)[::-1]
    a_edges = tail[1:] / tail[0]  # A(edges[j]) = weight of R >= edges[j]
    e = a_edges.shape[0]
    cnt = jnp.sum(a_edges[None] >= levels[:, None, None], axis=1)  # (L, S)
    j = cnt - 1
    jc = jnp.clip(j, 0, e - 1)
    jn = jnp.clip(j + 1, 0, e - 1)
    pick = jax.vmap(lambda i: jnp.take_along_axis(a_edges, i[None], axis=0)[0])
    x_lo = jnp.where(j < 0, lo, edges[jc])
    x_hi = jnp.where(j >= e - 1, hi, edges[jn])
    a_lo = jnp.where(j < 0, 1.0, pick(jc))
    a_hi = jnp.where(j >= e - 1, 0.0, pick(jn))
    frac = (a_lo - levels[:, None]) / jnp.maximum(a_lo - a_hi, 1e-300)
    width = jnp.log(x_hi) - jnp.log(x_lo)
    r = jnp.exp(jnp.log(x_lo) + jnp.clip(frac, 0.0, 1.0) * width)
    return a_edges[out_idx], r, width


def _conditions(clim: Climatology, plan: Plan, condition_chunk: int):
    """Condition chunks: ({field: (Tc, 1)}, w (Tc,)) in the plan's dtype (padding w = 0).

    Zero-weight conditions add nothing to A_s(R) and are left out of the solves; the
    chunks are of equal size (as few as ``condition_chunk`` allows, padded to a multiple
    of 8), so one program serves them all and the padding is less than 8 per chunk."""
    dt = plan.knobs["dtype"]
    keep = np.flatnonzero(clim.weights > 0)
    fields = {k: np.asarray(v)[keep] for k, v in clim.fields.items()}
    weights = clim.weights[keep]
    t = keep.size
    n_chunks = -(-t // max(1, int(condition_chunk)))
    per = -(-t // n_chunks)  # ceil
    size = -(-per // 8) * 8
    out = []
    for start in range(0, t, size):
        stop = min(start + size, t)
        pad = size - (stop - start)
        cond = {k: pad_draws(v, start, stop, pad)[:, None] for k, v in fields.items()}
        w = np.pad(weights[start:stop], (0, pad))
        out.append(({k: jnp.asarray(v, dt) for k, v in cond.items()}, jnp.asarray(w, dt)))
    return out


def _draw_chunk(plan: Plan, start, stop, pad):
    """(scene with draws (1, chunk), sigma (1, chunk)), draw axes sharded."""
    vals = {
        k: pad_draws(v, start, stop, pad)[None]
        for k, v in plan.draws.items()
        if k in PHYSICAL_PARAMETERS
    }
    sigma = plan.draws.get("sigma_obs", np.zeros(plan.n))
    sig = shard(
        jnp.asarray(pad_draws(sigma, start, stop, pad)[None], plan.knobs["dtype"]), plan.devices
    )
    return plan.chunk_scene(vals), sig


def _edges(plan: Plan, conds, kw, ranges_m, bins: int):
    """Fine log edges from a pilot of the first draws, merged with the output ranges."""
    k = len(plan.devices)
    size = max(k, (_PILOT // k) * k)
    scene, sig = _draw_chunk(plan, 0, min(size, plan.n), size - min(size, plan.n))
    lo, hi = np.inf, -np.inf
    for cond, w in conds:
        a, b = _bounds(scene, cond, sig, w, **kw)
        lo, hi = min(lo, float(a)), max(hi, float(b))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ForecastError("availability: no finite range in the pilot draws")
    fine = np.geomspace(0.5 * lo, 2.0 * hi, int(bins))
    grid = fine[:: max(1, int(bins) // 200)] if ranges_m is None else ranges_m
    return np.unique(np.concatenate([fine, grid])), grid


def _check_args(clim: Climatology, ranges_m, levels, p, credibility, bins, overrides):
    """The checked output ranges and levels; a ForecastError names the bad argument."""
    ranges_m = check_request(p if p is not None else 0.5, credibility, ranges_m)
    lv = np.atleast_1d(np.asarray(levels, float))
    if lv.ndim != 1 or np.any(~(lv > 0) | ~(lv < 1)):
        raise ForecastError(f"availability levels must be in (0, 1), got {levels}")
    for key, val in overrides.items():
        if np.ndim(val):
            raise ForecastError(
                f"{key}: availability takes scalar overrides (the climatology is the sweep)"
            )
        if key in clim.fields:
            raise ForecastError(f"{key}: set both by the climatology and as an override")
    if not isinstance(bins, int) or bins < 16:
        raise ForecastError(f"bins: expected an integer >= 16, got {bins!r}")
    return ranges_m, lv


def availability(
    posterior,
    climatology,
    scene: Scene | None = None,
    ranges_m=None,
    *,
    levels=(0.9,),
    p: float | None = None,
    credibility: float = 0.95,
    quantiles=(0.05, 0.5, 0.95),
    group: dict[str, str] | None = None,
    max_draws: int | None = 4000,
    chunk: int = 1000,
    condition_chunk: int = 1024,
    bins: int = 2048,
    method: str = "auto",
    nodes: int | None = None,
    seed: int = 0,
    devices=None,
    newton_steps: int | None = None,
    dtype: str | None = None,
    ellipse_nodes: int | None = None,
    fading_nodes: int | None = None,
    progress: bool = False,
    **overrides,
) -> xr.Dataset:
    """Availability curve A(R) and range at availability over a climatology.

    Args:
        posterior: a DataTree from :func:`lrfcal.calibrate` / :func:`lrfcal.read_posterior`.
        climatology: a :class:`Climatology`, a CSV path or a distribution spec
            (:mod:`lrfcal.decisions.climatology`).
        scene: the scene (default: the calibrated one).
        ranges_m: reported ranges [m] of the curve (default: 200 log-spaced over the
            fine edges).
        levels: availabilities a in (0, 1) for ``range_at_availability_m``.
        p: use R_p (P_d = p) instead of R_max.
        credibility: two-sided level of the band of A(R).
        quantiles: posterior quantiles of the range at each availability.
        group, max_draws, seed, devices, newton_steps, dtype, ellipse_nodes,
            fading_nodes: as :func:`lrfcal.forecast`.
        chunk, condition_chunk: draws and conditions per compiled block.
        bins: fine log-range edges of the per-draw histograms (error of r_a; the
            histogram path only).
        method: ``"auto"`` (the exact extinction-CDF path where it holds,
            :func:`lrfcal.decisions.availability_exact.exact_path`, else the
            histograms), ``"exact"`` (an error where it does not hold) or
            ``"histogram"``. ``attrs["method"]`` and ``attrs["method_reason"]`` say
            which ran and why.
        nodes: quantile nodes of a distribution spec.
        progress: show a progress bar.
        overrides: scalar scene fields for every condition (no sweeps).
    """
    clim = (
        climatology
        if isinstance(climatology, Climatology)
        else load_climatology(climatology, nodes)
    )
    ranges_m, lv = _check_args(clim, ranges_m, levels, p, credibility, bins, overrides)
    if method not in ("auto", "exact", "histogram"):
        raise ForecastError(f"method: expected auto, exact or histogram, got {method!r}")
    knobs = {
        "newton_steps": newton_steps,
        "dtype": dtype,
        "ellipse_nodes": ellipse_nodes,
        "fading_nodes": fading_nodes,
    }
    draws = {"group": group, "max_draws": max_draws, "seed": seed, "chunk": chunk}
    plan, kw = _setup(posterior, clim, scene, overrides, p, draws, devices, knobs)
    grid, per_draw, r_a, err, how = _run(
        plan, clim, kw, ranges_m, lv, method, bins, condition_chunk, progress
    )
    args = (plan, clim, grid, per_draw, r_a, err, lv, p, credibility, quantiles, how)
    ds = _dataset(*args, group, posterior)
    caveat = orientation_caveat(posterior, [*clim.fields, *overrides])
    if caveat:
        ds.attrs["orientation_caveat"] = caveat
    return ds


def orientation_caveat(posterior, fields) -> str:
    """What replacing the calibrated cos φ by ``fields`` (an incidence angle or cosine
    per condition) leaves behind, in words; "" when nothing.

    The range data fix only the product C·ρ·cos φ (PHYSICS.md §6). When cos φ and C or
    ρ were free in the calibration, each draw's C·ρ was determined jointly with that
    draw's cos φ: combining it with another cos φ carries the calibration's spread of
    cos φ (mostly prior) into C·ρ, and the result is not conditioned on the data.
    The draws are used as they are (nothing is rescaled); the attribute says so."""
    if "cos_phi" not in overridden_params(tuple(fields)):
        return ""
    free = json.loads(posterior.attrs.get("free_parameters", "[]"))
    partners = [v for v in RIDGE_PARAMETERS if v != "cos_phi" and v in free]
    if "cos_phi" not in free or not partners:
        return ""
    which = [f for f in fields if "cos_phi" in overridden_params((f,))]
    return (
        f"{', '.join(which)} replaces each draw's cos_phi, but the calibration determined "
        f"only C·rho·cos_phi: each draw's {'·'.join(partners)} belongs to its own cos_phi, "
        "so the band carries the calibrated cos_phi's spread into the product; calibrate "
        "with cos_phi fixed (no cos_phi prior, the scene's incidence) to vary the incidence"
    )


def _setup(posterior, clim: Climatology, scene, overrides, p, draws: dict, devices, knobs):
    """The checked plan (draws without the parameters the climatology sets) and the
    solver keywords."""
    plan = make_plan(
        posterior,
        scene,
        overrides,
        **draws,
        devices=devices,
        knobs=knobs,
        extra_fields=tuple(clim.fields),
    )
    clim.check(plan.scene)
    steps, has_sigma = plan.knobs["newton_steps"], "sigma_obs" in plan.draws
    return plan, {"p": p, "newton_steps": steps, "has_sigma": has_sigma}


def _run(plan: Plan, clim: Climatology, kw, ranges_m, lv, method, bins, condition_chunk, progress):
    """The exact path where it holds (or is asked for), else the histograms: (grid,
    per-draw curves (S, J), r_a (L, S), its rel. error bound, the method attributes)."""
    exact, reason = exact_path(clim, plan.scene, kw["p"])
    if method == "exact" and not exact:
        raise ForecastError(f"method='exact': not applicable ({reason})")
    if method == "histogram":
        exact, reason = False, "method='histogram' requested"
    if exact:
        bar = progress_bar(progress, len(list(plan.chunks())))
        per_draw, r_a, grid = exact_blocks(plan, clim, _draw_chunk, kw, ranges_m, lv, bar)
        bar.close()
        err = np.zeros_like(r_a)
    else:
        conds = _conditions(clim, plan, condition_chunk)
        edges, grid = _edges(plan, conds, kw, ranges_m, bins)
        curves, rs, widths = _blocks(plan, conds, kw, edges, grid, lv, progress)
        per_draw = np.concatenate(curves, axis=1).T  # (S, J)
        r_a = np.concatenate(rs, axis=1)
        err = np.expm1(np.concatenate(widths, axis=1))
    how = {"method": EXACT if exact else HISTOGRAM, "method_reason": reason, "bins": bins}
    return grid, per_draw, r_a, err, how


def _blocks(plan: Plan, conds, kw, edges, grid, lv, progress):
    """Every (draw chunk × condition chunk) block: per-draw curves, r_a and bin widths."""
    dt = plan.knobs["dtype"]
    ej = jnp.asarray(edges, dt)
    out_idx = jnp.asarray(np.searchsorted(edges, grid))
    curves, rs, widths = [], [], []
    bar = progress_bar(progress, len(conds) * len(list(plan.chunks())))
    for start, stop, pad in plan.chunks():
        scene_s, sig = _draw_chunk(plan, start, stop, pad)
        acc = tuple(
            shard(x, plan.devices)
            for x in (
                jnp.zeros((edges.size + 1, plan.chunk), dt),
                jnp.full(plan.chunk, jnp.inf, dt),
                jnp.full(plan.chunk, -jnp.inf, dt),
                jnp.zeros(plan.chunk, jnp.int32),
            )
        )
        for cond, w in conds:
            acc = _accumulate(scene_s, cond, sig, w, ej, acc, **kw)
            bar.update(1)
        if int(jnp.sum(acc[3])):
            raise ForecastError(
                f"availability: {int(jnp.sum(acc[3]))} non-finite ranges (solver failure)"
            )
        c, r, wd = _finish(acc[0], acc[1], acc[2], ej, out_idx, jnp.asarray(lv, dt))
        n = stop - start
        curves.append(np.asarray(c)[:, :n])
        rs.append(np.asarray(r)[:, :n])
        widths.append(np.asarray(wd)[:, :n])
    bar.close()
    return curves, rs, widths


def _dataset(
    plan, clim, grid, per_draw, r_a, err, lv, p, credibility, quantiles, method, group, posterior
):
    a = 0.5 * (1.0 - credibility)
    q = np.asarray(quantiles, float)
    s = per_draw.shape[0]
    dv = {
        "availability": (["range_m"], per_draw.mean(axis=0)),
        "availability_lo": (["range_m"], np.quantile(per_draw, a, axis=0)),
        "availability_hi": (["range_m"], np.quantile(per_draw, 1.0 - a, axis=0)),
        "availability_mc_se": (
            ["range_m"],
            per_draw.std(axis=0, ddof=1) / math.sqrt(s) if s > 1 else np.full(grid.size, np.nan),
        ),
        "availability_draws": (["sample", "range_m"], per_draw),
        "range_at_availability_m": (["level", "sample"], r_a),
        "range_at_availability_rel_error": (["level", "sample"], err),
        "range_at_availability_quantiles": (["quantile", "level"], np.quantile(r_a, q, axis=1)),
    }
    coords = {"range_m": grid, "level": lv, "quantile": q, **dict(plan.scalars)}
    w = clim.weights
    ds = xr.Dataset(dv, coords)
    ds.attrs.update(
        {
            "quantity": "max_range" if p is None else "range_at_pd",
            "p": -1.0 if p is None else float(p),
            "credibility": float(credibility),
            "scene": plan.scene.config.name,
            "draws": int(plan.n),
            "group": json.dumps(check_group(posterior, group)),
            "climatology": clim.source,
            "climatology_fields": ", ".join(clim.fields),
            "conditions": int(clim.size),
            "zero_weight_conditions": int(np.sum(w == 0)),
            "weight_total": float(w.sum()),
            "method": method["method"],
            "method_reason": method["method_reason"],
            "bins": int(method["bins"]) if method["method"] == HISTOGRAM else "n/a",
            "range_at_availability_rel_error_max": float(err.max()),
            **plan.knobs,
            "availability_definition": "A_s(R) = sum_t w_t 1[R_st >= R] / sum_t w_t per "
            "posterior draw s (R_st reported "
            + ("R_max" if p is None else f"R at P_d = {p:g}")
            + ")",
            "availability_band": f"{credibility:.0%} credible band of A_s(R) over the draws",
            "availability_mc_se_definition": "sd over draws of A_s(R) / sqrt(draws)",
            "range_at_availability_method": range_at_availability_method(method),
        }
    )
    return ds
