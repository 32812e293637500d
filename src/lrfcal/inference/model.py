"""The numpyro model: priors on C, ρ, α, cos φ (optionally per group), a likelihood per
observation row chosen by the row's kind, all calling the one forward model.

Likelihoods (PHYSICS.md §4, DESIGN.md):

* point rows: ``log R_obs ~ Normal(log R_max, sigma_obs)`` (or Student-t, ν = 4, with
  ``robust=True``);
* censored rows: ``P(lo ≤ R_max·e^ε ≤ hi)``, ε ~ N(0, sigma_obs);
* trial rows: ``detections ~ Binomial(shots, P_d(range))``;
* ``likelihood="signal"`` replaces the point-row root solve by the residual
  ``r = log G(R_obs) - log(S_th/S_tx)``. To first order ``r = h'(u)·(log R_obs - log R_max)``
  with ``h' = d log G/d log R`` at R_obs, so ``r ~ Normal(0, |h'|·sigma_obs)`` with the
  Jacobian ``log|h'|``: the same noise model, linearised. Cheaper, approximate.

The ridge: C, ρ and cos φ enter G only through ``C·ρ·cos φ`` (PHYSICS.md §6). NUTS runs in
numpyro's unconstrained space with a dense mass matrix, which makes the straight part
of the ridge cheap; the model also records the identified combination
``log_identified = log(C·ρ·cos φ)``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from lrfcal.data import KIND_CENSORED, KIND_POINT, KIND_TRIAL, Observations
from lrfcal.detection import detection_probability
from lrfcal.effects.atmosphere import reported_range_factor
from lrfcal.inference.priors import Prior, default_priors
from lrfcal.link import log_gain_at_log_range, log_required_gain
from lrfcal.rmax import DEFAULT_NEWTON_STEPS, solve_log_range
from lrfcal.scene import FIELDS, Scene, SceneError, with_params
from lrfcal.special import log1mexp, log_norm_cdf

__all__ = ["Problem", "build_problem", "model", "take_rows", "PHYSICAL"]

PHYSICAL = ("C", "rho", "alpha_per_km", "cos_phi")
STUDENT_NU = 4.0


class CalibrationError(ValueError):
    """Priors, data and scene do not fit together; the message says which."""


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """Everything the model needs, resolved once: scene per row, priors, data arrays."""

    scene: Scene
    rows: Scene  # the scene with per-row overrides (params of shape (n,) or scalar)
    obs: Observations
    priors: dict[str, Prior]
    likelihood: str = "range"
    robust: bool = False
    newton_steps: int = DEFAULT_NEWTON_STEPS
    ridge: tuple[str, ...] = ()  # ridge components, narrowest prior first, pivot last

    @property
    def free(self) -> tuple[str, ...]:
        return tuple(p for p in PHYSICAL if p in self.priors)

    def group(self, name: str):
        """(codes per row, labels) for a parameter's ``per`` column, or None."""
        pr = self.priors.get(name)
        if pr is None or pr.per is None:
            return None
        return self.obs.groups[pr.per]

    @property
    def needs_sigma(self) -> bool:
        return bool(np.any(self.obs.kind != KIND_TRIAL))


def take_rows(scene: Scene, idx, n: int) -> Scene:
    """The rows ``idx`` of a per-row scene (params of shape (n,) are indexed)."""
    idx = np.asarray(idx)
    p = {
        k: (v[idx] if jnp.ndim(v) == 1 and jnp.shape(v)[0] == n else v)
        for k, v in scene.params.items()
    }
    return Scene(p, scene.config, scene.source)


def _row_scene(scene: Scene, obs: Observations, priors) -> Scene:
    rows = scene
    for field, vals in obs.overrides.items():
        internal, factor = FIELDS.get(field, ("cos_phi", None))
        if (
            field in ("atmosphere.extinction_per_km", "atmosphere.visibility_km")
            and "alpha_per_km" in priors
        ):
            raise CalibrationError(
                f"{obs.path}: column {obs_col(obs, field)!r}: alpha_per_km has a prior, so the "
                "rows cannot also fix the extinction (drop the column or the prior)"
            )
        if field == "target.incidence_deg" and "cos_phi" in priors:
            raise CalibrationError(
                f"{obs.path}: column {obs_col(obs, field)!r}: cos_phi has a "
                "prior, so the rows cannot also fix the incidence"
            )
        missing = np.isnan(vals)
        if missing.any():
            if internal not in scene.params:
                row = int(np.flatnonzero(missing)[0]) + 2
                raise CalibrationError(
                    f"{obs.path}: row {row}, column {obs_col(obs, field)!r}:"
                    " empty, and the scene has no value to fall back on"
                )
            base = np.asarray(scene.params[internal])
            if field == "target.incidence_deg":
                base = np.degrees(np.arccos(base))
            else:
                base = base / factor
            vals = np.where(missing, base, vals)
        try:
            rows = with_params(rows, **{field: jnp.asarray(vals)})
        except SceneError as e:
            raise CalibrationError(f"{obs.path}: column {obs_col(obs, field)!r}: {e}") from None
    return rows


def obs_col(obs: Observations, field: str) -> str:
    return next((c for c, f in obs.override_columns.items() if f == field), field)


def build_problem(
    scene: Scene,
    obs: Observations,
    priors: dict[str, Prior] | None = None,
    *,
    likelihood: str = "range",
    robust: bool = False,
    newton_steps: int = DEFAULT_NEWTON_STEPS,
) -> Problem:
    """Resolve scene, observations and priors into a :class:`Problem` (validates)."""
    if likelihood not in ("range", "signal"):
        raise CalibrationError(f"likelihood must be 'range' or 'signal', got {likelihood!r}")
    if priors is None:
        priors = default_priors(scene, obs.groups)
        if "condition" not in obs.groups and "atmosphere" not in "".join(scene.effects):
            priors.pop("alpha_per_km")
        if any(
            f in obs.overrides for f in ("atmosphere.extinction_per_km", "atmosphere.visibility_km")
        ):
            priors.pop("alpha_per_km", None)
        if "target.incidence_deg" in obs.overrides:
            priors.pop("cos_phi", None)
    priors = dict(priors)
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
    if np.any(obs.kind == KIND_TRIAL) and "threshold_factor" not in scene.params:
        raise CalibrationError(
            f"{scene.config.source_path}: receiver.threshold_factor: "
            "detection-trial rows need N_f for P_d"
        )
    rows = _row_scene(scene, obs, priors)
    ridge = [k for k in ("C", "rho", "cos_phi") if k in priors and priors[k].per is None]
    if len(ridge) >= 2:
        key = jax.random.PRNGKey(0)
        width = {
            k: float(np.std(np.log(np.asarray(priors[k].distribution().sample(key, (4000,))))))
            for k in ridge
        }
        ridge = sorted(ridge, key=lambda k: width[k])
    else:
        ridge = []
    return Problem(scene, rows, obs, priors, likelihood, robust, newton_steps, tuple(ridge))


# --------------------------------------------------------------------------------------
def _link(pr: Prior):
    lo, hi = pr.support
    if math.isfinite(hi):
        return (
            lambda x: jnp.log(x - lo) - jnp.log(hi - x),
            lambda y: lo + (hi - lo) * jax.nn.sigmoid(y),
        )
    return (lambda x: jnp.log(x - lo), lambda y: lo + jnp.exp(y))


def sample_parameter(pr: Prior, labels: tuple[str, ...] | None):
    """Sample one parameter site (scalar, per group, or partially pooled)."""
    n_groups = None if labels is None else len(labels)
    if n_groups is None:
        return numpyro.sample(pr.name, pr.distribution())
    d = pr.distribution(labels)
    if pr.pool != "partial":
        with numpyro.plate(pr.per, n_groups):
            return numpyro.sample(pr.name, d)
    fwd, inv = _link(pr)
    centre = numpyro.sample(f"{pr.name}_pop", d)
    tau = numpyro.sample(f"{pr.name}_tau", dist.HalfNormal(pr.pool_scale))
    with numpyro.plate(pr.per, n_groups):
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


def sample_ridge(problem: Problem) -> dict:
    """C·ρ·cos φ ridge coordinates (the default for NUTS, emcee and MAP).

    Sample t0 -> κ = log(Π x_i) within its feasible interval, then each component but the
    widest-prior one (the pivot) within the interval left feasible by κ and the others,
    the pivot taking what remains. The map t -> (x_i) is a bijection onto the prior
    support; its log-Jacobian is added, so the target density is exactly the
    posterior. κ is what the data pin down, the t_j move along the ridge where only the
    priors speak: the geometry is close to a product, and NUTS sees no curved ridge.
    """
    import numpyro.distributions.constraints as C

    names = problem.ridge
    pri = [problem.priors[k] for k in names]
    log_lo = [jnp.log(p.support[0]) if p.support[0] > 0 else -jnp.inf for p in pri]
    log_hi = [jnp.log(p.support[1]) for p in pri]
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


def row_values(problem: Problem, draws: dict) -> dict:
    """Per-row values of the physical parameters from site values (scalar or per group)."""
    out = {}
    for name in problem.free:
        v = draws[name]
        g = problem.group(name)
        out[name] = v[..., jnp.asarray(g[0])] if g is not None else v
    return out


def log_model_range(problem: Problem, values: dict, idx) -> tuple[jax.Array, jax.Array]:
    """log of the *reported* R_max for rows ``idx`` (refraction bias included) and status."""
    sub = take_rows(problem.rows, idx, problem.obs.n)
    vals = {k: (v[..., idx] if jnp.ndim(v) >= 1 else v) for k, v in values.items()}
    s = with_params(sub, **vals)
    u, status = solve_log_range(s, newton_steps=problem.newton_steps)
    if s.config.refraction:
        u = u + jnp.log(reported_range_factor(s))
    return u, status


def model(problem: Problem, ridge: bool = True):
    """numpyro model. Sites: C, rho, alpha_per_km, cos_phi (those with priors),
    sigma_obs, log_identified, and observed log_max_range / censored / detections.
    ``ridge=False`` samples the components from their priors directly (prior draws)."""
    obs = problem.obs
    draws = sample_ridge(problem) if ridge and problem.ridge else {}
    for name in problem.free:
        if name in draws:
            continue
        g = problem.group(name)
        draws[name] = sample_parameter(problem.priors[name], None if g is None else g[1])
    values = row_values(problem, draws)
    comb = [
        jnp.log(values[k]) if k in values else jnp.log(problem.rows.params[k2])
        for k, k2 in (("C", "C"), ("rho", "reflectance"), ("cos_phi", "cos_phi"))
    ]
    log_ident = comb[0] + comb[1] + comb[2]
    numpyro.deterministic(
        "log_identified",
        log_ident if jnp.ndim(log_ident) == 0 else jnp.broadcast_to(log_ident, (obs.n,)),
    )
    sigma = (
        numpyro.sample("sigma_obs", problem.priors["sigma_obs"].distribution())
        if problem.needs_sigma
        else None
    )

    pt = obs.rows(KIND_POINT)
    if pt.size:
        y = jnp.log(jnp.asarray(obs.max_range_m[pt]))
        if problem.likelihood == "range":
            u, _ = log_model_range(problem, values, pt)
            d = dist.StudentT(STUDENT_NU, u, sigma) if problem.robust else dist.Normal(u, sigma)
            with numpyro.plate("point_obs", pt.size):
                numpyro.sample("log_max_range", d, obs=y)
        else:
            sub = with_params(
                take_rows(problem.rows, pt, obs.n),
                **{k: (v[..., pt] if jnp.ndim(v) >= 1 else v) for k, v in values.items()},
            )
            y_true = y - jnp.log(reported_range_factor(sub)) if sub.config.refraction else y
            r, slope = jax.jvp(
                lambda uu: log_gain_at_log_range(sub, uu) - log_required_gain(sub),
                (y_true,),
                (jnp.ones_like(y_true),),
            )
            scale = jnp.abs(slope) * sigma
            base = (
                dist.StudentT(STUDENT_NU, 0.0, scale) if problem.robust else dist.Normal(0.0, scale)
            )
            with numpyro.plate("point_obs", pt.size):
                numpyro.factor("log_max_range", base.log_prob(r) + jnp.log(jnp.abs(slope)))
    ce = obs.rows(KIND_CENSORED)
    if ce.size:
        u, _ = log_model_range(problem, values, ce)
        a = (jnp.log(jnp.asarray(obs.range_lo_m[ce])) - u) / sigma
        b = (jnp.log(jnp.asarray(obs.range_hi_m[ce])) - u) / sigma
        la, lb = log_norm_cdf(a), log_norm_cdf(b)
        with numpyro.plate("censored_obs", ce.size):
            numpyro.factor("censored", lb + log1mexp(lb - la))
    tr = obs.rows(KIND_TRIAL)
    if tr.size:
        sub = with_params(
            take_rows(problem.rows, tr, obs.n),
            **{k: (v[..., tr] if jnp.ndim(v) >= 1 else v) for k, v in values.items()},
        )
        rng = jnp.asarray(obs.range_m[tr])
        if sub.config.refraction:
            rng = rng / reported_range_factor(sub)
        pd = jnp.clip(detection_probability(sub, rng), 1e-12, 1.0 - 1e-12)
        with numpyro.plate("trial_obs", tr.size):
            numpyro.sample(
                "detections",
                dist.Binomial(jnp.asarray(obs.shots[tr]), probs=pd),
                obs=jnp.asarray(obs.detections[tr]),
            )
