r"""Detection probability, false-alarm rate and the range at a given P_d.

Gaussian receiver noise of standard deviation S_th/N_f (PHYSICS.md §3):

.. math::  P_d = \Phi\big(N_f\,(S/S_{th} - 1)\big)

which is 50 % at the threshold (V, "Radiometric Model"). With signal fading (a
mean-one factor u), :math:`P_d = E_u[\Phi(N_f(uS/S_{th}-1))]`:

* log-normal scintillation of index σ_I²: :math:`\ln u \sim N(-s^2/2, s^2)`,
  :math:`s^2 = \ln(1+\sigma_I^2)`, by Gauss-Hermite quadrature;
* gamma speckle with M modes: :math:`u \sim \Gamma(M, 1/M)`, by generalised
  Gauss-Laguerre quadrature.

The node count is ``[receiver.fading] nodes``. Rice's false-alarm rate for Gaussian
noise of bandwidth B is :math:`FAR \approx (B/\sqrt3)\,e^{-N_f^2/2}`.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.special

from lrfcal.link import log_gain, log_required_gain
from lrfcal.rmax import DEFAULT_NEWTON_STEPS, MaxRange, Status, solve_log_range
from lrfcal.scene import Scene, SceneError
from lrfcal.special import norm_cdf, norm_ppf

__all__ = [
    "detection_probability",
    "detection_probability_at_ratio",
    "false_alarm_rate",
    "range_at_probability",
    "signal_ratio_at_probability",
]


def _threshold_factor(scene: Scene):
    if "threshold_factor" not in scene.params:
        raise SceneError(
            f"{scene.config.source_path}: receiver.threshold_factor: needed for "
            "detection probability (the noise is S_th/N_f)"
        )
    return scene.params["threshold_factor"]


@functools.lru_cache(maxsize=64)
def _nodes(kind: str, n: int, modes: int):
    """Quadrature nodes/weights for E[f(u)] over the fading law (weights sum to 1)."""
    if kind == "lognormal":
        t, w = np.polynomial.hermite.hermgauss(n)
        return math.sqrt(2.0) * t, w / math.sqrt(math.pi)
    x, w = scipy.special.roots_genlaguerre(n, modes - 1.0)
    return x / modes, w / math.gamma(modes)


def _fading_factors(scene: Scene):
    """(u_k, w_k) with E[f(u)] ≈ Σ w_k f(u_k); u_k has the parameters' shape + (n,)."""
    cfg, p = scene.config, scene.params
    z, w = _nodes(cfg.fading, cfg.fading_nodes, cfg.speckle_modes)
    if cfg.fading == "gamma":
        return jnp.asarray(z), jnp.asarray(w)
    s2 = jnp.log1p(p["scintillation_index"])[..., None]
    return jnp.exp(jnp.sqrt(s2) * z - 0.5 * s2), jnp.asarray(w)


def detection_probability_at_ratio(scene: Scene, ratio):
    """P_d for mean signal-to-threshold ratio S/S_th (fading as the scene names)."""
    nf = _threshold_factor(scene)
    ratio = jnp.asarray(ratio)
    if scene.config.fading is None:
        return norm_cdf(nf * (ratio - 1.0))
    u, w = _fading_factors(scene)
    return jnp.sum(w * norm_cdf(nf[..., None] * (u * ratio[..., None] - 1.0)), axis=-1)


def detection_probability(scene: Scene, range_m):
    """P_d(R) for range R [m]; broadcasts over ranges and parameters."""
    ratio = jnp.exp(log_gain(scene, range_m) - log_required_gain(scene))
    return detection_probability_at_ratio(scene, ratio)


def false_alarm_rate(scene: Scene):
    """Rice's FAR ≈ (B/√3)·exp(-N_f²/2) [1/s]; needs receiver.bandwidth_MHz."""
    if "bandwidth_Hz" not in scene.params:
        raise SceneError(
            f"{scene.config.source_path}: receiver.bandwidth_MHz: needed for the false-alarm rate"
        )
    nf = _threshold_factor(scene)
    return scene.params["bandwidth_Hz"] / math.sqrt(3.0) * jnp.exp(-0.5 * jnp.square(nf))


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def _solve_ratio(scene: Scene, p, steps: int):
    # P_d(s) is increasing in s; Newton in log s from the no-fading answer, bisection-
    # safeguarded in [log 1e-6, log 1e6] (P_d at those ratios is 0 or 1 to round-off).
    nf = _threshold_factor(scene)
    s0 = jnp.clip(1.0 + norm_ppf(p) / nf, 1e-6, 1e6)
    lo = jnp.full(jnp.shape(s0), math.log(1e-6), s0.dtype)
    hi = jnp.full(jnp.shape(s0), math.log(1e6), s0.dtype)

    def f(v):
        return detection_probability_at_ratio(scene, jnp.exp(v)) - p

    def body(_, st):
        v, lo, hi = st
        g, dg = jax.jvp(f, (v,), (jnp.ones_like(v),))
        lo = jnp.where(g < 0, v, lo)
        hi = jnp.where(g > 0, v, hi)
        v_new = v - g / dg
        ok = jnp.isfinite(v_new) & (v_new > lo) & (v_new < hi)
        return jnp.where(ok, v_new, 0.5 * (lo + hi)), lo, hi

    v, _, _ = jax.lax.fori_loop(0, steps, body, (jnp.log(s0), lo, hi))
    return v


@_solve_ratio.defjvp
def _solve_ratio_jvp(steps, primals, tangents):
    scene, p = primals
    d_scene, d_p = tangents
    v = _solve_ratio(scene, p, steps)

    def f(s, pp, vv):
        return detection_probability_at_ratio(s, jnp.exp(vv)) - pp

    _, df_dp = jax.jvp(lambda s, pp: f(s, pp, v), (scene, p), (d_scene, d_p))
    _, df_dv = jax.jvp(lambda vv: f(scene, p, vv), (v,), (jnp.ones_like(v),))
    return v, -df_dp / df_dv


def signal_ratio_at_probability(scene: Scene, p, *, steps: int = 40):
    """log(S/S_th) at which P_d = p. Closed form without fading; else a 1-D root."""
    nf = _threshold_factor(scene)
    p = jnp.asarray(p, dtype=jnp.result_type(nf, float))
    if scene.config.fading is None:
        s = 1.0 + norm_ppf(p) / nf
        return jnp.where(s > 0, jnp.log(jnp.where(s > 0, s, 1.0)), -jnp.inf)
    return _solve_ratio(scene, p, steps)


def range_at_probability(scene: Scene, p, *, newton_steps: int = DEFAULT_NEWTON_STEPS) -> MaxRange:
    """R_p: the range where P_d(R) = p [m] (same solver as R_max, threshold scaled).

    Where P_d ≥ p holds at any positive signal (possible for small p without fading),
    range_m is inf with status NEVER_BELOW.
    """
    log_s = signal_ratio_at_probability(scene, p)
    never = ~jnp.isfinite(log_s)
    u, status = solve_log_range(scene, jnp.where(never, 0.0, log_s), newton_steps=newton_steps)
    status = jnp.where(never, Status.NEVER_BELOW, status).astype(jnp.int32)
    return MaxRange(jnp.where(never, jnp.inf, jnp.exp(u)), status)
