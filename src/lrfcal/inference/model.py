"""The numpyro model ``model(spec, data)``: priors on C, ρ, α, cos φ (optionally per group),
and one likelihood term per observation row chosen by the row's kind.

The problem is split in two (issue 11):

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
* censored rows: ``P(lo ≤ R_max·e^ε ≤ hi)``, ε ~ N(0, sigma_obs);
* trial rows: ``detections ~ Binomial(shots, P_d(range))``;
* ``likelihood="signal"`` replaces the point-row root solve by the residual
  ``r = log G(R_obs) - log(S_th/S_tx)``. To first order ``r = h'(u)·(log R_obs - log R_max)``
  with ``h' = d log G/d log R`` at R_obs, so ``r ~ Normal(0, |h'|·sigma_obs)`` with the
  Jacobian ``log|h'|``: the same noise model, linearised. Cheaper, approximate.

Every reported range goes through :mod:`lrfcal.inference.observation` (refraction, per-row
scenes), which the predictive groups, ``simulate``, SBC and ``forecast`` share.

The ridge: C, ρ and cos φ enter G only through ``C·ρ·cos φ`` (PHYSICS.md §6); see
:func:`sample_ridge`.

Modules: the spec, the data and :func:`build_problem` are in
:mod:`lrfcal.inference.model_problem`; the parameter sites, the ridge and
``log_identified`` in :mod:`lrfcal.inference.model_params`. This module holds the
likelihood and the model, and re-exports the names of both.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from lrfcal.inference import observation
from lrfcal.inference.model_params import (
    identified_dim,
    log_identified,
    population_link,
    sample_parameter,
    sample_physical,
    sample_ridge,
)
from lrfcal.inference.model_problem import (
    BLOCKS,
    LIKELIHOODS,
    RIDGE_ORDER_DRAWS,
    CalibrationError,
    Problem,
    Spec,
    build_problem,
    obs_col,
)
from lrfcal.link import log_gain_at_log_range, log_required_gain
from lrfcal.special import log1mexp, log_norm_cdf

__all__ = [
    "Spec",
    "Problem",
    "build_problem",
    "model",
    "prior_model",
    "predict_rows",
    "row_log_likelihood",
    "population_link",
    "log_identified",
    "identified_dim",
    "CalibrationError",
    "BLOCKS",
    "LIKELIHOODS",
    "PD_CLIP",
    "RIDGE_ORDER_DRAWS",
    "STUDENT_NU",
    "obs_col",
    "sample_parameter",
    "sample_ridge",
]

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


def _signal_residual_log_lik(spec, data, draws, sigma):
    blk = data["point"]
    s = observation.row_scene(spec, data["scene"], blk, draws)
    y_true = blk["log_y"] - observation.log_reported_factor(s)
    r, slope = jax.jvp(
        lambda uu: log_gain_at_log_range(s, uu) - log_required_gain(s),
        (y_true,),
        (jnp.ones_like(y_true),),
    )
    scale = jnp.abs(slope) * sigma
    base = dist.StudentT(STUDENT_NU, 0.0, scale) if spec.robust else dist.Normal(0.0, scale)
    return jnp.broadcast_to(base.log_prob(r) + jnp.log(jnp.abs(slope)), (spec.counts[0],))


def row_log_likelihood(spec: Spec, data: dict, draws: dict, pred: dict | None = None) -> dict:
    """Per row kind, the log-likelihood of each row (the pointwise terms of the model and
    of the ``log_likelihood`` group; ``pred`` from :func:`predict_rows` if at hand)."""
    sigma = draws.get("sigma_obs")
    if pred is None:
        blocks = BLOCKS[1:] if spec.likelihood == "signal" else BLOCKS
        pred = predict_rows(spec, data, draws, blocks)
    out = {}
    if spec.counts[0]:
        if spec.likelihood == "signal":
            out["point"] = _signal_residual_log_lik(spec, data, draws, sigma)
        else:
            u = pred["point"]
            d = dist.StudentT(STUDENT_NU, u, sigma) if spec.robust else dist.Normal(u, sigma)
            out["point"] = d.log_prob(data["point"]["log_y"])
    if spec.counts[1]:
        u, blk = pred["censored"], data["censored"]
        la = log_norm_cdf((blk["log_lo"] - u) / sigma)
        lb = log_norm_cdf((blk["log_hi"] - u) / sigma)
        out["censored"] = lb + log1mexp(lb - la)
    if spec.counts[2]:
        blk = data["trial"]
        pd = jnp.clip(pred["trial"], PD_CLIP, 1.0 - PD_CLIP)
        out["trial"] = dist.Binomial(blk["shots"], probs=pd).log_prob(blk["detections"])
    return out


def model(spec: Spec, data: dict, ridge: bool = True):
    """numpyro model. Sites: C, rho, alpha_per_km, cos_phi (those with priors),
    sigma_obs, log_identified, and one factor per row kind (``point_obs``,
    ``censored_obs``, ``trial_obs``). ``ridge=False`` samples the components from their
    priors directly (prior draws)."""
    draws = sample_physical(spec, ridge)
    numpyro.deterministic("log_identified", log_identified(spec, data, draws))
    if spec.needs_sigma:
        draws["sigma_obs"] = numpyro.sample("sigma_obs", spec.prior["sigma_obs"].distribution())
    blocks = BLOCKS[1:] if spec.likelihood == "signal" else BLOCKS
    pred = predict_rows(spec, data, draws, blocks)
    for block, terms in row_log_likelihood(spec, data, draws, pred).items():
        numpyro.factor(f"{block}_obs", jnp.sum(terms))
