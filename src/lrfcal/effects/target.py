"""Fraction of the beam power that lands on the target, F(R) (PHYSICS.md §2).

=========== ============================ =============================================
target      flat-top cone, radius w       Gaussian beam, 1/e² radius w
=========== ============================ =============================================
extended    1                             1
circle r    min(1, r²/w²)                 1 - exp(-2r²/w²)                       K(18)
ellipse a,b min(1, ab/w²)                 1 - <exp(-2ρ(ψ)²/w²)>_ψ (trapezoid in ψ)
rectangle   min(1, 4ab/(πw²))  V(14)      erf(√2a/w) erf(√2b/w)          (exact)
=========== ============================ =============================================

With ``tilt_shrinks_target`` the incidence cosine foreshortens one axis: the height of
a rectangle, the second semi-axis of an ellipse, and one radius of a circle (which then
becomes an ellipse). Everything is computed in log space; ``1 - exp(-x)`` is never
formed (see :func:`lrfcal.special.log1mexp`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from lrfcal.effects.beam import log_beam_radius_sq
from lrfcal.special import log1mexp, log_erf


def _tilted(scene) -> bool:
    return scene.config.tilt_shrinks_target


def _ellipse_axes(scene):
    """Semi-axes (a, b) of the target's projection when it is elliptical, else None."""
    p, cfg = scene.params, scene.config
    if cfg.shape == "ellipse":
        a, b = p["semi_a_m"], p["semi_b_m"]
    elif cfg.shape == "circle" and _tilted(scene):
        a, b = p["radius_m"], p["radius_m"]
    else:
        return None
    if _tilted(scene):
        b = b * p["cos_phi"]
    return a, b


def _rect_half(scene):
    p = scene.params
    a, b = 0.5 * p["width_m"], 0.5 * p["height_m"]
    if _tilted(scene):
        b = b * p["cos_phi"]
    return a, b


def projected_area(scene):
    """Area of the target's projection onto the beam-normal plane [m²] (V(6)-(7))."""
    shape = scene.config.shape
    if shape == "extended":
        return None
    if shape == "rectangle":
        a, b = _rect_half(scene)
        return 4.0 * a * b
    ax = _ellipse_axes(scene)
    if ax is not None:
        return math.pi * ax[0] * ax[1]
    return math.pi * jnp.square(scene.params["radius_m"])


def inscribed_radius(scene):
    """Radius of the largest centred disc inside the projection [m] (bracket bound)."""
    shape = scene.config.shape
    if shape == "extended":
        return None
    if shape == "rectangle":
        return jnp.minimum(*_rect_half(scene))
    ax = _ellipse_axes(scene)
    if ax is not None:
        return jnp.minimum(*ax)
    return scene.params["radius_m"]


def _log_ellipse_quadrature(a, b, log_w2, n: int):
    """log of 1 - mean_ψ exp(-2ρ(ψ)²/w²), midpoint (= periodic trapezoid) rule.

    ρ(ψ)² = a²b²/(b²cos²ψ + a²sin²ψ) has period π and mirror symmetry, so ``n`` midpoints
    on a quarter period equal the trapezoid rule with 4n nodes on [0, 2π).
    """
    psi = (jnp.arange(n, dtype=log_w2.dtype) + 0.5) * (0.5 * math.pi / n)
    c2, s2 = jnp.square(jnp.cos(psi)), jnp.square(jnp.sin(psi))
    a2 = jnp.square(a)[..., None]
    b2 = jnp.square(b)[..., None]
    log_rho2 = jnp.log(a2) + jnp.log(b2) - jnp.log(b2 * c2 + a2 * s2)
    x = jnp.exp(jnp.log(2.0) + log_rho2 - log_w2[..., None])
    return jnp.log(jnp.mean(-jnp.expm1(-x), axis=-1))


def log_fraction_on_target(scene, log_r):
    """log F(R) for log R [log m]. Returns None for an extended target (F = 1)."""
    cfg, p = scene.config, scene.params
    if cfg.shape == "extended":
        return None
    log_w2 = log_beam_radius_sq(scene, log_r)
    if cfg.beam == "flat_top":
        log_f = jnp.log(projected_area(scene)) - math.log(math.pi) - log_w2
        return jnp.minimum(log_f, 0.0) if cfg.flat_top_cap else log_f
    if cfg.shape == "rectangle":
        a, b = _rect_half(scene)
        half_log_w2 = 0.5 * log_w2
        ua = jnp.exp(jnp.log(math.sqrt(2.0) * a) - half_log_w2)
        ub = jnp.exp(jnp.log(math.sqrt(2.0) * b) - half_log_w2)
        return log_erf(ua) + log_erf(ub)
    ax = _ellipse_axes(scene)
    if ax is None:  # untilted circle, K(18)
        return log1mexp(jnp.exp(math.log(2.0) + 2.0 * jnp.log(p["radius_m"]) - log_w2))
    a, b = ax
    if cfg.ellipse_method == "equal_area":
        return log1mexp(jnp.exp(math.log(2.0) + jnp.log(a) + jnp.log(b) - log_w2))
    log_w2 = jnp.broadcast_to(
        log_w2, jnp.broadcast_shapes(jnp.shape(log_w2), jnp.shape(a), jnp.shape(b))
    )
    return _log_ellipse_quadrature(a, b, log_w2, cfg.ellipse_nodes)


def far_field_coefficient(scene):
    """B with F ≤ min(1, B/R²) for every R, and F ~ B/R² far out [m²].

    Gaussian: B = 2A/(πθ_eff²) (the peak is twice the flat-top mean); flat-top:
    B = A/(πθ²), which makes √B Voxtel's R_OF, V(7).
    """
    from lrfcal.effects.beam import far_field_divergence_sq

    area = projected_area(scene)
    if area is None:
        return None
    factor = 2.0 if scene.config.beam == "gaussian" else 1.0
    return factor * area / (math.pi * far_field_divergence_sq(scene))
