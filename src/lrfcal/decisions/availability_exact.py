r"""The exact availability path: a climatology that varies only the extinction.

When every condition t differs from the others only in its one-way extinction σ_t
(``extinction_per_km`` / ``visibility_km`` columns; a visibility maps to σ_t once, through
the scene's own visibility model, :func:`lrfcal.effects.atmosphere.extinction_per_m`),
the two-way gain is G(R; σ) = G₀(R)·exp(−2σR) (PHYSICS.md §1; :func:`lrfcal.link.
log_gain` of the scene with zero extinction is log G₀), decreasing in R. The range of
draw s solves log G(R) = l_s, with l_s = log(S_th/S_tx) (:func:`lrfcal.link.
log_required_gain`), plus log(S/S_th) at P_d = p for R_p with a noise model
(:func:`lrfcal.detection.signal_ratio_at_probability`, as :func:`lrfcal.detection.
range_at_probability`). So for a true range R

.. math:: R_s(\sigma) \ge R \iff \sigma \le \sigma^*_s(R) = (\log G_{0,s}(R) - l_s)/(2R),

and A_s(R) = W(σ*_s(R)) with W(x) = Σ_t w_t 1[σ_t ≤ x]/Σ w_t, the weighted CDF of the
climatology's σ (sorted once): exact, no root solve. A reported range R maps to the
true one through :func:`lrfcal.inference.observation.true_range_m`; for R_p of a hard
threshold (R_p = R_max·k_s with k_s = exp(−σ_obs z_p), the ratio taken from
:func:`lrfcal.inference.observation.reported_range_at_probability`) R_p ≥ R ⇔
R_max ≥ R/k_s.

W is a right-continuous step function, so A_s(R) ≥ a ⇔ σ*_s(R) ≥ σ_(a), the smallest
σ_t with W(σ_t) ≥ a (the weighted quantile), ⇔ R_s(σ_(a)) ≥ R: the range reached with
availability a, sup{R : A_s(R) ≥ a}, is R_s(σ_(a)), one solve per draw and level.

Where the closed form does not hold (:func:`exact_path`: another field varies, or R_p
with random-offset pointing jitter, whose P_d depends on R beyond the signal ratio), the
caller falls back to the histogram path of :mod:`lrfcal.decisions.availability`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from lrfcal.decisions.climatology import Climatology
from lrfcal.detection import signal_ratio_at_probability
from lrfcal.effects.atmosphere import extinction_per_m
from lrfcal.forecast import ForecastError
from lrfcal.inference.observation import (
    log_reported_max_range,
    reported_range_at_probability,
    true_range_m,
)
from lrfcal.link import log_gain, log_required_gain
from lrfcal.scene import Scene, resolve_field, with_params

__all__ = [
    "ATMOSPHERE_FIELDS",
    "exact_path",
    "exact_blocks",
    "extinction_cdf",
    "progress_bar",
    "range_at_availability_method",
    "reported_ranges",
]

#: the climatology fields that only set the extinction σ
ATMOSPHERE_FIELDS = frozenset({"atmosphere.extinction_per_km", "atmosphere.visibility_km"})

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
    """(sorted σ_t [m^-1], cumulative weights, condition index of each) over the
    positive-weight conditions; σ from the scene's own atmosphere model."""
    keep = np.flatnonzero(clim.weights > 0)
    vals = {k: jnp.asarray(np.asarray(v, float)[keep], dtype) for k, v in clim.fields.items()}
    sig = np.broadcast_to(
        np.asarray(extinction_per_m(with_params(scene, **vals)), float), keep.shape
    )
    order = np.argsort(sig, kind="stable")
    return sig[order], np.cumsum(clim.weights[keep][order]), keep[order]


def _level_conditions(clim: Climatology, cw, idx, levels):
    """The condition of σ_(a) per level a (smallest σ_t with W(σ_t) ≥ a), then those of
    the largest and the smallest σ (the bounds of the default grid): {field: (L+2, 1)}."""
    a = cw / cw[-1]
    pick = [int(np.argmax(a >= lv)) for lv in levels]  # a[-1] = 1 > lv: always found
    rows = idx[[*pick, -1, 0]]
    return {k: np.asarray(v, float)[rows][:, None] for k, v in clim.fields.items()}


def _clear(scene: Scene) -> Scene:
    """The scene with zero extinction: its log G is log G₀."""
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
def _curve(scene, level, scale, ranges, sig_sorted, cw):
    """A_s at the reported ``ranges`` (J, S) = W(σ*_s(R))."""
    clear = _clear(scene)
    r = true_range_m(clear, ranges[:, None] / scale)
    star = (log_gain(clear, r) - level) / (2.0 * r)
    star = jnp.where(level == -jnp.inf, jnp.inf, star)  # P_d >= p at any signal
    k = jnp.searchsorted(sig_sorted, star, side="right")
    return jnp.where(k > 0, cw[jnp.maximum(k - 1, 0)], 0.0) / cw[-1]


def exact_blocks(plan, clim: Climatology, draw_chunk, kw: dict, ranges_m, levels, progress):
    """Per-draw curves (S, J), r_a (L, S) and the output grid by the exact path.

    ``draw_chunk(plan, start, stop, pad)`` gives (scene with draws, σ_obs draws);
    ``kw``: p, newton_steps, has_sigma. The default grid: 200 log-spaced ranges from half
    the smallest to twice the largest R_s over every draw and condition."""
    dt = plan.knobs["dtype"]
    sig_sorted, cw, idx = extinction_cdf(clim, plan.scene, dt)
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
    sj, cj = jnp.asarray(sig_sorted, dt), jnp.asarray(cw, dt)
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
