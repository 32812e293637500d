"""The calibration model: its parameter sites, the problem it is built on, and the
likelihood.

The parameter sites: the priors (scalar, per
group, partially pooled), the C·ρ·cos φ ridge coordinates, and the identified product
``log_identified`` = log(C·ρ·cos φ).

The ridge: C, ρ and cos φ enter G only through ``C·ρ·cos φ`` (PHYSICS.md §6); see
:func:`sample_ridge`.

A calibration problem: its static :class:`Spec`, its data pytree, and
:func:`build_problem`, which resolves scene, observations and priors into both.

The data pytree holds the base scene, and per row kind (``point``, ``censored``,
``trial``) the observed values, the group codes and the per-row field values (file
units); ``row_codes`` and ``row_fields`` hold the codes and the identifying fields of
every row in file order (for :func:`log_identified`).

The numpyro model ``model(spec, data)``: priors on C, ρ, α, cos φ (optionally per group),
and one observed site per row kind (``point_obs``, ``censored_obs``, ``trial_obs``), one
value per row (:func:`row_distributions`), so that numpyro's ``log_likelihood`` and
``arviz.from_numpyro(mcmc, log_likelihood=True)`` give the pointwise log likelihood of a
user's own ``MCMC(NUTS(model))`` run.

The problem has two parts:

* :class:`Spec`, hashable and static: the priors, the free parameters and the ridge
  order, the group labels, how many rows of each kind, which scene fields the rows
  override, the likelihood, ``robust`` and ``newton_steps``. Everything that changes
  the traced program lives here.
* the *data*, a pytree of arrays: the base scene's parameters, and per row kind the
  observed values, the group codes and the per-row field values. A new dataset of the
  same structure is new data for the same compiled programs: nothing retraces.

Likelihoods (PHYSICS.md §4, DESIGN.md), per row kind:

* point rows: ``log R_obs ~ Normal(log R_max, sigma_obs)`` (Student-t, ν = 4, with
  ``robust=True``);
* censored rows: ``P(lo ≤ R_max·e^ε ≤ hi)``, ε ~ N(0, sigma_obs)
  (:class:`IntervalCensoredNormal`, whose value is the pair ``(log lo, log hi)``);
* trial rows: ``detections ~ Binomial(shots, P_d(range))``;
* ``likelihood="signal"`` replaces the point-row root solve by the residual
  ``r = log G(R_obs) - log(S_th/S_tx)``. To first order ``r = h'(u)·(log R_obs - log R_max)``
  with ``h' = d log G/d log R`` at R_obs, so ``r ~ Normal(0, |h'|·sigma_obs)`` with the
  Jacobian ``log|h'|``: the same noise model, linearised. Cheaper, approximate.

Every reported range goes through :mod:`lrfcal.inference.observation_model` (refraction, per-row
scenes), which the predictive groups, ``simulate``, SBC and ``forecast`` share.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from lrfcal.counts import DEFAULT_NEWTON_STEPS
from lrfcal.errors import CalibrationError, PriorError, SceneError
from lrfcal.inference import observation_model as observation
from lrfcal.inference.observations import KIND_CENSORED, KIND_POINT, KIND_TRIAL, Observations
from lrfcal.inference.priors import Prior, check_scene, default_priors
from lrfcal.physics.link import log_gain_at_log_range, log_required_gain
from lrfcal.physics.rmax import check_newton_steps
from lrfcal.physics.special import log1mexp, log_norm_cdf
from lrfcal.scene import fields as schema
from lrfcal.scene.parameters import PHYSICAL_PARAMETERS, RIDGE_PARAMETERS
from lrfcal.scene.scene import Scene, with_params


def _bind_numpyro_submodules() -> None:
    """Bind each loaded ``numpyro.*`` submodule to its parent package.

    ArviZ loads numpyro lazily (``lazy_loader``); when ``import arviz`` comes before the
    first import of numpyro, the submodules numpyro then imports are in ``sys.modules``
    but not attributes of their package, and ``numpyro.factor`` fails on
    ``numpyro.distributions.distribution``. Binding them restores what a plain import
    gives; it changes nothing when numpyro was imported first.
    """
    import sys

    for name, module in list(sys.modules.items()):
        if name.startswith("numpyro.") and module is not None:
            parent, _, child = name.rpartition(".")
            package = sys.modules.get(parent)
            if package is not None and not hasattr(package, child):
                setattr(package, child, module)


_bind_numpyro_submodules()

__all__ = [
    "population_link",
    "sample_parameter",
    "sample_ridge",
    "pooled_ridge",
    "pooled_coordinate",
    "pooled_ridge_reference",
    "sample_pooled_ridge",
    "sample_physical",
    "identified_dim",
    "log_identified",
    "IDENTIFYING_FIELDS",
    "Spec",
    "Problem",
    "build_problem",
    "obs_col",
    "BLOCKS",
    "LIKELIHOODS",
    "POOLED_COORDINATES",
    "RIDGE_ORDER_DRAWS",
    "NOISE_SCALE_OFF",
    "noise_scaled",
    "SHEAR_OFF",
    "SHEAR_COORDINATE",
    "SHEAR_PARAMETER",
    "sheared",
    "model",
    "prior_model",
    "predict_rows",
    "row_log_likelihood",
    "row_distributions",
    "IntervalCensoredNormal",
    "SignalResidual",
    "PD_CLIP",
    "STUDENT_NU",
    "BUCKET_MIN",
    "bucket_size",
    "PaddedRows",
]


def population_link(pr: Prior):
    """(forward, inverse) maps between a parameter and the scale its population lives on:
    logit for a bounded support, log for a half-line."""
    lo, hi = pr.support
    if math.isfinite(hi):
        return (
            lambda x: jnp.log(x - lo) - jnp.log(hi - x),
            lambda y: lo + (hi - lo) * jax.nn.sigmoid(y),
        )
    return (lambda x: jnp.log(x - lo), lambda y: lo + jnp.exp(y))


def sample_parameter(pr: Prior, labels: tuple[str, ...] | None):
    """Sample one parameter site (scalar, per group, or partially pooled)."""
    if labels is None:
        return numpyro.sample(pr.name, pr.distribution())
    d = pr.distribution(labels)
    if pr.pool != "partial":
        with numpyro.plate(pr.per, len(labels)):
            return numpyro.sample(pr.name, d)
    fwd, inv = population_link(pr)
    centre = numpyro.sample(f"{pr.name}_pop", d)
    tau = numpyro.sample(f"{pr.name}_tau", dist.HalfNormal(pr.pool_scale))
    with numpyro.plate(pr.per, len(labels)):
        z = numpyro.sample(f"{pr.name}_z", dist.Normal(0.0, 1.0))
    return numpyro.deterministic(pr.name, inv(fwd(centre) + tau * z))


def _interval(lo, hi, t):
    """Map t ∈ R into (lo, hi) (either may be infinite); returns (value, log|d/dt|)."""
    lo_f, hi_f = jnp.isfinite(lo), jnp.isfinite(hi)
    safe_lo, safe_hi = jnp.where(lo_f, lo, 0.0), jnp.where(hi_f, hi, 1.0)
    width = jnp.where(lo_f & hi_f, safe_hi - safe_lo, 1.0)
    both = (
        safe_lo + width * jax.nn.sigmoid(t),
        jnp.log(width) + jax.nn.log_sigmoid(t) + jax.nn.log_sigmoid(-t),
    )
    lower = (safe_lo + jnp.exp(t), t)
    upper = (safe_hi - jnp.exp(-t), -t)
    val = jnp.where(lo_f & hi_f, both[0], jnp.where(lo_f, lower[0], jnp.where(hi_f, upper[0], t)))
    ld = jnp.where(lo_f & hi_f, both[1], jnp.where(lo_f, lower[1], jnp.where(hi_f, upper[1], 0.0)))
    return val, ld


def _interval_inverse(lo, hi, v):
    """The t with ``_interval(lo, hi, t)[0] == v`` for v inside (lo, hi)."""
    lo_f, hi_f = jnp.isfinite(lo), jnp.isfinite(hi)
    safe_lo, safe_hi = jnp.where(lo_f, lo, 0.0), jnp.where(hi_f, hi, 1.0)
    width = jnp.where(lo_f & hi_f, safe_hi - safe_lo, 1.0)
    u = jnp.clip((v - safe_lo) / width, 1e-300, 1.0)
    both = jnp.log(u) - jnp.log1p(-jnp.minimum(u, 1.0 - 1e-16))
    lower = jnp.log(jnp.maximum(v - safe_lo, 1e-300))
    upper = -jnp.log(jnp.maximum(safe_hi - v, 1e-300))
    return jnp.where(lo_f & hi_f, both, jnp.where(lo_f, lower, jnp.where(hi_f, upper, v)))


def _log_bound(x: float) -> float:
    """log of a support bound; a support open at 0 has log bound -inf (no draw is 0)."""
    return math.log(x) if x > 0 else -math.inf


#: The identity noise scaling of the product coordinate, ``(centre, power, log σ_ref)``
#: (see :func:`sample_ridge`): the product's coordinate is sampled as is.
NOISE_SCALE_OFF = (0.0, 0.0, 0.0)


#: The identity shear of the product coordinate, ``(dκ/dα, α_MAP, κ_MAP)`` (see
#: :func:`sample_ridge`): no shear.
SHEAR_OFF = (0.0, 0.0, 0.0)
#: The parameter whose value shears the product coordinate (:func:`sheared`).
SHEAR_PARAMETER = "alpha_per_km"


#: The shear's product never comes closer to the ends of its interval than this share
#: of the interval's width (where α is so far from the MAP that the line κ_MAP +
#: b·(α − α_MAP) would leave it).
SHEAR_MARGIN = 1e-9


def sample_ridge(spec: Spec, noise=None, sigma=None, shear=None, alpha=None) -> dict:
    """C·ρ·cos φ ridge coordinates (the default for NUTS, emcee and MAP).

    Sample t0 -> κ = log(Π x_i) within its feasible interval, then each component but the
    widest-prior one (the pivot) within the interval left feasible by κ and the others,
    the pivot taking what remains. The map t -> (x_i) is a bijection onto the prior
    support; its log-Jacobian is added, so the target density is exactly the
    posterior. A support open at 0 (``uniform(0, 1)``) has log bound -inf, which the
    interval maps handle: no draw is ever exactly 0. κ is what the data pin down, the t_j
    move along the ridge where only the priors speak: the geometry is close to a
    product, and NUTS sees no curved ridge.

    Noise scaling: the data pin κ to a width proportional to sigma_obs (few rows leave
    sigma_obs loose, from 0.02 to 0.4 on 4 rows), a funnel whose neck is narrower than
    any one step size. With ``noise = (c, g, log σ_ref)`` and the draw's ``sigma``, the
    sampled coordinate s gives t0 = c + s·(σ/σ_ref)^g, log-Jacobian g·(log σ - log σ_ref):
    with c the MAP's t0, g = 1 and σ_ref the MAP's sigma_obs, s has the same width at
    every σ. The map (s, σ) -> (t0, σ) is a bijection for any (c, g, σ_ref), so the
    target is the same posterior; :data:`NOISE_SCALE_OFF` (the default) is t0 = s.

    Shear: rows that span a narrow band of ranges around R̄ pin κ − 2αR̄ (the two-way
    extinction at R̄), not κ: in (t0, log α) that ridge curves, since κ must follow
    e^(log α). With ``shear = (b, α_m, κ_m)`` and the draw's ``alpha``, the sampled
    coordinate s gives t0 = s + g(α), g(α) = T(κ_m + b·(α − α_m)) − T(κ_m), T the
    inverse of the product's interval map (the line clipped to the interval, short of
    its ends by :data:`SHEAR_MARGIN` of its width): with b = dκ/dα along the ridge at
    the MAP (α_m, κ_m), the line κ_m + b·(α − α_m) is the ridge, so s is what the rows
    pin and α moves along the ridge. The map (s, α) -> (t0, α) is triangular with unit
    diagonal: a bijection of log-Jacobian 0 for any g, so the target is the same
    posterior; :data:`SHEAR_OFF` (b = 0) is t0 = s.
    """
    import numpyro.distributions.constraints as C

    names = spec.ridge
    pri = [spec.prior[k] for k in names]
    log_lo = [_log_bound(p.support[0]) for p in pri]
    log_hi = [_log_bound(p.support[1]) for p in pri]
    flat = dist.ImproperUniform(C.real, (), ())
    t0 = numpyro.sample("ridge_t_log_product", flat)
    log_scale = 0.0
    if noise is not None and sigma is not None:
        centre, power, log_ref = noise[0], noise[1], noise[2]
        log_scale = power * (jnp.log(sigma) - log_ref)
        t0 = centre + jnp.exp(log_scale) * t0
    if shear is not None and alpha is not None:
        b, alpha_m, kappa_m = shear[0], shear[1], shear[2]
        lo, hi = sum(log_lo), sum(log_hi)
        margin = SHEAR_MARGIN * jnp.where(jnp.isfinite(hi - lo), hi - lo, 1.0)
        line = jnp.clip(kappa_m + b * (alpha - alpha_m), lo + margin, hi - margin)
        g = _interval_inverse(lo, hi, line) - _interval_inverse(lo, hi, kappa_m)
        t0 = t0 + jnp.where(b == 0.0, 0.0, g)
    kappa, logdet = _interval(sum(log_lo), sum(log_hi), t0)
    out, lp = _ridge_components(spec, kappa, logdet + log_scale)
    numpyro.factor("ridge_prior", lp)
    return out


#: The sampler coordinate of α where the ridge is sheared (:func:`sample_shear_parameter`).
SHEAR_COORDINATE = f"ridge_t_{SHEAR_PARAMETER}"


def sample_shear_parameter(spec: Spec, shear) -> jax.Array:
    """α of a sheared ridge (:func:`sheared`), sampled in the coordinate y of site
    :data:`SHEAR_COORDINATE` with α's prior and the log-Jacobian as one factor.

    On a half-line support (lo, ∞) (the lognormal default) with the shear on (b ≠ 0),
    α = lo + (α_m − lo)·softplus(y): a log scale below the MAP's α_m and a linear one
    above it. The rows pin κ − 2αR̄, linear in α, and κ = ln(C·ρ·cos φ) is bounded
    (C, cos φ ≤ 1, ρ's prior): on a log scale of α that bound ends the ridge in a wall
    whose steepness grows as exp(exp(log α)), where NUTS trajectories that reach it
    diverge (measured on reference problem (c) with α free: every divergent transition
    of 5 in 10 × 4000 draws ran into κ's upper end at high α). On the linear scale the
    wall grows as exp(α). With the shear off (b = 0: before the MAP is known, and for
    emcee and the MAP search) α = lo + exp(y), numpyro's own map of a half-line. On a
    bounded support, the prior's interval map at any b. Every map is a bijection onto
    the support with its log-Jacobian added: the target is the same posterior."""
    pr = spec.prior[SHEAR_PARAMETER]
    lo, hi = pr.support
    flat = dist.ImproperUniform(dist.constraints.real, (), ())
    y = numpyro.sample(SHEAR_COORDINATE, flat)
    if math.isfinite(hi):
        alpha, ld = _interval(lo, hi, y)
    else:
        b, scale = shear[0], shear[1] - lo
        scale = jnp.where(scale > 0, scale, 1.0)
        soft = (lo + scale * jax.nn.softplus(y), jnp.log(scale) + jax.nn.log_sigmoid(y))
        on = b != 0.0
        alpha = jnp.where(on, soft[0], lo + jnp.exp(jnp.where(on, 0.0, y)))
        ld = jnp.where(on, soft[1], y)
    numpyro.factor(f"{SHEAR_COORDINATE}_prior", pr.distribution().log_prob(alpha) + ld)
    return numpyro.deterministic(SHEAR_PARAMETER, alpha)


def shear_coordinate(spec: Spec, alpha: float, shear) -> float:
    """The coordinate y of :func:`sample_shear_parameter` that gives ``alpha`` under
    ``shear`` (its inverse)."""
    lo, hi = spec.prior[SHEAR_PARAMETER].support
    if math.isfinite(hi) or float(shear[0]) == 0.0 or float(shear[1]) - lo <= 0:
        return float(_interval_inverse(lo, hi, alpha))  # the prior's own interval map
    v = (alpha - lo) / (float(shear[1]) - lo)
    return v + math.log(-math.expm1(-v))  # softplus^-1(v) = log(e^v - 1)


def _ridge_components(spec: Spec, kappa, lp=0.0) -> tuple[dict, jax.Array]:
    """The ridge components at log product ``kappa``: each but the pivot sampled within
    the interval left feasible by κ and the others (site ``ridge_t_<name>``), the pivot
    taking what remains. Returns the components (deterministic sites) and ``lp`` plus
    their log prior density and the log-Jacobian of t_j -> log x_j and of log x -> x
    (added in that order, one term at a time)."""
    names = spec.ridge
    pri = [spec.prior[k] for k in names]
    log_lo = [_log_bound(p.support[0]) for p in pri]
    log_hi = [_log_bound(p.support[1]) for p in pri]
    flat = dist.ImproperUniform(dist.constraints.real, (), ())
    rem = kappa
    logs = {}
    for j, name in enumerate(names[:-1]):
        after_lo, after_hi = sum(log_lo[j + 1 :]), sum(log_hi[j + 1 :])
        lo = jnp.maximum(log_lo[j], rem - after_hi)
        hi = jnp.minimum(log_hi[j], rem - after_lo)
        t = numpyro.sample(f"ridge_t_{name}", flat)
        logs[name], ld = _interval(lo, hi, t)
        lp = lp + ld
        rem = rem - logs[name]
    logs[names[-1]] = rem
    out = {}
    for name, p in zip(names, pri, strict=True):
        x = jnp.exp(logs[name])
        lp = lp + p.distribution().log_prob(x) + logs[name]
        out[name] = numpyro.deterministic(name, x)
    return out, lp


def noise_scaled(spec: Spec) -> bool:
    """Whether the model takes a noise scaling of the product coordinate
    (``data["ridge_noise"]``, :func:`sample_ridge`): a ridge, sigma_obs, and no other
    free parameter (every free parameter but sigma_obs a ridge component). Then the rows
    pin the product alone, to a width proportional to sigma_obs. With another free
    parameter (α), the rows pin combinations of the product and it: scaling the product
    alone would bend the other directions (measured: on reference problem (a), α per
    condition, 96 divergences in 4000 draws at one of 10 seeds, none unscaled)."""
    return bool(spec.ridge) and spec.needs_sigma and set(spec.free) == set(spec.ridge)


def sheared(spec: Spec) -> bool:
    """Whether the model takes a shear of the product coordinate by α
    (``data["ridge_shear"]``, :func:`sample_ridge`): a ridge and one free scalar
    extinction α. The rows then pin combinations κ − 2αR of the product and the
    extinction at their ranges R; with one α the ridge they leave is one curve that a
    shear straightens (measured on reference problem (c) with default priors, α free:
    294 divergent transitions in 10 × 4000 draws unsheared). With α per group, each
    group's rows pin their own combination and no one shear straightens them all. Not
    with a partially pooled factor (:func:`sample_pooled_ridge` has coordinates of its
    own)."""
    return (
        bool(spec.ridge)
        and SHEAR_PARAMETER in spec.free
        and spec.labels(SHEAR_PARAMETER) is None
        and pooled_ridge(spec) is None
    )


def pooled_ridge(spec: Spec) -> str | None:
    """The partially pooled factor of the identified product that
    :func:`sample_pooled_ridge` samples through the product of each group, or None.

    It applies when the spec has a ridge (two or more scalar factors, :func:`sample_ridge`)
    and one more factor, partially pooled per a group column, is the only grouped one:
    a fleet of units with a C each and one target board (ρ, cos φ); ``pooled="offsets"``
    (:data:`POOLED_COORDINATES`) turns it off.

    These coordinates suit rows that pin each group's product more tightly than the
    population spreads (10 rows a unit at sigma_obs 0.05 against a spread of 0.3 on the
    logit scale); where the groups agree to within what their rows pin, C_tau's
    posterior reaches down to that width and the centred population has a funnel, which
    the non-centred offsets avoid."""
    if not spec.ridge or spec.pooled == "offsets":
        return None
    grouped = [k for k in RIDGE_PARAMETERS if k in spec.prior and spec.prior[k].per is not None]
    if len(grouped) != 1 or spec.prior[grouped[0]].pool != "partial":
        return None
    return grouped[0]


def pooled_coordinate(spec: Spec, name: str) -> str:
    """The per-group sampler coordinate of partially pooled parameter ``name``:
    ``<name>_w`` (the group's log product, :func:`sample_pooled_ridge`) or ``<name>_z``
    (the standardised offset, :func:`sample_parameter`)."""
    return f"{name}_w" if pooled_ridge(spec) == name else f"{name}_z"


@functools.lru_cache(maxsize=64)
def _prior_log_mean(pr: Prior) -> float:
    with jax.ensure_compile_time_eval():  # a constant, also when called while tracing
        key = jax.random.PRNGKey(0)
        x = np.asarray(pr.distribution().sample(key, (RIDGE_ORDER_DRAWS,)))
    return float(np.mean(np.log(x)))


def pooled_ridge_reference(spec: Spec) -> float:
    """The offset of the group coordinates ``<name>_w``: the sum over the product's
    factors of the prior mean of log x (a point inside every group's feasible
    interval, so that the fixed start of the sampler has a finite density)."""
    name = pooled_ridge(spec)
    return sum(_prior_log_mean(spec.prior[k]) for k in (*spec.ridge, name))


def sample_pooled_ridge(spec: Spec) -> dict:
    """The ridge and a partially pooled factor (:func:`pooled_ridge`) sampled through
    the log product of each group, the coordinate the rows pin.

    Coordinates: w_g = log(x_g·Π r_i) per group g (site ``<name>_w``, offset by
    :func:`pooled_ridge_reference`), t0 -> κ = log Π r_i within the interval left
    feasible by the ridge's supports and by every group (lo_x < exp(w_g - κ) < hi_x),
    then the ridge components as :func:`sample_ridge` does; x_g = exp(w_g - κ). The
    population is centred on these values: fwd(x_g) ~ Normal(fwd(centre), tau)
    (:func:`population_link`), the prior that the non-centred ``x = inv(fwd(centre) +
    tau·z)``, z ~ N(0, 1), of :func:`sample_parameter` states; the same sites
    ``<name>_pop`` and ``<name>_tau``. The map (w, t0, t_j) -> (x_g, r_i) is a
    bijection onto the supports (w is flat; a w whose groups leave no feasible κ has
    density 0), and the log-Jacobian is added: the target is exactly the posterior.

    Why: with rows that pin each group's product, the non-centred offsets z_g follow a
    curved path as the product's split between x and the ridge moves (the link is
    logit, not log), and NUTS needs ever longer trajectories as groups are added
    (measured on 100 units of 10 rows: 1000 leapfrog steps per draw, the tree depth
    cap). In these coordinates the rows pin each w_g whatever the split."""
    name = pooled_ridge(spec)
    pr = spec.prior[name]
    labels = spec.labels(name)
    fwd, _ = population_link(pr)
    centre = numpyro.sample(f"{name}_pop", pr.distribution(labels))
    tau = numpyro.sample(f"{name}_tau", dist.HalfNormal(pr.pool_scale))
    real = dist.constraints.real
    v = numpyro.sample(f"{name}_w", dist.ImproperUniform(real, (), (len(labels),)))
    w = pooled_ridge_reference(spec) + v
    log_lo = sum(_log_bound(spec.prior[k].support[0]) for k in spec.ridge)
    log_hi = sum(_log_bound(spec.prior[k].support[1]) for k in spec.ridge)
    x_lo, x_hi = (_log_bound(b) for b in pr.support)
    lo = jnp.maximum(log_lo, jnp.max(w) - x_hi)
    hi = jnp.minimum(log_hi, jnp.min(w) - x_lo)
    t0 = numpyro.sample("ridge_t_log_product", dist.ImproperUniform(real, (), ()))
    kappa, logdet = _interval(lo, hi, t0)
    logdet = jnp.where(hi > lo, logdet, -jnp.inf)  # no feasible split: density 0
    out, lp = _ridge_components(spec, kappa)
    log_x = w - kappa
    x = jnp.exp(log_x)
    slope = jax.vmap(jax.grad(fwd))(x)  # d fwd/dx > 0
    unit = dist.Normal(fwd(centre), tau).log_prob(fwd(x)) + jnp.log(slope) + log_x
    numpyro.factor("ridge_prior", lp + logdet + jnp.sum(unit))
    out[name] = numpyro.deterministic(name, x)
    return out


def sample_physical(spec: Spec, ridge: bool, noise=None, sigma=None, shear=None) -> dict:
    """Sample every free parameter: the ridge components through :func:`sample_ridge`
    when ``ridge`` (and the spec has a ridge; ``noise``, ``sigma``: its noise scaling;
    ``shear``: its shear by α, which then is sampled first), and with a partially pooled
    factor through :func:`sample_pooled_ridge`; the others from their priors."""
    draws, alpha = {}, None
    if ridge and pooled_ridge(spec) is not None:
        draws = sample_pooled_ridge(spec)
    elif ridge and spec.ridge:
        if shear is not None:
            alpha = draws[SHEAR_PARAMETER] = sample_shear_parameter(spec, shear)
        draws |= sample_ridge(spec, noise, sigma, shear, alpha)
    for name in spec.free:
        if name not in draws:
            draws[name] = sample_parameter(spec.prior[name], spec.labels(name))
    return draws


def _log_factor(field: str):
    """File value of ``field`` -> log of its SI value (the factor it sets)."""
    return lambda v: jnp.log(schema.to_si(field, v, jnp))


#: Per-row columns that set a factor of the identified product C·ρ·cos φ (the fields of
#: the scene schema that set C, rho or cos_phi, :data:`lrfcal.scene.fields.
#: PARAMETER_FIELDS`), and how each turns into the log of that factor (file units).
IDENTIFYING_FIELDS = {
    f: _log_factor(f) for f, name in schema.PARAMETER_FIELDS.items() if name in RIDGE_PARAMETERS
}


def identified_dim(spec: Spec) -> str | None:
    """The dimension of ``log_identified``: None (a scalar), a group column (every
    grouped factor is per that column), or ``"obs"`` (one value per row)."""
    if any(f in IDENTIFYING_FIELDS for f in spec.fields):
        return "obs"
    cols = {spec.prior[k].per for k in RIDGE_PARAMETERS if spec.labels(k) is not None}
    if not cols:
        return None
    return cols.pop() if len(cols) == 1 else "obs"


def log_identified(spec: Spec, data: dict, draws: dict):
    """log(C·ρ·cos φ): a scalar, one value per group label when every grouped factor is
    per the same column, else one per row (all rows, in file order); see
    :func:`identified_dim`."""
    dim = identified_dim(spec)
    scene = data["scene"]
    parts = {}
    for k, internal in (("C", "C"), ("rho", "reflectance"), ("cos_phi", "cos_phi")):
        parts[k] = jnp.log(draws[k]) if k in draws else jnp.log(scene.params[internal])
    if dim is None or dim != "obs":
        return parts["C"] + parts["rho"] + parts["cos_phi"]  # scalars, or all per `dim`
    for field, values in data.get("row_fields", {}).items():
        parts[schema.PARAMETER_FIELDS[field]] = IDENTIFYING_FIELDS[field](values)
    total = 0.0
    for k, part in parts.items():
        if k in draws and spec.labels(k) is not None:
            part = part[data["row_codes"][spec.prior[k].per]]
        total = total + part
    return jnp.broadcast_to(total, (sum(spec.counts),))


#: Row kinds, in the order of :data:`lrfcal.inference.observations.KIND_NAMES`.
BLOCKS = ("point", "censored", "trial")


LIKELIHOODS = ("range", "signal")
#: Coordinates of a partially pooled factor of the ridge: ``"auto"`` each group's log
#: product where :func:`pooled_ridge` applies, ``"offsets"`` always the non-centred
#: offsets of :func:`sample_parameter`.
POOLED_COORDINATES = ("auto", "offsets")


#: Prior draws used to order the ridge components by prior width (log-sd). The relative
#: standard error of a sample sd is sqrt((κ - 1)/(4n)), κ the kurtosis of log x: with
#: n = 4000, 1.1 % for a normal log x (lognormal priors), 1.5 % for the log of
#: uniform(0.01, 1) (κ = 4.8); enough to order priors whose widths differ by > ~5 %.
#: The draws use a fixed key, so the order is reproducible.
RIDGE_ORDER_DRAWS = 4000


@dataclasses.dataclass(frozen=True)
class Spec:
    """The static structure of a calibration problem (hashable; see the module doc)."""

    priors: tuple[tuple[str, Prior], ...]
    groups: tuple[tuple[str, tuple[str, ...]], ...]  # column -> labels
    counts: tuple[int, int, int]  # rows per kind: point, censored, trial
    fields: tuple[str, ...]  # dotted scene fields the rows set
    likelihood: str = "range"
    robust: bool = False
    newton_steps: int = DEFAULT_NEWTON_STEPS
    ridge: tuple[str, ...] = ()  # ridge components, narrowest prior first, pivot last
    padded: bool = False  # counts are bucket sizes; each block's "mask" marks real rows
    pooled: str = "auto"  # a pooled ridge factor's coordinates: POOLED_COORDINATES

    @functools.cached_property
    def prior(self) -> dict[str, Prior]:
        return dict(self.priors)

    @property
    def free(self) -> tuple[str, ...]:
        return tuple(p for p in PHYSICAL_PARAMETERS if p in self.prior)

    def labels(self, name: str) -> tuple[str, ...] | None:
        """The group labels of a parameter's ``per`` column, or None."""
        pr = self.prior.get(name)
        if pr is None or pr.per is None:
            return None
        return dict(self.groups)[pr.per]

    @property
    def needs_sigma(self) -> bool:
        return self.counts[0] + self.counts[1] > 0

    @property
    def per_columns(self) -> dict[str, str]:
        """Free parameter -> its group column (only the grouped ones)."""
        return {k: self.prior[k].per for k in self.free if self.prior[k].per is not None}


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A spec, its data, and the inputs they came from (for provenance and reports)."""

    spec: Spec
    data: dict
    scene: Scene
    obs: Observations

    @property
    def priors(self) -> dict[str, Prior]:
        return self.spec.prior

    @property
    def free(self) -> tuple[str, ...]:
        return self.spec.free

    @property
    def likelihood(self) -> str:
        return self.spec.likelihood

    @property
    def robust(self) -> bool:
        return self.spec.robust

    @property
    def newton_steps(self) -> int:
        return self.spec.newton_steps

    @property
    def needs_sigma(self) -> bool:
        return self.spec.needs_sigma

    def group(self, name: str):
        """(codes per row, labels) for a parameter's ``per`` column, or None."""
        pr = self.spec.prior.get(name)
        if pr is None or pr.per is None:
            return None
        return self.obs.groups[pr.per]

    def block_rows(self, kind: int) -> np.ndarray:
        return self.obs.rows(kind)


# ----------------------------------------------------------------------------- building
#: Row columns that fix a parameter, so that parameter cannot also have a prior: the
#: scene schema's table of which field sets which parameter.
_FIXES = schema.PARAMETER_FIELDS


def _resolve_priors(scene: Scene, obs: Observations, priors) -> dict[str, Prior]:
    if priors is None:
        priors = default_priors(scene, obs.groups)
        if "condition" not in obs.groups and "atmosphere" not in "".join(scene.effects):
            priors.pop("alpha_per_km")
        for field, name in _FIXES.items():  # the data fix it: no default prior
            if field in obs.overrides:
                priors.pop(name, None)
    else:
        check_scene(priors, scene)
    priors = dict(priors)
    for field, name in _FIXES.items():
        if field in obs.overrides and name in priors:
            raise CalibrationError(
                f"{obs.path}: column {obs_col(obs, field)!r}: {name} has a prior, so the "
                f"rows cannot also fix {field} (drop the column or the prior)"
            )
    for name, pr in priors.items():
        if pr.per is not None and pr.per not in obs.groups:
            raise CalibrationError(
                f"priors.{name}.per: the data {obs.path} have no column "
                f"{pr.per!r} (group columns: {', '.join(obs.groups) or 'none'})"
            )
    if not np.any(obs.kind != KIND_TRIAL):
        priors.pop("sigma_obs", None)
    elif "sigma_obs" not in priors:
        priors["sigma_obs"] = default_priors(scene)["sigma_obs"]
    return priors


@functools.lru_cache(maxsize=64)
def _prior_log_sds(priors: tuple[Prior, ...]) -> tuple[float, ...]:
    """The sd of log x over :data:`RIDGE_ORDER_DRAWS` draws (key 0) of each prior, the
    draws of all of them from one compiled program (drawn op by op, each operation of
    the samplers would compile on its own)."""

    def draws(key):
        return [pr.distribution().sample(key, (RIDGE_ORDER_DRAWS,)) for pr in priors]

    xs = jax.jit(draws)(jax.random.PRNGKey(0))
    return tuple(float(np.std(np.log(np.asarray(x)))) for x in xs)


def _ridge_order(priors: dict[str, Prior]) -> tuple[str, ...]:
    ridge = [k for k in RIDGE_PARAMETERS if k in priors and priors[k].per is None]
    if len(ridge) < 2:
        return ()
    sds = dict(zip(ridge, _prior_log_sds(tuple(priors[k] for k in ridge)), strict=True))
    return tuple(sorted(ridge, key=sds.__getitem__))


def _block_data(scene: Scene, obs: Observations, spec: Spec, kind: int, idx) -> dict:
    out: dict = {
        "codes": {c: jnp.asarray(codes[idx]) for c, (codes, _l) in obs.groups.items()},
        "fields": {f: jnp.asarray(_fill_row_field(scene, obs, f, idx)) for f in spec.fields},
    }
    if kind == KIND_POINT:
        out["log_y"] = jnp.log(jnp.asarray(obs.max_range_m[idx]))
    elif kind == KIND_CENSORED:
        out["log_lo"] = jnp.log(jnp.asarray(obs.range_lo_m[idx]))
        out["log_hi"] = jnp.log(jnp.asarray(obs.range_hi_m[idx]))
    else:
        out["range_m"] = jnp.asarray(obs.range_m[idx])
        out["shots"] = jnp.asarray(obs.shots[idx])
        out["detections"] = jnp.asarray(obs.detections[idx])
    return out


def _fill_row_field(scene: Scene, obs: Observations, field: str, idx) -> np.ndarray:
    """A per-row field column for rows ``idx`` (file units), empty cells taking the
    scene's value; an empty cell with no scene value to fall back on is an error."""
    vals = np.asarray(obs.overrides[field], float)[idx]
    missing = np.isnan(vals)
    if not missing.any():
        return vals
    internal = schema.field(field).si_key
    if internal not in scene.params or field == "atmosphere.visibility_km":
        # a scene keeps its extinction, not the visibility it may have been given as
        row = int(idx[np.flatnonzero(missing)[0]]) + 2
        raise CalibrationError(
            f"{obs.path}: row {row}, column {obs_col(obs, field)!r}:"
            " empty, and the scene has no value to fall back on"
        )
    base = np.asarray(scene.params[internal], float)
    base = schema.to_file(field, base, np)
    return np.where(missing, base, vals)


def build_problem(
    scene: Scene,
    obs: Observations,
    priors: dict[str, Prior] | None = None,
    *,
    likelihood: str = "range",
    robust: bool = False,
    newton_steps: int = DEFAULT_NEWTON_STEPS,
    pad_rows: bool = False,
    pooled: str = "auto",
) -> Problem:
    """Resolve scene, observations and priors into a :class:`Problem` (validates).

    ``pad_rows``: each row kind's rows are padded to :func:`bucket_size` (the spec's
    ``counts`` are the bucket sizes), so data sets whose row counts share a bucket run
    the same compiled programs; a padded row is a copy of the kind's first row with mask
    0, and adds exactly 0 to the log density (:class:`PaddedRows`)."""
    if likelihood not in LIKELIHOODS:
        raise CalibrationError(f"likelihood must be 'range' or 'signal', got {likelihood!r}")
    if pooled not in POOLED_COORDINATES:
        raise CalibrationError(
            f"pooled must be one of {', '.join(POOLED_COORDINATES)}, got {pooled!r}"
        )
    try:
        check_newton_steps(newton_steps)
    except ValueError as e:
        raise CalibrationError(str(e)) from None
    priors = _resolve_priors(scene, obs, priors)
    if np.any(obs.kind == KIND_TRIAL) and "threshold_factor" not in scene.params:
        raise CalibrationError(
            f"{scene.config.source_path}: receiver.threshold_factor: "
            "detection-trial rows need N_f for P_d"
        )
    for pr in priors.values():  # per-group argument tables must cover the labels
        if pr.per is not None:
            try:
                pr.kw_for(obs.groups[pr.per][1])
            except ValueError as e:
                raise PriorError(f"{obs.path}: column {pr.per!r}: {e}") from None
    real = tuple(int(np.sum(obs.kind == k)) for k in (KIND_POINT, KIND_CENSORED, KIND_TRIAL))
    spec = Spec(
        priors=tuple(sorted(priors.items())),
        groups=tuple((c, tuple(labels)) for c, (_codes, labels) in obs.groups.items()),
        counts=tuple(bucket_size(n) for n in real) if pad_rows else real,
        fields=tuple(obs.overrides),
        likelihood=likelihood,
        robust=bool(robust),
        newton_steps=int(newton_steps),
        ridge=_ridge_order(priors),
        padded=bool(pad_rows),
        pooled=pooled,
    )
    data: dict = {"scene": scene}
    for kind, block in enumerate(BLOCKS):
        if spec.counts[kind]:
            idx = _padded_index(obs.rows(kind), spec.counts[kind])
            data[block] = _block_data(scene, obs, spec, kind, idx)
            if pad_rows:
                data[block]["mask"] = jnp.arange(spec.counts[kind]) < real[kind]
    every = _padded_index(np.arange(obs.n), sum(spec.counts))
    if noise_scaled(spec):
        data["ridge_noise"] = jnp.asarray(NOISE_SCALE_OFF)
    if sheared(spec):
        data["ridge_shear"] = jnp.asarray(SHEAR_OFF)
    if obs.groups:
        data["row_codes"] = {c: jnp.asarray(codes[every]) for c, (codes, _l) in obs.groups.items()}
    ident = [f for f in spec.fields if f in IDENTIFYING_FIELDS]
    if ident:
        data["row_fields"] = {f: jnp.asarray(_fill_row_field(scene, obs, f, every)) for f in ident}
    # Fail now, with the column's name, if a per-row value does not fit the scene.
    for field in spec.fields:
        try:
            with_params(scene, **{field: jnp.asarray(obs.overrides[field])})
        except SceneError as e:
            raise CalibrationError(f"{obs.path}: column {obs_col(obs, field)!r}: {e}") from None
    return Problem(spec, data, scene, obs)


#: The smallest bucket: data sets of 1 to 8 rows of a kind share one program.
BUCKET_MIN = 8


def bucket_size(n: int) -> int:
    """The padded row count of ``n`` rows: 0 for 0, :data:`BUCKET_MIN` up to it, else the
    smallest of 2^k and 1.5·2^k (12, 16, 24, 32, 48, 64, ...) at or above ``n``.

    Two sizes per octave: a padded fit does at most 1.5 times the row work of the
    unpadded one (n just above 2^k), and row counts up to 10^4 fall into 22 buckets,
    so a fleet compiles a handful of programs whatever its row counts. Row counts that
    cluster, as units off one test plan do (25 to 32 rows), share a bucket."""
    n = int(n)
    if n <= 0:
        return 0
    if n <= BUCKET_MIN:
        return BUCKET_MIN
    k = 1 << ((n - 1).bit_length() - 1)  # the largest power of two below n
    return 3 * k // 2 if n <= 3 * k // 2 else 2 * k


def _padded_index(idx: np.ndarray, size: int) -> np.ndarray:
    """``idx`` followed by copies of its first entry up to ``size`` entries."""
    idx = np.asarray(idx, int)
    if size <= idx.size:
        return idx
    return np.concatenate([idx, np.full(size - idx.size, idx[0] if idx.size else 0)])


def obs_col(obs: Observations, field: str) -> str:
    """The data column that sets a dotted scene ``field`` (the field itself if none)."""
    return next((c for c, f in obs.override_columns.items() if f == field), field)


STUDENT_NU = 4.0


#: P_d is clipped to [ε, 1-ε] in the binomial likelihood: log(1e-12) ≈ -27.6 per shot is
#: a finite, steep penalty where the model says "never" but a detection was seen. ε must
#: exceed float64's eps/2 = 1.1e-16, else 1 - ε rounds to 1 and a miss where the model
#: says "always" is log 0 = -inf; at 1e-12, log(1 - ε) keeps eps/ε = 2e-4 relative
#: accuracy. (In float32, 1 - 1e-12 rounds to 1: the upper clip needs float64.)
PD_CLIP = 1e-12


def prior_model(spec: Spec, data: dict | None = None):
    """The priors alone (sites: the parameters, sigma_obs, pooling sites)."""
    draws = sample_physical(spec, ridge=False)
    if spec.needs_sigma:
        draws["sigma_obs"] = numpyro.sample("sigma_obs", spec.prior["sigma_obs"].distribution())
    return draws


# ----------------------------------------------------------------------------- likelihood
def predict_rows(spec: Spec, data: dict, draws: dict, blocks=BLOCKS) -> dict:
    """Per row kind, for one set of parameter values: log of the reported R_max (point
    and censored rows) and P_d at the stated range (trial rows)."""
    out = {}
    for kind, block in enumerate(BLOCKS):
        if not spec.counts[kind] or block not in blocks:
            continue
        s = observation.row_scene(spec, data["scene"], data[block], draws)
        n = spec.counts[kind]
        if block == "trial":
            pd = observation.detection_probability_reported(s, data[block]["range_m"])
            out[block] = jnp.broadcast_to(pd, (n,))
        else:
            u, _ = observation.log_reported_max_range(s, newton_steps=spec.newton_steps)
            out[block] = jnp.broadcast_to(u, (n,))
    return out


class IntervalCensoredNormal(dist.Distribution):
    """``y = loc + scale·ε``, ε ~ N(0, 1), seen only as ``lo ≤ y ≤ hi``: the value is the
    pair ``(lo, hi)`` (last axis), its log density ``log(Φ(b) - Φ(a))`` with
    ``a = (lo - loc)/scale``, ``b = (hi - loc)/scale``, computed as
    ``log Φ(b) + log1mexp(log Φ(b) - log Φ(a))`` (no cancellation when the interval lies
    far in a tail). A censored row has ``loc`` = log R_max, ``scale`` = sigma_obs and
    the value ``(log lo, log hi)``.

    ``sample`` draws ``y`` and returns the zero-width interval ``(y, y)``: an exact
    replicate (what a predictive check compares with the interval)."""

    arg_constraints = {"loc": dist.constraints.real, "scale": dist.constraints.positive}
    support = dist.constraints.ordered_vector
    pytree_data_fields = ("loc", "scale")

    def __init__(self, loc, scale, *, validate_args=None):
        self.loc, self.scale = loc, scale
        batch_shape = jax.lax.broadcast_shapes(jnp.shape(loc), jnp.shape(scale))
        super().__init__(batch_shape=batch_shape, event_shape=(2,), validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        eps = jax.random.normal(key, tuple(sample_shape) + self.batch_shape)
        y = self.loc + self.scale * eps
        return jnp.stack([y, y], axis=-1)

    def log_prob(self, value):
        la = log_norm_cdf((value[..., 0] - self.loc) / self.scale)
        lb = log_norm_cdf((value[..., 1] - self.loc) / self.scale)
        return lb + log1mexp(lb - la)


class SignalResidual(dist.Distribution):
    """Point rows under ``likelihood="signal"``: the density of ``log R_obs`` through the
    residual ``r = log G(R_obs) - log(S_th/S_tx)`` ~ Normal(0, |h'|·sigma) (Student-t,
    ν = :data:`STUDENT_NU`, when ``robust``), with the Jacobian ``log|h'|``,
    ``h' = d log G/d log R`` at R_obs (module docstring). ``scene`` is the rows' scene
    (:func:`lrfcal.inference.observation_model.row_scene`); ``n`` the number of rows.
    No ``sample``: drawing R_obs needs the root solve this likelihood avoids."""

    arg_constraints = {"sigma": dist.constraints.positive}
    support = dist.constraints.real
    pytree_data_fields = ("scene", "sigma")
    pytree_aux_fields = ("robust",)

    def __init__(self, scene, sigma, n: int, robust: bool = False, *, validate_args=None):
        self.scene, self.sigma, self.robust = scene, sigma, bool(robust)
        super().__init__(batch_shape=(int(n),), validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        raise NotImplementedError(
            "likelihood='signal' has no sampler for R_obs (it avoids the root solve); "
            "replicate with likelihood='range'"
        )

    def log_prob(self, value):
        s = self.scene
        y_true = value - observation.log_reported_factor(s)
        r, slope = jax.jvp(
            lambda uu: log_gain_at_log_range(s, uu) - log_required_gain(s),
            (y_true,),
            (jnp.ones_like(y_true),),
        )
        scale = jnp.abs(slope) * self.sigma
        base = dist.StudentT(STUDENT_NU, 0.0, scale) if self.robust else dist.Normal(0.0, scale)
        return jnp.broadcast_to(base.log_prob(r) + jnp.log(jnp.abs(slope)), self.batch_shape)


def row_distributions(spec: Spec, data: dict, draws: dict, pred: dict | None = None) -> dict:
    """Per row kind, ``(distribution, observed value)``: one batch entry per row, the
    observation model of the module docstring. Point rows: ``log R_obs`` under
    Normal(log R_max, sigma_obs) (Student-t with ``robust``; :class:`SignalResidual`
    under ``likelihood="signal"``); censored rows: ``(log lo, log hi)`` under
    :class:`IntervalCensoredNormal`; trial rows: detections under
    Binomial(shots, P_d), P_d clipped to [:data:`PD_CLIP`, 1 - :data:`PD_CLIP`].
    ``pred`` from :func:`predict_rows` if at hand."""
    sigma = draws.get("sigma_obs")
    if pred is None:
        blocks = BLOCKS[1:] if spec.likelihood == "signal" else BLOCKS
        pred = predict_rows(spec, data, draws, blocks)
    out = {}
    if spec.counts[0]:
        blk = data["point"]
        if spec.likelihood == "signal":
            s = observation.row_scene(spec, data["scene"], blk, draws)
            d = SignalResidual(s, sigma, spec.counts[0], spec.robust)
        else:
            u = pred["point"]
            d = dist.StudentT(STUDENT_NU, u, sigma) if spec.robust else dist.Normal(u, sigma)
        out["point"] = (d, blk["log_y"])
    if spec.counts[1]:
        blk = data["censored"]
        value = jnp.stack([blk["log_lo"], blk["log_hi"]], axis=-1)
        out["censored"] = (IntervalCensoredNormal(pred["censored"], sigma), value)
    if spec.counts[2]:
        blk = data["trial"]
        pd = jnp.clip(pred["trial"], PD_CLIP, 1.0 - PD_CLIP)
        out["trial"] = (dist.Binomial(blk["shots"], probs=pd), blk["detections"])
    return out


class PaddedRows(dist.MaskedDistribution):
    """The rows of one kind, padded to a bucket size (``build_problem(pad_rows=True)``):
    a row whose mask is False adds exactly 0 to the log density. A padded row holds a
    copy of a real row, so its log density, and its gradient, are finite wherever the
    real row's are, and ``jnp.where`` passes them no NaN (numpyro's own mask replaces the
    value by a point of the support instead, where the rows' functions need not be
    finite)."""

    def log_prob(self, value, intermediates=None):
        return jnp.where(self._mask, self.base_dist.log_prob(value), 0.0)


def row_log_likelihood(spec: Spec, data: dict, draws: dict, pred: dict | None = None) -> dict:
    """Per row kind, the log-likelihood of each row (the observed sites of the model and
    the ``log_likelihood`` group; ``pred`` from :func:`predict_rows` if at hand)."""
    return {k: d.log_prob(v) for k, (d, v) in row_distributions(spec, data, draws, pred).items()}


def model(spec: Spec, data: dict, ridge: bool = True):
    """numpyro model. Sites: C, rho, alpha_per_km, cos_phi (those with priors),
    sigma_obs, log_identified, and one observed site per row kind (``point_obs``,
    ``censored_obs``, ``trial_obs``) in a plate named after the kind, one value per row
    (:func:`row_distributions`). ``data["ridge_noise"]`` (when the spec has a ridge and
    sigma_obs) is the noise scaling of :func:`sample_ridge`, ``data["ridge_shear"]``
    (a ridge and one free α, :func:`sheared`) its shear (none: :data:`SHEAR_OFF`, so
    the sites are the same with or without it). ``ridge=False`` samples the components
    from their priors directly (prior draws)."""
    noise, sigma = data.get("ridge_noise"), None
    if spec.needs_sigma and noise is not None:  # the noise scaling needs sigma_obs first
        sigma = numpyro.sample("sigma_obs", spec.prior["sigma_obs"].distribution())
    shear = data.get("ridge_shear")
    if shear is None and sheared(spec):  # the sites depend on the spec alone
        shear = jnp.asarray(SHEAR_OFF)
    draws = sample_physical(spec, ridge, noise, sigma, shear)
    numpyro.deterministic("log_identified", log_identified(spec, data, draws))
    if spec.needs_sigma:
        if sigma is None:
            sigma = numpyro.sample("sigma_obs", spec.prior["sigma_obs"].distribution())
        draws["sigma_obs"] = sigma
    blocks = BLOCKS[1:] if spec.likelihood == "signal" else BLOCKS
    pred = predict_rows(spec, data, draws, blocks)
    for block, (d, value) in row_distributions(spec, data, draws, pred).items():
        if spec.padded:
            d = PaddedRows(d, data[block]["mask"])
        with numpyro.plate(block, spec.counts[BLOCKS.index(block)]):
            numpyro.sample(f"{block}_obs", d, obs=value)
