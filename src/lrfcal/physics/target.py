"""Fraction of the beam power that lands on the target, F(R) (PHYSICS.md §2).

=========== ============================ =============================================
target      flat-top cone, radius w       Gaussian beam, 1/e² radius w
=========== ============================ =============================================
extended    1                             1
circle r    min(1, r²/w²)                 1 - exp(-2r²/w²)                       K(18)
ellipse a,b min(1, ab/w²)                 1 - <exp(-2ρ(ψ)²/w²)>_ψ  (quadrature)
rectangle   min(1, 4ab/(πw²))  V(14)      erf(√2a/w) erf(√2b/w)          (exact)
=========== ============================ =============================================

The flat-top column is the *capped* form (``flat_top_overlap = "capped"``, V(14)). It
overstates F where an oblong target is partly overfilled; ``"exact"`` (the default for
new scenes) uses the disc ∩ rectangle / ellipse area of :mod:`lrfcal.physics.overlap`.

With ``tilt_shrinks_target`` the incidence cosine foreshortens one axis: the height of
a rectangle, the second semi-axis of an ellipse, and one radius of a circle (which then
becomes an ellipse). Everything is computed in log space; ``1 - exp(-x)`` is never
formed (see :func:`lrfcal.physics.special.log1mexp`).

Each target is a small :class:`equinox.Module` (:class:`ExtendedTarget`,
:class:`CircleTarget`, :class:`EllipseTarget`, :class:`RectangleTarget`) holding its
half-axes [m] (already foreshortened): a tilted circle *is* an ellipse. F(R) is a
double dispatch: ``target.log_fraction(beam, log_r)`` asks the beam, which calls the
target's method for that beam (``gaussian_log_fraction``, ``flat_top_exact_log_fraction``
or the capped form from ``projected_area``). No string is compared while tracing;
:func:`target_component` reads the config once, and ``scene.target`` is that.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy import special as jsp_special

from lrfcal.physics.closed_form import log_underfill_range
from lrfcal.physics.overlap import log_ellipse_fraction, log_rectangle_fraction
from lrfcal.physics.special import log1mexp, log_erf

__all__ = [
    "ExtendedTarget",
    "CircleTarget",
    "EllipseTarget",
    "RectangleTarget",
    "target_component",
    "SolidFraction",
    "solid_fraction_component",
    "rectangle_half_sides",
    "projected_area",
    "inscribed_radius",
    "flat_top_overlap_is_exact",
    "fraction_on_target",
    "log_fraction_on_target",
    "far_field_coefficient",
]


class ExtendedTarget(eqx.Module):
    """A target larger than the beam at every range: F = 1, so every method is None."""

    def projected_area(self):
        return None

    def inscribed_radius(self):
        return None

    def fraction(self, beam, r):
        return None

    def log_fraction(self, beam, log_r):
        return None

    def far_field_coefficient(self, beam):
        return None

    def closed_form_exact(self, beam) -> bool:
        return True

    def bracket(self, beam, a, l_req, sigma, method: str):
        """The underfilled Lambert W form is exact: (lo, hi) = (u_UF, u_UF) [log m]."""
        u_uf = log_underfill_range(a, l_req, sigma)
        return u_uf, u_uf


class _FiniteTarget(eqx.Module):
    """What every finite target shares: the beam decides how F is formed."""

    #: Whether effects/overlap.py has the exact flat-top disc ∩ target area.
    has_exact_overlap: ClassVar[bool] = True

    def fraction(self, beam, r):
        """F(R) for R [m] where no log is needed, else None."""
        return beam.fraction(self, r)

    def log_fraction(self, beam, log_r):
        """log F(R) for log R [log m]."""
        return beam.log_fraction(self, log_r)

    def far_field_coefficient(self, beam):
        """B [m²] with F ≤ min(1, B/R²) and F ~ B/R² far out."""
        return beam.far_field_coefficient(self)

    def closed_form_exact(self, beam) -> bool:
        return beam.closed_form_exact(self)

    def bracket(self, beam, a, l_req, sigma, method: str):
        """(lo, hi) in log R around the root, from the beam's bounds on F."""
        return beam.bracket(self, a, l_req, sigma, method)


class CircleTarget(_FiniteTarget):
    """An untilted disc of radius ``radius_m`` [m] (K(18))."""

    radius_m: Any
    #: The capped flat-top form min(1, r²/w²) is already exact for a centred disc.
    has_exact_overlap: ClassVar[bool] = False

    def projected_area(self):
        return math.pi * jnp.square(self.radius_m)

    def inscribed_radius(self):
        return self.radius_m

    def gaussian_fraction(self, beam, r):
        """1 - exp(-2r²/w²) as -expm1(-x), x capped at 50 (F is 1 to round-off beyond)."""
        x = 2.0 * jnp.square(self.radius_m) / beam.radius_sq(r)
        return -jnp.expm1(-jnp.minimum(x, 50.0))

    def gaussian_log_fraction(self, beam, log_r):
        return _log1mexp_of_log(
            math.log(2.0) + 2.0 * jnp.log(self.radius_m) - beam.log_radius_sq(log_r)
        )


class EllipseTarget(_FiniteTarget):
    """An ellipse of semi-axes ``a``, ``b`` [m] (a tilted circle included).

    ``method``: "quadrature" (exact, ``nodes`` per rule) or "equal_area" (the circle of
    the same area, exact in both limits)."""

    a: Any
    b: Any
    method: str = eqx.field(static=True, default="quadrature")
    nodes: int = eqx.field(static=True, default=16)

    def projected_area(self):
        return math.pi * self.a * self.b

    def inscribed_radius(self):
        return jnp.minimum(self.a, self.b)

    def flat_top_exact_log_fraction(self, log_w2):
        return log_ellipse_fraction(self.a, self.b, log_w2)

    def gaussian_fraction(self, beam, r):
        if self.method != "equal_area":
            return None
        x = 2.0 * self.a * self.b / beam.radius_sq(r)
        return -jnp.expm1(-jnp.minimum(x, 50.0))

    def gaussian_log_fraction(self, beam, log_r):
        a, b = self.a, self.b
        if self.method == "equal_area":
            return _log1mexp_of_log(
                math.log(2.0) + jnp.log(a) + jnp.log(b) - beam.log_radius_sq(log_r)
            )
        log_w2 = beam.log_radius_sq(log_r)
        log_w2 = jnp.broadcast_to(
            log_w2, jnp.broadcast_shapes(jnp.shape(log_w2), jnp.shape(a), jnp.shape(b))
        )
        return _log_ellipse_quadrature(a, b, log_w2, self.nodes)


class RectangleTarget(_FiniteTarget):
    """A rectangle of half-width ``a`` and half-height ``b`` [m] (V(14))."""

    a: Any
    b: Any

    def projected_area(self):
        return 4.0 * self.a * self.b

    def inscribed_radius(self):
        return jnp.minimum(self.a, self.b)

    def flat_top_exact_log_fraction(self, log_w2):
        return log_rectangle_fraction(self.a, self.b, log_w2)

    def gaussian_fraction(self, beam, r):
        """erf(√2a/w)·erf(√2b/w), exact."""
        inv_w = jax.lax.rsqrt(beam.radius_sq(r))
        return jsp_special.erf(math.sqrt(2.0) * self.a * inv_w) * jsp_special.erf(
            math.sqrt(2.0) * self.b * inv_w
        )

    def gaussian_log_fraction(self, beam, log_r):
        half_log_w2 = 0.5 * beam.log_radius_sq(log_r)
        ua = jnp.exp(jnp.log(math.sqrt(2.0) * self.a) - half_log_w2)
        ub = jnp.exp(jnp.log(math.sqrt(2.0) * self.b) - half_log_w2)
        return log_erf(ua) + log_erf(ub)


Target = ExtendedTarget | CircleTarget | EllipseTarget | RectangleTarget


def target_component(params, config) -> Target:
    """The target a scene names, its half-axes from ``params`` [m]: with
    ``tilt_shrinks_target`` the incidence cosine foreshortens the second axis (the
    height of a rectangle, b of an ellipse, one radius of a circle, which then becomes
    an ellipse)."""
    shape, tilt = config.shape, config.tilt_shrinks_target
    if shape == "extended":
        return ExtendedTarget()
    if shape == "rectangle":
        a, b = 0.5 * params["width_m"], 0.5 * params["height_m"]
    elif shape == "ellipse":
        a, b = params["semi_a_m"], params["semi_b_m"]
    elif tilt:  # circle
        a, b = params["radius_m"], params["radius_m"]
    else:
        return CircleTarget(params["radius_m"])
    if tilt:
        b = b * params["cos_phi"]
    if shape == "rectangle":
        return RectangleTarget(a, b)
    return EllipseTarget(a, b, config.ellipse_method, config.ellipse_nodes)


class SolidFraction(eqx.Module):
    """The solid share f_solid [1] of a perforated target (trees, a net; PHYSICS.md §2):
    the return scales by it at every range."""

    value: Any

    def log_factor(self):
        """log f_solid."""
        return jnp.log(self.value)


def solid_fraction_component(params, config) -> SolidFraction | None:
    """The target's ``solid_fraction``, or None where it is whole."""
    if not config.solid_fraction:
        return None
    return SolidFraction(params["solid_fraction"])


def rectangle_half_sides(scene):
    """Half-width and half-height [m] of a rectangle target; the height foreshortened
    by cos φ when the scene tilts the target (``tilt_shrinks_target``)."""
    t = scene.target
    return t.a, t.b


def projected_area(scene):
    """Area of the target's projection onto the beam-normal plane [m²] (V(6)-(7)); None
    for an extended target."""
    return scene.target.projected_area()


def inscribed_radius(scene):
    """Radius of the largest centred disc inside the projection [m] (bracket bound)."""
    return scene.target.inscribed_radius()


def _log1mexp_of_log(log_x):
    """log(1 - e^{-x}) from log x, for any log x: the series log x - x/2 below x = 2e-9
    (where x itself may underflow), else log1mexp(x) with x capped at e^50, beyond which
    1 - e^{-x} is 1 to round-off (the cap keeps e^{log x} from overflowing into a nan
    gradient at close range)."""
    small = log_x < -20.0
    lx_small = jnp.where(small, log_x, -20.0)
    lx_big = jnp.minimum(jnp.where(small, 0.0, log_x), 50.0)
    return jnp.where(small, lx_small - 0.5 * jnp.exp(lx_small), log1mexp(jnp.exp(lx_big)))


def _ellipse_switch(n: int) -> float:
    """a/w above which the Gauss-Hermite rule replaces the periodic one (n = ellipse_nodes).

    Measured against mpmath: the periodic rule with 2n midpoints is at round-off up to
    a/w ≈ 0.44n + 0.3; the Gauss-Hermite rule has error ~exp(-2(a/w)²), round-off from
    a/w ≈ 4.5. Worst relative error over all a, b, w: 1e-6 (n = 4), 5e-13 (n = 8),
    round-off (n ≥ 10)."""
    return min(4.5, max(1.5, 0.44 * n + 0.3))


def _erf_over_x(z):
    """erf(z)/z for z ≥ 0, finite at 0 (series 2/√π·(1 - z²/3) below 1e-4)."""
    small = z < 1e-4
    z_safe = jnp.where(small, 1.0, z)
    series = (2.0 / math.sqrt(math.pi)) * (1.0 - jnp.square(z) / 3.0)
    return jnp.where(small, series, jsp_special.erf(z_safe) / z_safe)


def _log_ellipse_quadrature(a, b, log_w2, n: int):
    r"""log F for a Gaussian beam (1/e² radius w) centred on an ellipse, semi-axes a, b.

    F = P(X²/a² + Y²/b² ≤ 1) for X, Y iid N(0, w²/4), which equals PHYSICS.md's
    :math:`1 - (1/2π)\int_0^{2π} \exp(-2ρ(ψ)^2/w^2)\,dψ`. That polar form is *not* used:
    for an elongated ellipse (a ≫ b, e.g. a circle at grazing incidence) its integrand
    has poles at Im ψ ≈ b/a and needs ≫ a/b nodes. Conditioning on X instead, with a ≥ b
    the long semi-axis,

    .. math:: F = \int_{-a}^{a} φ_{w/2}(x)\,
              \operatorname{erf}\big(\sqrt2\,b\sqrt{1 - x^2/a^2}/w\big)\,dx,

    whose difficulty depends on a/w only, never on b/a:

    * a/w ≤ κ (far and crossover): x = a sin θ gives an entire π-periodic integrand,
      :math:`F = 2\,(ab/w^2)\,\langle 2\cos^2θ\, e^{-2a^2\sin^2θ/w^2}\,
      \tfrac{\sqrt\pi}{2}\tfrac{\operatorname{erf}(z)}{z}\rangle_θ`, z = √2 b cos θ/w,
      by 2n midpoints on [0, π/2] (the trapezoid rule on the period: geometric
      convergence). Written as 2ab/w² times a mean that tends to 1, it stays accurate
      in log space however small F is.
    * a/w > κ (near): Gauss-Hermite in x with 2n nodes (n by symmetry); the square-root
      kink of the integrand at |x| = a lies ≥ √2·κ standard deviations out.

    Both rules are evaluated (branch-free) and selected with a double ``where``.
    κ = :func:`_ellipse_switch` (4.5 for n ≥ 10); with n ≥ 10 the relative error is at
    round-off for every a, b, w (tests/physics/test_link.py checks it against mpmath).
    """
    dtype = log_w2.dtype
    log_w = 0.5 * log_w2
    log_k = jnp.log(jnp.maximum(a, b)) - log_w  # log(a/w), a the long semi-axis
    log_beta = jnp.log(jnp.minimum(a, b)) - log_w  # log(b/w)
    near = log_k > math.log(_ellipse_switch(n))

    # Far/crossover rule on safe inputs (a/w := 1 where not selected; b/w ≤ a/w kept).
    log_k_f = jnp.where(near, 0.0, log_k)
    log_beta_f = jnp.where(near, log_beta - log_k, log_beta)
    m = 2 * n
    theta = (np.arange(m) + 0.5) * (0.5 * math.pi / m)
    c = jnp.asarray(np.cos(theta), dtype)
    s = jnp.asarray(np.sin(theta), dtype)
    k_f, beta_f = jnp.exp(log_k_f)[..., None], jnp.exp(log_beta_f)[..., None]
    terms = (
        jnp.square(c)
        * jnp.exp(-2.0 * jnp.square(k_f * s))
        * _erf_over_x(math.sqrt(2.0) * beta_f * c)
    )
    # 2ab/w² · mean(2 cos²θ e^{..} (√π/2) erf(z)/z): the mean -> 1 as w -> ∞.
    log_far = (
        math.log(2.0)
        + log_k_f
        + log_beta_f
        + jnp.log(math.sqrt(math.pi) * jnp.mean(terms, axis=-1))
    )

    # Near rule on safe inputs (a/w := 2κ where not selected).
    log_k_n = jnp.where(near, log_k, math.log(2.0 * _ellipse_switch(n)))
    log_beta_n = jnp.where(near, log_beta, log_beta - log_k + log_k_n)
    z, wz = np.polynomial.hermite.hermgauss(m)
    z = jnp.asarray(z[n:], dtype)  # the n positive nodes; the rule is symmetric
    wz = jnp.asarray(2.0 * wz[n:] / math.sqrt(math.pi), dtype)
    t2 = jnp.square(z / (math.sqrt(2.0) * jnp.exp(log_k_n)[..., None]))  # (x/a)², x = (w/√2) z
    inside = t2 < 1.0
    root = jnp.where(inside, jnp.sqrt(jnp.where(inside, 1.0 - t2, 1.0)), 0.0)
    arg = math.sqrt(2.0) * jnp.exp(log_beta_n)[..., None] * root
    log_near = jnp.log(jnp.sum(wz * jsp_special.erf(arg), axis=-1))

    return jnp.where(near, log_near, log_far)


def flat_top_overlap_is_exact(scene) -> bool:
    """Whether F(R) of this flat-top scene is the exact disc ∩ target area
    (effects/overlap.py) rather than min(1, A/πw²). A centred, untilted circle needs no
    special case: there the capped form is exact."""
    target = scene.target
    return isinstance(target, _FiniteTarget) and scene.beam.overlap_is_exact(target)


def fraction_on_target(scene, r):
    """F(R) itself for R [m], where a closed form exists and no log is needed: the
    Gaussian beam on a circle, an equal-area ellipse or a rectangle. None otherwise
    (extended target, flat-top beam, quadrature ellipse: see
    :func:`log_fraction_on_target`). The link folds it into one log with Ω(R), so the
    hot path costs two transcendental calls (expm1, log) per range.

    ``1 - e^{-x}`` is formed as ``-expm1(-x)`` (exact in relative terms for small x),
    with x capped at 50 (beyond, F is 1 to round-off and its gradient 0). x could only
    underflow ~1e150 target radii away.
    """
    return scene.target.fraction(scene.beam, r)


def log_fraction_on_target(scene, log_r):
    """log F(R) for log R [log m], accurate in relative terms for any R (log space).

    Returns None for an extended target (F = 1). The link's hot path uses
    :func:`fraction_on_target` where it exists, whose absolute error in log G is at
    round-off; this is the relative-accuracy form at both extremes (PHYSICS.md §8).
    """
    return scene.target.log_fraction(scene.beam, log_r)


def far_field_coefficient(scene):
    """B with F ≤ min(1, B/R²) for every R, and F ~ B/R² far out [m²]; None for an
    extended target.

    Gaussian: B = 2A/(πθ_eff²) (the peak is twice the flat-top mean); flat-top:
    B = A/(πθ²), which makes √B Voxtel's R_OF, V(7).
    """
    return scene.target.far_field_coefficient(scene.beam)
