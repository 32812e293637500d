"""Beam size at range: w(R)² = w0² + (θR)² (K(14) far field when w0 = 0).

θ is the 1/e² half-angle divergence for a Gaussian beam, the cone half-angle for a
flat-top beam. Pointing jitter σ_p [rad, 1σ per axis] widens the *mean* intercepted
power of a Gaussian beam exactly as w_eff² = w² + 4(σ_p R)².
"""

from __future__ import annotations

import jax.numpy as jnp


def far_field_divergence_sq(scene):
    """θ_eff² = θ² + 4σ_p² [rad²]: the far-field growth rate of w_eff²."""
    p = scene.params
    th2 = jnp.square(p["divergence_rad"])
    if scene.config.jitter:
        th2 = th2 + 4.0 * jnp.square(p["jitter_rad"])
    return th2


def beam_radius_sq(scene, r):
    """w_eff(R)² [m²] for R [m], by products (the forward model's fast path)."""
    w2 = far_field_divergence_sq(scene) * jnp.square(r)
    if scene.config.waist:
        w2 = w2 + jnp.square(scene.params["waist_m"])
    return w2


def log_beam_radius_sq(scene, log_r):
    """log w_eff(R)² for log R [log m]; stable for any R (logaddexp with the waist)."""
    log_far = jnp.log(far_field_divergence_sq(scene)) + 2.0 * log_r
    if scene.config.waist:
        # w0 = 0 is allowed: log w0² = -inf there, with a zero (not 0·inf = nan) gradient
        w0 = scene.params["waist_m"]
        pos = w0 > 0
        log_w0_sq = jnp.where(pos, 2.0 * jnp.log(jnp.where(pos, w0, 1.0)), -jnp.inf)
        return jnp.logaddexp(log_w0_sq, log_far)
    return log_far
