r"""Maximum range: closed forms V(18)-(21), the unified root of G(R) = S_th/S_tx, and
Kruapech's operational coefficient K(25).

Closed forms
------------
With :math:`\log G = A - 2\log R + \log F(R) - 2\sigma R` and the two asymptotes
:math:`F = 1` (underfilled) and :math:`F = B/R^2` (overfilled),

.. math::

    R_{UF} = R_{UF,0}\,e^{-W_0(\sigma R_{UF,0})}, \qquad
    R_{OF} = R_{OF,0}\,e^{-W_0(\sigma R_{OF,0}/2)},

the stable forms of V(20)-(21) (exact at σ = 0, where they reduce to V(18)-(19)).

Unified solver
--------------
:math:`h(u) = \log G(e^u) - \log(S_{th}/S_{tx})` is strictly decreasing and, for
every beam/target model here, concave in :math:`u = \log R`. Since
:math:`F \le \min(1, B/R^2)`, the closed forms give an upper bound
:math:`u_{hi} = \log\min(R_{UF}, R_{OF})`; Newton from the right of the root of a
concave decreasing function converges monotonically. A lower bound from
:math:`F \ge \tfrac12\min(1, r_{in}^2/w^2)` (inscribed disc) safeguards each step
(bisection when Newton would leave the bracket). The step count is fixed, so the
solver is branch-free, vmaps and jits, and costs the same for every input.

Gradients come from the implicit function theorem,
:math:`du/dp = -(\partial h/\partial p)/(\partial h/\partial u)`, through a
``jax.custom_jvp``: nothing is unrolled, and it works under ``vmap``, ``pmap``
(numpyro's ``chain_method="parallel"``) and reverse mode.
"""

from __future__ import annotations

import enum
import functools
import math
import sys
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from lrfcal.counts import DEFAULT_NEWTON_STEPS, MAX_NEWTON_STEPS
from lrfcal.errors import SceneError
from lrfcal.physics.atmosphere import extinction_per_m
from lrfcal.physics.closed_form import BRACKETS
from lrfcal.physics.closed_form import log_overfill_range as _log_of
from lrfcal.physics.closed_form import log_underfill_range as _log_uf
from lrfcal.physics.link import (
    log_gain,
    log_gain_at_log_range,
    log_range_independent_gain,
    log_required_gain,
)
from lrfcal.physics.roots import implicit_root_tangent, safeguarded_newton, value_and_slope
from lrfcal.physics.target import far_field_coefficient

if TYPE_CHECKING:
    from lrfcal.scene.scene import Scene

__all__ = [
    "Status",
    "MaxRange",
    "ClosedForm",
    "max_range",
    "max_range_closed_form",
    "overfill_range",
    "crossover_range",
    "operational_coefficient",
    "MIN_PHYSICAL_RANGE_M",
    "check_newton_steps",
    "check_finite_root",
]

# DEFAULT_NEWTON_STEPS and MAX_NEWTON_STEPS, with their derivation: lrfcal.counts


def check_newton_steps(newton_steps, lo: int = 1) -> int:
    """``newton_steps`` as an int in [lo, :data:`MAX_NEWTON_STEPS`] (ValueError otherwise).
    Calibrations and the CLI need a step (``lo = 1``); :func:`max_range` also takes 0, the
    bracket's start alone, which the accuracy-vs-time benchmark times."""
    ok = isinstance(newton_steps, int) and not isinstance(newton_steps, bool)
    if not ok or not lo <= newton_steps <= MAX_NEWTON_STEPS:
        raise ValueError(
            f"newton_steps: expected an integer in [{lo}, {MAX_NEWTON_STEPS}], got {newton_steps!r}"
        )
    return newton_steps


#: Roots below this range [m] are flagged: the far-field model means nothing there.
MIN_PHYSICAL_RANGE_M = 1.0


class Status(enum.IntEnum):
    """Outcome of a range solve, elementwise. ``Status(code).message`` explains it."""

    SUCCESS = 0
    NOT_CONVERGED = 1
    NO_RETURN = 2
    BELOW_MIN_RANGE = 3
    NEVER_BELOW = 4

    @property
    def message(self) -> str:
        return {
            0: "converged",
            1: "the residual |log G - log(S_th/S_tx)| is above tolerance after the fixed "
            "Newton steps (increase newton_steps)",
            2: "no return at any range: C·ρ_eff = 0 (ρ = 0 or cos φ = 0 without a highlight);"
            " range_m is 0",
            3: f"the threshold exceeds the gain at every range above {MIN_PHYSICAL_RANGE_M} m;"
            " range_m is the mathematical root",
            4: "the requested detection probability is reached at any signal (range_m = inf)",
        }[int(self)]


class MaxRange(NamedTuple):
    """Result of :func:`max_range`.

    Attributes:
        range_m: the root R [m] (0 where status is NO_RETURN); broadcast shape of the
            scene's parameters.
        status: int array of :class:`Status` codes, same shape. Never a silent NaN.
    """

    range_m: jax.Array
    status: jax.Array


class ClosedForm(NamedTuple):
    """Result of :func:`max_range_closed_form`.

    Attributes:
        range_m: the closed-form range [m].
        valid: whether the regime assumed holds at that range (compared with the
            crossover range, as V warns).
        exact: whether, where valid, the closed form is the scene's exact answer
            (extended target, or a capped flat-top beam).
    """

    range_m: jax.Array
    valid: jax.Array
    exact: bool


def _bracket(scene: Scene, l_req, method: str = "fast"):
    """(lo, hi) in log R with h(lo) ≥ 0 ≥ h(hi); equal where the closed form is exact.

    Dispatched to the components: ``scene.target.bracket`` (extended: the exact form),
    which asks ``scene.beam.bracket`` for a finite target (effects/beam.py).

    Extended and flat-top targets: the exact Lambert W forms (lo = hi = the answer). A
    Gaussian beam: hi = min(u_UF, u_OF) bounds the root from above since F ≤ min(1, B/R²);
    lo comes from F ≥ ½·min(1, r_in²/w²). There the bracket need only be safe, so
    ``method`` picks how W0 is evaluated: ``"lambertw"`` (the exact W0, four calls, ~45 ns
    each), ``"fast"`` (default: hi from Winitzki + one Fritsch step with its margin, lo
    from W0(x) ≤ log1p(x)), ``"bounds"`` (hi from log1p(x) - log1p(log1p(x)) ≤ W0(x):
    cheapest, loosest; Newton then needs more steps). ``lrfcal bench`` (newton_steps)
    shows each method's cost against the steps it needs to reach round-off.
    """
    if method not in BRACKETS:
        raise ValueError(f"bracket must be one of {BRACKETS}, got {method!r}")
    a = log_range_independent_gain(scene)
    sigma = extinction_per_m(scene)
    return scene.target.bracket(scene.beam, a, l_req, sigma, method)


def _residual(scene, offset, u):
    return log_gain_at_log_range(scene, u) - log_required_gain(scene) - offset


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def _solve_log_range(scene: Scene, offset, steps: int, bracket: str = "fast"):
    l_req = log_required_gain(scene) + offset
    lo, hi = _bracket(scene, l_req, bracket)
    shape = jnp.broadcast_shapes(jnp.shape(lo), jnp.shape(hi), jnp.shape(l_req))
    lo, hi = jnp.broadcast_to(lo, shape), jnp.broadcast_to(hi, shape)

    residual = value_and_slope(lambda u: _residual(scene, offset, u))
    return safeguarded_newton(residual, hi, lo, hi, steps)


@_solve_log_range.defjvp
def _solve_log_range_jvp(steps, bracket, primals, tangents):
    scene, offset = primals
    d_scene, d_offset = tangents
    u = _solve_log_range(scene, offset, steps, bracket)
    du = implicit_root_tangent(
        lambda uu, s, o: _residual(s, o, uu), u, (scene, offset), (d_scene, d_offset)
    )
    return u, du


def _sanitise(scene: Scene):
    """Replace a zero gain (ρ_eff·C = 0) by a unit one, so the solve stays finite."""
    a = log_range_independent_gain(scene)
    dead = ~jnp.isfinite(a)
    p = dict(scene.params)
    for k in ("reflectance", "cos_phi", "C"):
        p[k] = jnp.where(dead, 1.0, p[k])
    return type(scene)(p, scene.config, scene.source), dead


def solve_log_range(
    scene: Scene,
    log_offset=0.0,
    *,
    newton_steps: int = DEFAULT_NEWTON_STEPS,
    bracket: str = "fast",
):
    """log R where log G(R) = log(S_th/S_tx) + log_offset, with its status.

    ``log_offset`` raises the required signal (used for R at a detection probability).
    Returns ``(log_range, status)``; where status is NO_RETURN, log_range is -inf.
    """
    check_newton_steps(newton_steps, lo=0)
    safe, dead = _sanitise(scene)
    offset = jnp.asarray(log_offset, dtype=jnp.result_type(safe.params["tx_signal"], float))
    u = _solve_log_range(safe, offset, newton_steps, bracket)
    res = jax.lax.stop_gradient(_residual(safe, offset, u))
    l_req = jax.lax.stop_gradient(log_required_gain(safe) + offset)
    eps = jnp.finfo(u.dtype).eps
    # Converged means |log G(u) - l_req| within 256 eps of the scale of l_req. The floor
    # is rounding: |d log G/d log R| · ulp(u)/2 (slope 2..4 plus 2αR) plus the rounding of
    # the log-gain terms. Measured (float64, default Newton steps): at most 1.1 eps ·
    # max(1, |l_req|) over 175 roots (the bundled scenes × C in [1e-3, 1] × α in
    # {0, 0.01, 0.1, 1, 5} km⁻¹); 256 = 2^8 is a margin of ~200 over that, not a bound.
    tol = 256.0 * eps * jnp.maximum(1.0, jnp.abs(l_req))
    status = jnp.where(
        jnp.isfinite(u) & (jnp.abs(res) <= tol), Status.SUCCESS, Status.NOT_CONVERGED
    )
    status = jnp.where(u < math.log(MIN_PHYSICAL_RANGE_M), Status.BELOW_MIN_RANGE, status)
    status = jnp.where(dead, Status.NO_RETURN, status).astype(jnp.int32)
    u = jnp.where(dead, -jnp.inf, u)
    return u, status


#: log of the largest range whose square is a finite float64, log sqrt(DBL_MAX) (R ≈
#: 1.34e154 m): the link gain forms R², so a root above it is +inf or NaN.
_LOG_MAX_SQUARABLE = 0.5 * math.log(sys.float_info.max)


def _signal_fields(scene: Scene) -> str:
    """The file keys that set S_tx and S_th, for messages."""
    cfg = scene.config
    if cfg.pulse_width_ns is not None:
        tx = "transmitter.pulse_energy_J/pulse_width_ns"
    elif cfg.signal == "power":
        tx = "transmitter.peak_power_W"
    else:
        tx = "transmitter.pulse_energy_J"
    return f"{tx} / {scene.threshold.file_key}"


def check_finite_root(scene: Scene) -> None:
    """SceneError (one line naming the signal and threshold fields) when the range
    equation's root lies beyond float64: the ratio S_tx/S_th may overflow (1e308 W over
    1e-308 W) although each value is finite, or R² may. Works on the log ratio and the
    solver's lower bracket (log space, never overflows); a traced scene (under jit,
    vmap, grad) is not checked."""
    leaves = jax.tree_util.tree_leaves(scene.params)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return
    l_req = log_required_gain(scene)
    lo, _hi = _bracket(scene, l_req)
    log_ratio, lo = float(jnp.max(-l_req)), float(jnp.max(jnp.where(jnp.isnan(lo), -jnp.inf, lo)))
    if log_ratio > 2.0 * _LOG_MAX_SQUARABLE or lo > _LOG_MAX_SQUARABLE:
        raise SceneError(
            f"{scene.config.source_path}: {_signal_fields(scene)}: the signal ratio "
            f"S_tx/S_th = exp({log_ratio:.1f}) puts R_max at or beyond exp({lo:.1f}) m, "
            f"above float64's {math.exp(_LOG_MAX_SQUARABLE):.3g} m (the range equation "
            "squares R); check the units of both values"
        )


def max_range(
    scene: Scene, *, newton_steps: int = DEFAULT_NEWTON_STEPS, bracket: str = "fast"
) -> MaxRange:
    """Maximum detectable range: the unique root of G(R) = S_th/S_tx [m].

    Solves the scene's own model (Gaussian or flat-top beam, any target shape, every
    effect it names) for log R by safeguarded Newton from the closed-form bracket.
    Vectorises over array-valued parameters; differentiable (implicit gradients).

    Args:
        newton_steps: fixed Newton steps after the bracket (cost is linear in it).
        bracket: how the Gaussian-beam bracket evaluates Lambert W (:data:`BRACKETS`,
            see :func:`_bracket`); every method is safe, they differ in cost and in how
            far the start lies from the root.

    Returns:
        :class:`MaxRange` ``(range_m, status)``. The caller always gets a number:
        ``status`` is SUCCESS (0); NOT_CONVERGED (1, residual above tolerance, the
        range is the last iterate); NO_RETURN (2, ρ_eff·C = 0: range 0 with zero
        gradient, by decision); BELOW_MIN_RANGE (3, the root lies below 1 m, i.e. the
        threshold exceeds the gain at every physical range: the tiny root is returned).
    """
    check_finite_root(scene)
    u, status = solve_log_range(scene, newton_steps=newton_steps, bracket=bracket)
    return MaxRange(jnp.exp(u), status)


def overfill_range(scene: Scene):
    """V(7): R_OF = sqrt(A cos θ/(πφ²)) [m], the range where the flat-top spot fills
    the projected target (cos θ included only when the tilt foreshortens the target)."""
    area = scene.target.projected_area()
    if area is None:
        return jnp.inf
    return jnp.sqrt(area / (math.pi * scene.beam.divergence_sq()))


def crossover_range(scene: Scene):
    """Where the scene's two asymptotes meet, √B [m]: V(7)'s R_OF for a flat-top beam,
    √2·R_OF for a Gaussian (whose far-field peak is twice the flat-top mean)."""
    b = far_field_coefficient(scene)
    return jnp.inf if b is None else jnp.sqrt(b)


def max_range_closed_form(scene: Scene, regime: str = "underfilled") -> ClosedForm:
    """Closed-form R_max of V(20) (``"underfilled"``, F = 1) or V(21) (``"overfilled"``,
    F = B/R²), in the stable form R0·exp(-W0(cσR0)).

    The overfilled coefficient B is the scene's own far-field limit (flat-top: V(14);
    Gaussian: twice that). ``valid`` says whether the regime holds at the answer
    (R ≤ √B underfilled, R ≥ √B overfilled): never trust a closed form without it.
    """
    a = log_range_independent_gain(scene)
    l_req = log_required_gain(scene)
    sigma = extinction_per_m(scene)
    b = far_field_coefficient(scene)
    cfg = scene.config
    exact = scene.target.closed_form_exact(scene.beam)
    if regime == "underfilled":
        r = jnp.exp(_log_uf(a, l_req, sigma))
        valid = jnp.ones_like(r, bool) if b is None else r <= jnp.sqrt(b)
        return ClosedForm(r, valid, exact)
    if regime == "overfilled":
        if b is None:
            raise ValueError(f"{cfg.name}: an extended target is never overfilled")
        r = jnp.exp(_log_of(a, jnp.log(b), l_req, sigma))
        valid = (r >= jnp.sqrt(b)) | (not scene.beam.caps_fraction)
        return ClosedForm(r, valid, exact)
    raise ValueError(f"regime must be 'underfilled' or 'overfilled', got {regime!r}")


def regime(scene: Scene, range_m) -> jax.Array:
    """True where the target is overfilled at ``range_m`` (R > √B)."""
    return jnp.asarray(range_m) > crossover_range(scene)


def operational_coefficient(scene: Scene, max_range_m):
    """K(25): C = S_th / (S_tx · G(R_max; C = 1)). Vectorised over ``max_range_m``."""
    log_g1 = log_gain(scene, max_range_m) - jnp.log(scene.params["C"])
    return jnp.exp(log_required_gain(scene) - log_g1)
