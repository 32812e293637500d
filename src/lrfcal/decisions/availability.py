r"""Site availability over a climatology: how often a range is reached.

For each posterior draw s and condition t of a :class:`~lrfcal.decisions.climatology.
Climatology` (weights w_t) let R_{s,t} be the reported model R_max of draw s in
condition t (or, with ``p``, the reported R_p where P_d = p: the receiver noise model,
or R_max·exp(−σ_obs z_p) for a hard threshold; :func:`lrfcal.inference.observation_model.
reported_range_at_probability`). Then

.. math:: A_s(R) = \sum_t w_t\,\mathbb 1[R_{s,t} \ge R] ig/ \sum_t w_t

is the share of time that range R is reached. Outputs: the posterior mean of A(R), its
credible band (quantiles over draws) and the Monte Carlo standard error of the mean,
sd_s(A_s(R))/√S (independent draws; for MCMC draws with ESS < S it is somewhat too
small); and the range reached with availability a, r_{a,s} = sup{R : A_s(R) ≥ a} (the
weighted (1 − a) quantile over t of R_{s,t}), with its posterior quantiles.

Two paths (``attrs["method"]``, with ``attrs["method_reason"]``):

* ``"exact extinction CDF"`` (below), when the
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

**The exact path**, when the climatology varies only the extinction.

When every condition t differs from the others only in its one-way extinction σ_t
(``extinction_per_km`` / ``visibility_km`` columns; a visibility maps to σ_t once, through
the scene's own visibility model, :func:`lrfcal.physics.atmosphere.extinction_per_m`),
the two-way gain is G(R; σ) = G₀(R)·exp(−2σR) (PHYSICS.md §1; :func:`lrfcal.physics.link.
log_gain` of the scene with zero extinction is log G₀), decreasing in R. The range of
draw s solves log G(R) = l_s, with l_s = log(S_th/S_tx) (:func:`lrfcal.physics.link.
log_required_gain`), plus log(S/S_th) at P_d = p for R_p with a noise model
(:func:`lrfcal.physics.detection.signal_ratio_at_probability`, as :func:`lrfcal.physics.detection.
range_at_probability`). So for a true range R

.. math:: R_s(\sigma) \ge R \iff \sigma \le \sigma^*_s(R) = (\log G_{0,s}(R) - l_s)/(2R),

and A_s(R) = W(σ*_s(R)) with W(x) = Σ_t w_t 1[σ_t ≤ x]/Σ w_t, the weighted CDF of the
climatology's σ (sorted once): exact, no root solve. A reported range R maps to the
true one through :func:`lrfcal.inference.observation_model.true_range_m`; for R_p of a hard
threshold (R_p = R_max·k_s with k_s = exp(−σ_obs z_p), the ratio taken from
:func:`lrfcal.inference.observation_model.reported_range_at_probability`) R_p ≥ R ⇔
R_max ≥ R/k_s.

W is a right-continuous step function, so A_s(R) ≥ a ⇔ σ*_s(R) ≥ σ_(a), the smallest
σ_t with W(σ_t) ≥ a (the weighted quantile), ⇔ R_s(σ_(a)) ≥ R: the range reached with
availability a, sup{R : A_s(R) ≥ a}, is R_s(σ_(a)), one solve per draw and level.

Where the closed form does not hold (:func:`exact_path`: another field varies, or R_p
with random-offset pointing jitter, whose P_d depends on R beyond the signal ratio), the
caller falls back to the histogram path.

The tidy table, the writer (netCDF/CSV) and the plot at the end of this module read
only the Dataset that :func:`availability` makes.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from lrfcal._io import atomic_netcdf
from lrfcal.decisions.climatology import Climatology, load_climatology
from lrfcal.errors import ForecastError
from lrfcal.forecasting.request import (
    Plan,
    check_group,
    check_request,
    make_plan,
    overridden_params,
    pad_draws,
    shard,
)
from lrfcal.inference.observation_model import (
    log_reported_max_range,
    reported_range_at_probability,
    true_range_m,
)
from lrfcal.inference.posterior import as_posterior
from lrfcal.physics.atmosphere import extinction_per_m
from lrfcal.physics.detection import signal_ratio_at_probability
from lrfcal.physics.link import log_gain, log_required_gain
from lrfcal.scene.fields import fields_setting
from lrfcal.scene.parameters import PHYSICAL_PARAMETERS, RIDGE_PARAMETERS
from lrfcal.scene.scene import Scene, resolve_field, with_params

__all__ = [
    "ATMOSPHERE_FIELDS",
    "exact_path",
    "exact_blocks",
    "extinction_cdf",
    "progress_bar",
    "range_at_availability_method",
    "reported_ranges",
    "availability",
    "orientation_caveat",
    "plot_availability",
    "availability_table",
    "format_availability",
    "write_availability",
]


#: the climatology fields that only set the extinction σ (those that set α in the scene
#: schema)
ATMOSPHERE_FIELDS = frozenset(fields_setting("alpha_per_km"))


EXACT = "exact extinction CDF"


HISTOGRAM = "histogram"


def reported_ranges(scene: Scene, cond: dict, sigma, *, p, newton_steps: int, has_sigma: bool):
    """Reported R_max (``p`` None) or R_p [m] of ``scene`` with the fields ``cond`` set
    (broadcasts over the draws and the conditions); ``sigma``: σ_obs draws."""
    s = with_params(scene, **cond)
    if p is None:
        return jnp.exp(log_reported_max_range(s, newton_steps=newton_steps)[0])
    sig = sigma if has_sigma else None
    return reported_range_at_probability(s, p, sigma=sig, newton_steps=newton_steps)


def exact_path(clim: Climatology, scene: Scene, p: float | None) -> tuple[bool, str]:
    """(whether the exact extinction-CDF path applies, a one-line reason)."""
    other = sorted(k for k in clim.fields if resolve_field(k) not in ATMOSPHERE_FIELDS)
    if other:
        return False, f"the climatology varies {', '.join(other)}, not only the extinction"
    cfg = scene.config
    jitter = cfg.jitter and cfg.jitter_mode == "random_offset"
    if p is not None and "threshold_factor" in scene.params and jitter:
        return False, "random-offset pointing jitter: P_d depends on R beyond the signal ratio"
    return True, (
        "the climatology varies only the extinction: R_s(sigma) >= R <=> sigma <= "
        "(log G0_s(R) - log req_s)/(2R), closed form"
    )


def extinction_cdf(clim: Climatology, scene: Scene, dtype):
    """(sorted σ_t [m^-1], cumulative weights, condition index of each) over every
    condition; σ from the scene's own atmosphere model.

    Zero-weight conditions stay in: they add exact zeros to the cumulative weights, so
    W(x) is bit for bit that of the positive-weight conditions alone, and every
    climatology of T conditions gives arrays of one shape (one compiled program for
    all the sites of :func:`lrfcal.decisions.sitemap.availability_map`)."""
    vals = {k: jnp.asarray(np.asarray(v, float), dtype) for k, v in clim.fields.items()}
    ext = np.broadcast_to(
        np.asarray(extinction_per_m(with_params(scene, **vals)), float), clim.weights.shape
    )
    order = np.argsort(ext, kind="stable")
    return ext[order], np.cumsum(clim.weights[order]), order


def _level_conditions(clim: Climatology, cw, idx, levels):
    """The condition of σ_(a) per level a (smallest σ_t with W(σ_t) ≥ a: a condition of
    positive weight, where W steps up), then those of the largest and the smallest σ of
    positive weight (the bounds of the default grid): {field: (L+2, 1)}."""
    a = cw / cw[-1]
    pick = [int(np.argmax(a >= lv)) for lv in levels]  # a[-1] = 1 > lv: always found
    pos = np.flatnonzero(clim.weights[idx] > 0)
    rows = idx[[*pick, pos[-1], pos[0]]]
    return {k: np.asarray(v, float)[rows][:, None] for k, v in clim.fields.items()}


def _clear(scene: Scene) -> Scene:
    """The scene with zero extinction: its log G is log G₀ (a vacuum scene's own)."""
    if scene.atmosphere is None:
        return scene
    zero = jnp.zeros((), jnp.result_type(scene.params["tx_signal"], float))
    return with_params(scene, extinction_per_km=zero)


@functools.partial(jax.jit, static_argnames=("p", "newton_steps", "has_sigma", "noise"))
def _level_ranges(scene, cond, sigma, *, p, newton_steps, has_sigma, noise):
    """R_s at the level conditions (L+2, S) and the draw's required level and range
    scale (1, S) of the closed form."""
    kw = {"p": p, "newton_steps": newton_steps, "has_sigma": has_sigma}
    r = reported_ranges(scene, cond, sigma, **kw)
    clear = _clear(scene)
    level = log_required_gain(clear)
    scale = jnp.ones_like(level)
    if p is not None and noise:
        level = level + signal_ratio_at_probability(clear, p)
    elif p is not None and has_sigma:
        rmax = jnp.exp(log_reported_max_range(clear, newton_steps=newton_steps)[0])
        scale = reported_range_at_probability(clear, p, sigma=sigma, newton_steps=newton_steps)
        scale = scale / rmax
    return r, jnp.broadcast_to(level, sigma.shape), jnp.broadcast_to(scale, sigma.shape)


@jax.jit
def _curve(scene, level, scale, ranges, ext_sorted, cw):
    """A_s at the reported ``ranges`` (J, S) = W(σ*_s(R))."""
    clear = _clear(scene)
    r = true_range_m(clear, ranges[:, None] / scale)
    star = (log_gain(clear, r) - level) / (2.0 * r)
    star = jnp.where(level == -jnp.inf, jnp.inf, star)  # P_d >= p at any signal
    k = jnp.searchsorted(ext_sorted, star, side="right")
    return jnp.where(k > 0, cw[jnp.maximum(k - 1, 0)], 0.0) / cw[-1]


def exact_blocks(plan, clim: Climatology, draw_chunk, kw: dict, ranges_m, levels, progress):
    """Per-draw curves (S, J), r_a (L, S) and the output grid by the exact path.

    ``draw_chunk(plan, start, stop, pad)`` gives (scene with draws, σ_obs draws);
    ``kw``: p, newton_steps, has_sigma. The default grid: 200 log-spaced ranges from half
    the smallest to twice the largest R_s over every draw and condition."""
    dt = plan.knobs["dtype"]
    ext_sorted, cw, idx = extinction_cdf(clim, plan.scene, dt)
    cond = {k: jnp.asarray(v, dt) for k, v in _level_conditions(clim, cw, idx, levels).items()}
    chunks = list(plan.chunks())
    parts = []
    for start, stop, pad in chunks:
        scene_s, sig = draw_chunk(plan, start, stop, pad)
        out = _level_ranges(scene_s, cond, sig, noise=plan.noise, **kw)
        parts.append((scene_s, *(np.asarray(x)[:, : stop - start] for x in out), out[1:]))
    r_all = np.concatenate([x[1] for x in parts], axis=1)
    bad = ~(np.isfinite(r_all) & (r_all > 0))
    if bad.any():
        raise ForecastError(f"availability: {int(bad.sum())} non-finite ranges (solver failure)")
    if ranges_m is None:
        ranges_m = np.geomspace(0.5 * r_all[-2:].min(), 2.0 * r_all[-2:].max(), 200)
    rj = jnp.asarray(ranges_m, dt)
    sj, cj = jnp.asarray(ext_sorted, dt), jnp.asarray(cw, dt)
    curves = []
    for (start, stop, _), (scene_s, *_, dev) in zip(chunks, parts, strict=True):
        curves.append(np.asarray(_curve(scene_s, dev[0], dev[1], rj, sj, cj))[:, : stop - start])
        progress.update(1)
    return np.concatenate(curves, axis=1).T, r_all[: len(levels)], np.asarray(ranges_m)


def progress_bar(on: bool, total: int):
    """A tqdm bar of ``total`` blocks, or a silent stand-in."""
    if on:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc="availability", unit="block")

    class _Null:
        def update(self, n):
            pass

        def close(self):
            pass

    return _Null()


def range_at_availability_method(method: dict) -> str:
    """The ``range_at_availability_method`` attribute for ``method`` (method, bins)."""
    if method["method"] == EXACT:
        return (
            "sup{R: A_s(R) >= a} = R_s at the weighted quantile sigma_(a) of the "
            "climatology's extinction (one solve per draw and level; exact to the solver)"
        )
    bins = method["bins"]
    return (
        f"sup{{R: A_s(R) >= a}} from per-draw weighted histograms on {bins} log-spaced "
        "edges (+ the output ranges), log-linear in the bin; rel. error <= "
        "range_at_availability_rel_error"
    )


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
        posterior: a DataTree from :func:`lrfcal.calibrate` / :func:`lrfcal.read_posterior`,
            or the path of a posterior file.
        climatology: a :class:`Climatology`, a CSV path, a pandas DataFrame or xarray
            Dataset with the CSV's columns, or a distribution spec
            (:mod:`lrfcal.decisions.climatology`).
        scene: the scene (default: the calibrated one).
        ranges_m: reported ranges [m] of the curve (default: 200 log-spaced over the
            fine edges).
        levels: availabilities a in (0, 1) for ``range_at_availability_m``.
        p: use R_p (P_d = p) instead of R_max.
        credibility: two-sided level of the band of A(R).
        quantiles: posterior quantiles of the range at each availability.
        group, max_draws, seed, devices, newton_steps, dtype, ellipse_nodes, fading_nodes: as
            :func:`lrfcal.forecast`.
        chunk, condition_chunk: draws and conditions per compiled block.
        bins: fine log-range edges of the per-draw histograms (error of r_a; the
            histogram path only).
        method: ``"auto"`` (the exact extinction-CDF path where it holds,
            :func:`lrfcal.decisions.availability.exact_path`, else the
            histograms), ``"exact"`` (an error where it does not hold) or
            ``"histogram"``. ``attrs["method"]`` and ``attrs["method_reason"]`` say
            which ran and why.
        nodes: quantile nodes of a distribution spec.
        progress: show a progress bar.
        overrides: scalar scene fields for every condition (no sweeps).
    """
    posterior = as_posterior(posterior, ForecastError)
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
        from lrfcal.inference.simulate import write_csv_atomic

        note = f"lrfcal availability: climatology = {ds.attrs.get('climatology')}"
        for key in ("posterior_gate", "orientation_caveat"):
            if ds.attrs.get(key):
                note += f"; {key} = {ds.attrs[key]}"
        write_csv_atomic(availability_table(ds), path, note)
        return path
    return atomic_netcdf(path, ds)


def plot_availability(ds: xr.Dataset):
    """A(R) (mean and credible band) against range, with the range reached at each
    availability level (posterior median) marked on both axes."""
    import matplotlib.pyplot as plt

    from lrfcal.report.figures import label, plain_log_axis

    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    r = ds.range_m.values / 1e3
    c = f"{float(ds.attrs['credibility']):.0%}"
    ax.fill_between(
        r, ds.availability_lo, ds.availability_hi, alpha=0.25, lw=0, label=f"{c} credible band"
    )
    ax.plot(r, ds.availability, color="C0", label="posterior mean")
    for i, lev in enumerate(ds.level.values):
        med = float(ds["range_at_availability_m"].sel(level=lev).median()) / 1e3
        col = f"C{i + 1}"
        ax.axhline(lev, color=col, ls=":", lw=1)
        ax.axvline(med, color=col, ls="--", lw=1, label=f"{lev:.0%} of the time: {med:.2f} km")
    plain_log_axis(ax, r)
    ax.set_xlabel(label("range_km"))
    what = "R_max" if ds.attrs["quantity"] == "max_range" else f"R(P_d = {ds.attrs['p']:g})"
    ax.set_ylabel(f"availability: share of time {what} ≥ R")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(
        f"Site availability over {ds.attrs['conditions']} conditions\n"
        f"(dashed: range reached that share of the time, posterior median)",
        fontsize=9,
    )
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    return fig
