"""Parameter sites of :func:`lrfcal.inference.model.model`: the priors (scalar, per
group, partially pooled), the C·ρ·cos φ ridge coordinates, and the identified product
``log_identified`` = log(C·ρ·cos φ).

The ridge: C, ρ and cos φ enter G only through ``C·ρ·cos φ`` (PHYSICS.md §6); see
:func:`sample_ridge`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from lrfcal.inference.priors import Prior
from lrfcal.parameters import RIDGE_PARAMETERS

if TYPE_CHECKING:
    from lrfcal.inference.model_problem import Spec

__all__ = [
    "population_link",
    "sample_parameter",
    "sample_ridge",
    "sample_physical",
    "identified_dim",
    "log_identified",
    "IDENTIFYING_FIELDS",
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


def _log_bound(x: float) -> float:
    """log of a support bound; a support open at 0 has log bound -inf (no draw is 0)."""
    return math.log(x) if x > 0 else -math.inf


def sample_ridge(spec: Spec) -> dict:
    """C·ρ·cos φ ridge coordinates (the default for NUTS, emcee and MAP).

    Sample t0 -> κ = log(Π x_i) within its feasible interval, then each component but the
    widest-prior one (the pivot) within the interval left feasible by κ and the others,
    the pivot taking what remains. The map t -> (x_i) is a bijection onto the prior
    support; its log-Jacobian is added, so the target density is exactly the
    posterior. A support open at 0 (``uniform(0, 1)``) has log bound -inf, which the
    interval maps handle: no draw is ever exactly 0. κ is what the data pin down, the t_j
    move along the ridge where only the priors speak: the geometry is close to a
    product, and NUTS sees no curved ridge.
    """
    import numpyro.distributions.constraints as C

    names = spec.ridge
    pri = [spec.prior[k] for k in names]
    log_lo = [_log_bound(p.support[0]) for p in pri]
    log_hi = [_log_bound(p.support[1]) for p in pri]
    flat = dist.ImproperUniform(C.real, (), ())
    t0 = numpyro.sample("ridge_t_log_product", flat)
    kappa, logdet = _interval(sum(log_lo), sum(log_hi), t0)
    rem = kappa
    logs = {}
    for j, name in enumerate(names[:-1]):
        after_lo, after_hi = sum(log_lo[j + 1 :]), sum(log_hi[j + 1 :])
        lo = jnp.maximum(log_lo[j], rem - after_hi)
        hi = jnp.minimum(log_hi[j], rem - after_lo)
        t = numpyro.sample(f"ridge_t_{name}", flat)
        logs[name], ld = _interval(lo, hi, t)
        logdet = logdet + ld
        rem = rem - logs[name]
    logs[names[-1]] = rem
    out = {}
    lp = logdet
    for name, p in zip(names, pri, strict=True):
        x = jnp.exp(logs[name])
        lp = lp + p.distribution().log_prob(x) + logs[name]
        out[name] = numpyro.deterministic(name, x)
    numpyro.factor("ridge_prior", lp)
    return out


def sample_physical(spec: Spec, ridge: bool) -> dict:
    """Sample every free parameter: the ridge components through :func:`sample_ridge`
    when ``ridge`` (and the spec has a ridge), the others from their priors."""
    draws = sample_ridge(spec) if ridge and spec.ridge else {}
    for name in spec.free:
        if name not in draws:
            draws[name] = sample_parameter(spec.prior[name], spec.labels(name))
    return draws


#: Per-row columns that set a factor of the identified product C·ρ·cos φ, and how each
#: turns into the log of that factor (file units).
IDENTIFYING_FIELDS = {
    "calibration.operational_coefficient": jnp.log,
    "target.reflectance": jnp.log,
    "target.cos_incidence": jnp.log,
    "target.incidence_deg": lambda deg: jnp.log(jnp.cos(jnp.deg2rad(deg))),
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
    fixed = {
        "calibration.operational_coefficient": "C",
        "target.reflectance": "rho",
        "target.cos_incidence": "cos_phi",
        "target.incidence_deg": "cos_phi",
    }
    for field, values in data.get("row_fields", {}).items():
        parts[fixed[field]] = IDENTIFYING_FIELDS[field](values)
    total = 0.0
    for k, part in parts.items():
        if k in draws and spec.labels(k) is not None:
            part = part[data["row_codes"][spec.prior[k].per]]
        total = total + part
    return jnp.broadcast_to(total, (sum(spec.counts),))
