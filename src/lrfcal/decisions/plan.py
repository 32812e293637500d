"""``lrfcal plan``: rank candidate trials by what they are expected to teach.

Parameters θ: the log of every calibrated parameter (C, ρ, cos φ, α per condition, ...)
and log σ_obs. C, ρ and cos φ enter the range equation through C·ρ·cos φ only (PHYSICS.md
§6), which in log coordinates is a linear combination, so every quantity below depends
on the identified combination (log C·ρ·cos φ, α per condition) alone.

A candidate row predicts, per draw, through the one observation model
(:func:`lrfcal.inference.model.predict_rows`, per-row scenes of
:mod:`lrfcal.inference.observation_model`):

* a **point** row: y = log R_rep,max(θ) + σ_obs·ε;
* a **trial** row: y ~ Binomial(shots, P_d(range; θ)).

Scores (``target``, see :mod:`lrfcal.decisions.target`):

* variance targets (``rmax``, ``r_pd``): the expected reduction of the posterior
  variance of g(θ) (log R_max or log R_p at a stated condition),
  Var[g] − E_y[Var[g | y]];
* ``eig``: the expected information gain on θ, E_y[KL(p(θ|y) ‖ p(θ))] [nats]. σ_obs
  is a plug-in here (σ̂ with σ̂⁻² = E[σ_obs⁻²]): the gain is on (log C·ρ·cos φ, α).

Two estimators (``method``):

* ``"nmc"`` (default), nested Monte Carlo: ``outer_draws`` draws θ_n with a simulated
  outcome y_n each (common random numbers: the same ε_n / uniform u_n for every
  candidate, so scores of different candidates are compared on the same noise), and
  ``inner_draws`` other draws θ_m reweighted by p(y_n | θ_m) (self-normalised
  importance sampling). Var[g|y_n] ≈ Σ w_m (g_m − ḡ_w)²;
  EIG ≈ mean_n[log p(y_n|θ_n) − log mean_m p(y_n|θ_m)]. A trial's count has only
  shots + 1 values, so for trial rows y is summed over its support instead of sampled
  (the same expectation, no outcome noise; cost ∝ shots). Both have O(1/M) bias. The
  standard error (``score_se``, ``eig_se``) adds the outer draws' spread and the
  inner draws' part (spread over 4 disjoint batches of the inner draws / 2). The
  draws are taken in a seeded random order (also when every draw is kept), so the
  inner and outer draws are random parts of the posterior, not chains or runs of
  autocorrelated draws, and a new seed is a new replication that this s.e. describes.
  A score within 2 s.e. of 0 (``within_mc_error``) is printed as "≈ 0": the scores
  cannot be negative, and such an estimate does not tell the candidate from none.
* ``"linear"``, Bayes linear (statistical linearisation over the draws): (g, y) are
  taken jointly Gaussian with the moments of the posterior draws, μ(θ) = E[y|θ] and
  v(θ) = Var[y|θ] (point: log R_max and σ_obs²; trial: shots·P_d and
  shots·P_d(1−P_d)): Var[g|y] = Var g − Cov(g, μ)²/(Var μ + E v) and
  EIG = ½ log(1 + Var μ/E v). Exact for a linear-Gaussian model; for any model its
  Var[g|y] bounds E_y[Var(g|y)] from above (its reduction is conservative). Its EIG
  has no such bound: for a trial whose P_d is 0 or 1 for most draws it overstates
  (reference (a), haze at 2300 m: 0.12 nats against 0.010 summed exactly).
  Deterministic and cheap; validated against nested MC in tests/decisions/test_plan.py.

With ``control=True`` (default) the NMC variance score uses the Bayes-linear one as a
control variate, NMC(inner) − linear(inner) + linear(all draws): the two move together
with the choice of inner draws, so this removes most of the inner-draw noise.

Why not a Jacobian per draw (Laplace, F = E_θ[Jᵀ R⁻¹ J], Σ' = (Σ⁻¹ + F)⁻¹)? On
reference problem (a) the data pin a combination of log C·ρ·cos φ and α along which
log R_max barely moves, while ∂ log R_max/∂ log α varies by ±30 % over the draws (it
is proportional to α·R): the local Jacobians miss that cancellation, and the Fisher
average overstated a clear-day point row's variance reduction about sevenfold (6.8 %
against 1 % by nested MC and by the draw moments).

The tables, files and the figure of a plan are at the end of this module.
"""

from __future__ import annotations

import functools
import json
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from scipy.stats import binom

from lrfcal.counts import DEFAULT_NEWTON_STEPS, PLAN_DEFAULTS, PLAN_METHODS
from lrfcal.decisions.target import (
    ALPHA_SOURCES,
    Candidates,
    Target,
    load_candidates,
    parse_target,
)
from lrfcal.errors import CalibrationError, PlanError, PriorError, SceneError
from lrfcal.forecasting.request import posterior_draws, scene_from_posterior
from lrfcal.inference.model import PD_CLIP, build_problem, predict_rows
from lrfcal.inference.observation_model import (
    log_reported_max_range,
    reported_range_at_probability,
    scene_with_values,
)
from lrfcal.inference.observations import KIND_POINT, KIND_TRIAL
from lrfcal.inference.posterior import as_posterior
from lrfcal.inference.priors import parse_priors
from lrfcal.physics.atmosphere import extinction_per_m
from lrfcal.scene.fields import to_file
from lrfcal.scene.scene import Scene, with_params

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "linear_scores",
    "nmc_scores",
    "plan",
    "plan_problem",
    "parameter_draws",
    "stated_alpha",
    "within_mc_error",
    "METHODS",
    "DEFAULTS",
    "plan_table",
    "format_plan",
    "write_plan",
    "plot_plan",
]


def _moments(pred, sig, kind, shots):
    """Per candidate, over draws: the outcome's conditional mean μ(θ) and variance v(θ)
    (point: log R_max, σ_obs²; trial: shots·P_d, shots·P_d(1−P_d)). pred (S, K)."""
    p = np.clip(pred, PD_CLIP, 1 - PD_CLIP)
    trial = kind[None] == KIND_TRIAL
    mu = np.where(trial, shots[None] * p, pred)
    v = np.where(trial, shots[None] * p * (1 - p), sig[:, None] ** 2)
    return mu, v


def linear_scores(pred, sig, g, kind, shots) -> dict:
    """Bayes-linear (statistically linearised) scores from draws: pred (S, K), sig (S,),
    g (S,) or None. (g, y) are taken jointly Gaussian with the moments of the draws:
    Var[g|y] = Var g − Cov(g, μ)²/(Var μ + E v), EIG = ½ log(1 + Var μ / E v) (σ_obs at
    the plug-in σ̂). For any model the Bayes-linear variance bounds E_y[Var(g|y)] from
    above (the posterior mean is the best estimator, the linear one only the best
    linear one), so the linear reduction is conservative. Returns arrays (K,)."""
    sig_hat = np.full_like(sig, 1.0 / np.sqrt(np.mean(sig**-2.0)))
    mu, v = _moments(pred, sig_hat, kind, shots)
    eig = 0.5 * np.log1p(np.var(mu, axis=0) / np.mean(v, axis=0))
    out = {"eig": eig, "eig_se": np.zeros_like(eig)}
    if g is not None:
        mu, v = _moments(pred, sig, kind, shots)
        dg, dmu = g - g.mean(), mu - mu.mean(axis=0)
        cov = dg @ dmu / g.size
        out["var_before"] = np.full_like(eig, np.var(g))
        out["var_after"] = np.var(g) - cov**2 / (np.var(mu, axis=0) + np.mean(v, axis=0))
        out["var_after_se"] = np.zeros_like(eig)
    return out


@functools.partial(jax.jit, static_argnames=("with_var",))
def _nmc_kernel(pin, pout, y, yh, trial, shots, sig_in, sig_hat, g_in, *, with_var: bool):
    """Per candidate (lax.map): E[Var(g|y)] and EIG with their MC standard errors."""
    m = pin.shape[-1]
    g = g_in - jnp.mean(g_in)
    lsig = jnp.log(sig_in)

    def one(args):
        pi, po, yy, yyh, tr, n = args
        pc, poc = jnp.clip(pi, PD_CLIP, 1 - PD_CLIP), jnp.clip(po, PD_CLIP, 1 - PD_CLIP)
        l_trial = yy[:, None] * jnp.log(pc) + (n - yy[:, None]) * jnp.log1p(-pc)
        self_trial = yy * jnp.log(poc) + (n - yy) * jnp.log1p(-poc)
        lh_point = -0.5 * ((yyh[:, None] - pi) / sig_hat) ** 2
        self_point = -0.5 * ((yyh - po) / sig_hat) ** 2
        lh = jnp.where(tr, l_trial, lh_point)
        eig_n = jnp.where(tr, self_trial, self_point) - (jax.nn.logsumexp(lh, axis=1) - jnp.log(m))
        res = [jnp.mean(eig_n), jnp.std(eig_n) / jnp.sqrt(eig_n.size)]
        if with_var:
            l_point = -0.5 * ((yy[:, None] - pi) / sig_in) ** 2 - lsig
            w = jax.nn.softmax(jnp.where(tr, l_trial, l_point), axis=1)
            mean = w @ g
            var = w @ (g * g) - mean**2
            res += [jnp.mean(var), jnp.std(var) / jnp.sqrt(var.size)]
        return jnp.stack(res)

    return jax.lax.map(one, (pin, pout, y, yh, trial, shots))


def nmc_scores(pred_in, pred_out, sig_in, sig_out, g_in, kind, shots, seed: int) -> dict:
    """Nested-MC scores: predictions at M inner (M, K) and N outer (N, K) draws."""
    n, k = pred_out.shape
    rng = np.random.default_rng(seed)
    eps, u = rng.standard_normal(n), rng.uniform(size=n)  # common to every candidate
    sig_hat = 1.0 / np.sqrt(np.mean(sig_in**-2.0))
    trial = kind == KIND_TRIAL
    p_out = np.clip(pred_out, 0.0, 1.0)
    y_trial = binom.ppf(u[:, None], np.where(trial, shots, 1)[None], p_out)
    y = np.where(trial[None], y_trial, pred_out + sig_out[:, None] * eps[:, None]).T
    yh = np.where(trial[None], y_trial, pred_out + sig_hat * eps[:, None]).T
    with_var = g_in is not None
    res = np.asarray(
        _nmc_kernel(
            jnp.asarray(pred_in.T),
            jnp.asarray(pred_out.T),
            jnp.asarray(y),
            jnp.asarray(yh),
            jnp.asarray(trial),
            jnp.asarray(np.where(trial, shots, 0.0)),
            jnp.asarray(sig_in),
            float(sig_hat),
            jnp.asarray(g_in if with_var else np.zeros(pred_in.shape[0])),
            with_var=with_var,
        )
    )
    res = np.array(res)  # writable: trial rows are replaced below
    out = {"eig": res[:, 0], "eig_se": res[:, 1]}
    if with_var:
        out["var_before"] = np.full(k, np.var(g_in))
        out["var_after"], out["var_after_se"] = res[:, 2], res[:, 3]
    for j in np.flatnonzero(trial):  # a count has shots + 1 outcomes: sum, not sample
        exact = trial_sums(pred_in[:, j], pred_out[:, j], int(shots[j]), g_in)
        for key, v in exact.items():
            out[key][j] = v
    return out


def trial_sums(p_in, p_out, shots: int, g_in=None) -> dict:
    """The nested-MC targets of one trial row with the outcome summed over its support
    y = 0..shots instead of sampled (Rao-Blackwell: the same expectation over the outer
    draws, no outcome noise): per outer draw n, V_n = Σ_y P(y|θ_n)·Var_w(y)[g] and
    I_n = Σ_y P(y|θ_n)·[log P(y|θ_n) − log mean_m P(y|θ_m)]; their means and standard
    errors over n. Cost ∝ (shots + 1)·(inner + outer)."""
    ys = np.arange(shots + 1)[:, None]
    lin = binom.logpmf(ys, shots, np.clip(p_in, PD_CLIP, 1 - PD_CLIP)[None])  # (y, M)
    lout = binom.logpmf(ys, shots, np.clip(p_out, PD_CLIP, 1 - PD_CLIP)[None])  # (y, N)
    pout = np.exp(lout)
    top = lin.max(axis=1, keepdims=True)
    lmix = top[:, 0] + np.log(np.mean(np.exp(lin - top), axis=1))
    info = np.sum(pout * (lout - lmix[:, None]), axis=0)
    n = info.size
    out = {"eig": info.mean(), "eig_se": info.std() / np.sqrt(n)}
    if g_in is not None:
        w = np.exp(lin - top)
        w /= w.sum(axis=1, keepdims=True)
        g = g_in - g_in.mean()
        var_y = w @ g**2 - (w @ g) ** 2
        v = var_y @ pout
        out["var_after"], out["var_after_se"] = v.mean(), v.std() / np.sqrt(n)
    return out


#: The methods and default knobs (inner draws, outer draws, posterior draws at most),
#: defined in lrfcal.counts so that the command line shows them without loading JAX.
METHODS = PLAN_METHODS


DEFAULTS = PLAN_DEFAULTS


# --------------------------------------------------------------------------- draws
def _layout(posterior) -> tuple[tuple[str, str | None, int], ...]:
    """(name, group column or None, size) of every coordinate block of θ."""
    free = json.loads(posterior.attrs.get("free_parameters", "[]"))
    priors = json.loads(posterior.attrs.get("priors_json", "{}"))
    labels = json.loads(posterior.attrs.get("group_labels", "{}"))
    post = posterior["posterior"]
    out = []
    for name in [*free, "sigma_obs"]:
        if name not in post.data_vars:
            continue
        col = priors.get(name, {}).get("per")
        out.append((name, col, len(labels[col]) if col else 1))
    return tuple(out)


def parameter_draws(posterior, *, max_draws: int | None, seed: int = 0, new_alpha=()):
    """(θ draws (S, D): log of each parameter, layout) from a posterior, the draws of
    every group label aligned (one :func:`lrfcal.forecasting.request.posterior_draws` per label).

    ``new_alpha``: one entry per new condition (:class:`lrfcal.decisions.target.
    NewCondition`), appended to α's block after the calibrated labels: a number is a
    stated α [1/km] (a constant column: a known value), None a fresh draw from the
    population per posterior draw (``posterior_draws`` with group ``new``, the same
    draws ``lrfcal forecast --group condition=new`` uses; independent per entry)."""
    layout = list(_layout(posterior))
    labels = json.loads(posterior.attrs.get("group_labels", "{}"))
    cols = {col for _, col, _ in layout if col}
    choice = {c: str(labels[c][0]) for c in cols}
    base = posterior_draws(posterior, choice)
    blocks = []
    for j, (name, col, size) in enumerate(layout):
        if col is None:
            blocks.append(np.log(base[name])[:, None])
            continue
        per = [posterior_draws(posterior, {col: str(lab)})[name] for lab in labels[col]]
        if name == "alpha_per_km" and len(new_alpha):
            for k, a in enumerate(new_alpha):
                if a is None:
                    pop = posterior_draws(
                        posterior, choice | {col: "new"}, seed=_NEW_SEED * (k + 1) + seed
                    )
                    per.append(pop[name])
                else:
                    per.append(np.full(base[name].shape, float(a)))
            layout[j] = (name, col, size + len(new_alpha))
        blocks.append(np.log(np.stack(per, axis=1)))
    layout = tuple(layout)
    theta = np.concatenate(blocks, axis=1)
    # Always a seeded random order, also when every draw is kept: MCMC draws come chain
    # by chain and autocorrelated, and the estimators split them into inner and outer
    # draws by position (a split by position would put one chain in each part and make
    # the outer draws' standard error blind to their autocorrelation).
    take = theta.shape[0] if max_draws is None else min(max_draws, theta.shape[0])
    theta = theta[np.random.default_rng(seed).choice(theta.shape[0], take, replace=False)]
    if not np.all(np.isfinite(theta)):
        raise PlanError("posterior: a parameter draw is not positive (log is not finite)")
    return theta, layout


#: Seeds of the population draws of new conditions (entry k: 7919·(k + 1) + seed), apart
#: from the subsample's.
_NEW_SEED = 7919


def stated_alpha(scene: Scene, cands: Candidates) -> list[float | None]:
    """α [1/km] of each new condition of ``cands`` (None: drawn from the population):
    the scene with the stated visibility or extinction (:func:`lrfcal.scene.scene.with_params`,
    as ``lrfcal forecast --visibility-km`` sets it), its atmosphere's extinction."""
    out = []
    for new in cands.new_conditions:
        if new.field is None:
            out.append(None)
            continue
        try:
            ext = extinction_per_m(with_params(scene, **{new.field: new.value}))
        except SceneError as e:
            raise PlanError(f"{cands.obs.path}: {new.field}: {e}") from None
        out.append(float(to_file("atmosphere.extinction_per_km", float(np.asarray(ext)))))
    return out


def _unflatten(theta, layout) -> dict:
    out, i = {}, 0
    for name, col, size in layout:
        v = jnp.exp(theta[i : i + size])
        out[name] = v if col else v[0]
        i += size
    return out


# --------------------------------------------------------------------------- models
def plan_problem(posterior, scene: Scene, candidates: Candidates):
    """The calibration problem of the candidate rows (placeholder observed values): the
    posterior's priors, so the rows are validated exactly as data would be."""
    try:
        priors = parse_priors(tomllib.loads(posterior.attrs["priors_toml"]), "posterior")
        steps = int(posterior.attrs.get("newton_steps", DEFAULT_NEWTON_STEPS))
        return build_problem(scene, candidates.obs, priors, newton_steps=steps)
    except (CalibrationError, PriorError, SceneError) as e:
        raise PlanError(str(e)) from None


@functools.lru_cache(maxsize=16)
def _programs(spec, layout, target: Target | None, newton_steps: int):
    """Jitted per-draw programs (vmapped over draws) for one structure."""

    def predict(data, theta):
        pred = predict_rows(spec, data, _unflatten(theta, layout))
        return jnp.concatenate([pred[b] for b in ("point", "trial") if b in pred])

    def target_value(scene, codes, theta):
        vals = _unflatten(theta, layout)
        sigma = vals.pop("sigma_obs", None)
        phys = {}
        for name, col, _ in layout:
            if name == "sigma_obs" or (col and col not in codes):
                continue  # a group the target does not name: the scene's value
            phys[name] = vals[name][codes[col]] if col else vals[name]
        s = scene_with_values(scene, phys)
        if target.fields:
            s = with_params(s, **dict(target.fields))
        if target.kind == "rmax":
            return log_reported_max_range(s, newton_steps=newton_steps)[0]
        rp = reported_range_at_probability(s, target.p, sigma=sigma, newton_steps=newton_steps)
        return jnp.log(rp)

    progs = {"predict": jax.jit(jax.vmap(predict, in_axes=(None, 0)))}
    if target is not None and target.is_variance:
        progs["target"] = jax.jit(jax.vmap(target_value, in_axes=(None, None, 0)))
    return progs


def _order(obs) -> np.ndarray:
    """Candidate index of each prediction column (point rows first, then trials)."""
    return np.concatenate([obs.rows(KIND_POINT), obs.rows(KIND_TRIAL)])


def _target_codes(posterior, target: Target) -> dict:
    labels = json.loads(posterior.attrs.get("group_labels", "{}"))
    return {c: jnp.asarray([str(x) for x in labels[c]].index(lab)) for c, lab in target.group}


# --------------------------------------------------------------------------- scores
def _sigma(theta, layout) -> np.ndarray:
    names = [n for n, _, _ in layout]
    if "sigma_obs" not in names:
        return np.ones(theta.shape[0])
    return np.exp(theta[:, -1])  # sigma_obs is the last block (size 1)


# --------------------------------------------------------------------------- the plan
def _check_int(name: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise PlanError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return int(value)


def plan(
    posterior,
    scene: Scene | None,
    candidates: Candidates | str | Path | pd.DataFrame | xr.Dataset,
    *,
    target: str | Target = "rmax",
    method: str = "nmc",
    inner_draws: int = DEFAULTS["inner_draws"],
    outer_draws: int = DEFAULTS["outer_draws"],
    max_draws: int | None = DEFAULTS["max_draws"],
    seed: int = 0,
    control: bool = True,
) -> xr.Dataset:
    """Rank candidate trials by expected information (module docstring).

    Args:
        posterior: a calibration posterior (``lrfcal.calibrate`` / ``read_posterior``),
            or the path of a posterior file.
        scene: the scene (None: the posterior's own).
        candidates: a candidate CSV path, a pandas DataFrame or xarray Dataset with its
            columns, or a :func:`load_candidates` result.
        target: ``"rmax[:FIELD=V,...]"``, ``"r_pd:P[,...]"`` or ``"eig"``.
        method: ``"nmc"`` (nested Monte Carlo) or ``"linear"`` (linearised).
        inner_draws: NMC reweighted draws per simulated outcome; linear: draws the
            Fisher information is averaged over.
        outer_draws: NMC simulated outcomes (at most the draws left after the inner).
        max_draws: posterior draws taken at most (a seeded subsample).
        control: NMC variance scores use the Bayes-linear score as a control variate:
            NMC(inner) − linear(inner) + linear(all draws), which removes most of the
            inner-draw sampling noise (the two move together); False: plain NMC.

    Returns:
        a Dataset over ``candidate`` (file order): ``name``, ``row``, ``description``,
        ``score`` (the ranking quantity: expected variance reduction of the target
        [(log m)²] or EIG [nats]), ``score_se``, ``rank`` (1 = best), ``eig``, ``eig_se``,
        ``var_before``, ``var_after``, ``var_reduction_fraction``, ``alpha`` (which α
        the candidate's prediction used: ``calibrated``, ``stated``, ``population`` or
        ``fixed``, see :data:`lrfcal.decisions.target.ALPHA_SOURCES`),
        ``alpha_per_km_stated`` (the stated new condition's α, else NaN) and
        ``within_mc_error`` (score ≤ 2 score_se: not told apart from 0, shown as
        ``≈ 0``); attrs record the target, method, knobs and the new conditions.
    """
    if method not in METHODS:
        raise PlanError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    posterior = as_posterior(posterior, PlanError)
    inner = _check_int("inner_draws", inner_draws, 2)
    outer = _check_int("outer_draws", outer_draws, 2)
    if max_draws is not None:
        _check_int("max_draws", max_draws, 4)
    scene = scene_from_posterior(posterior) if scene is None else scene
    if not isinstance(target, Target):
        target = parse_target(target, scene, posterior)
    cands = candidates
    if not isinstance(cands, Candidates):
        cands = load_candidates(candidates, posterior)
    problem = plan_problem(posterior, scene, cands)
    alphas = stated_alpha(scene, cands)
    theta, layout = parameter_draws(posterior, max_draws=max_draws, seed=seed, new_alpha=alphas)
    s = theta.shape[0]
    if method == "nmc" and inner >= s:
        raise PlanError(f"inner_draws {inner}: the posterior has only {s} draws (use fewer)")
    inner = min(inner, s)
    outer = min(outer, s - inner) if method == "nmc" else 0
    progs = _programs(
        problem.spec, layout, target if target.is_variance else None, problem.newton_steps
    )
    inv = np.argsort(_order(cands.obs))
    kind, shots = cands.obs.kind, np.nan_to_num(cands.obs.shots)
    pred = np.asarray(progs["predict"](problem.data, jnp.asarray(theta)))[:, inv]
    sig = _sigma(theta, layout)
    g = None
    if target.is_variance:
        codes = _target_codes(posterior, target)
        g = np.asarray(progs["target"](scene, codes, jnp.asarray(theta)))
    res = linear_scores(pred, sig, g, kind, shots)
    if method == "nmc":
        res = _nested(pred, sig, g, kind, shots, inner, outer, seed + 1, control, res)
    if not all(np.all(np.isfinite(v)) for v in res.values()):
        bad = int(np.flatnonzero(~np.isfinite(next(iter(res.values()))))[:1].sum())
        raise PlanError(f"{cands.obs.path}: {cands.rows[bad]}: the score is not finite")
    return _dataset(cands, target, method, res, inner, outer, s, seed, alphas)


#: The inner draws are split into this many batches to estimate the inner-draw part of
#: the Monte Carlo error (the outer draws' part comes from their spread).
INNER_BATCHES = 4


def _nested_once(pred, sig, g, kind, shots, cut, out, seed, control) -> dict:
    """One nested-MC estimate from inner draws ``cut`` and outer draws ``out``, the
    variance score with the Bayes-linear control on those inner draws (``control``)."""
    res = nmc_scores(
        pred[cut], pred[out], sig[cut], sig[out], None if g is None else g[cut], kind, shots, seed
    )
    if g is not None:
        res["drop"] = res["var_before"] - res["var_after"]
        if control:
            lin = linear_scores(pred[cut], sig[cut], g[cut], kind, shots)
            res["drop"] = res["drop"] - (lin["var_before"] - lin["var_after"])
    return res


def _nested(pred, sig, g, kind, shots, inner, outer, seed, control, lin_all) -> dict:
    """Nested MC over the first ``inner`` draws (outer: the next ``outer``), with a
    standard error that adds the inner-draw part (spread of :data:`INNER_BATCHES`
    disjoint batches of the inner draws, divided by √batches) to the outer part."""
    out = slice(inner, inner + outer)
    full = _nested_once(pred, sig, g, kind, shots, slice(0, inner), out, seed, control)
    b = INNER_BATCHES if inner >= 2 * INNER_BATCHES else 1
    edges = np.linspace(0, inner, b + 1).astype(int)
    parts = [
        _nested_once(pred, sig, g, kind, shots, slice(lo, hi), out, seed, control)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True)
    ] if b > 1 else []  # fmt: skip

    def inner_se(key):
        if not parts:
            return 0.0
        return np.std([p[key] for p in parts], axis=0, ddof=1) / np.sqrt(len(parts))

    res = {"eig": full["eig"], "eig_se": np.hypot(full["eig_se"], inner_se("eig"))}
    if g is not None:
        base = lin_all if control else full
        res["var_before"] = base["var_before"]
        res["var_after"] = base["var_after"] - full["drop"] if control else full["var_after"]
        res["var_after_se"] = np.hypot(full["var_after_se"], inner_se("drop"))
    return res


#: A score at most this many standard errors above 0 is not told apart from 0 (one-sided
#: z = 2: a candidate with no information is shown as nonzero about 2 % of the time).
ZERO_SE = 2.0


def within_mc_error(score, se) -> np.ndarray:
    """Scores that cannot be negative but are within Monte Carlo error of 0 (≤ 2 s.e.,
    negative estimates included): printed and plotted as ``≈ 0``."""
    return np.asarray(score) <= ZERO_SE * np.asarray(se)


def _alpha_columns(cands: Candidates, alphas) -> tuple[np.ndarray, np.ndarray]:
    """Per candidate: which α it used (a key of ALPHA_SOURCES) and the stated α [1/km]
    (NaN unless stated)."""
    stated = np.full(cands.n, np.nan)
    for i in range(cands.n):
        new = cands.new_condition(i)
        if new is not None and new.field is not None:
            stated[i] = alphas[cands.new_conditions.index(new)]
    return np.array(cands.alpha, dtype=object).astype(str), stated


def _dataset(cands, target, method, res, inner, outer, s, seed, alphas=()) -> xr.Dataset:
    k = cands.n
    if target.is_variance:
        score = res["var_before"] - res["var_after"]
        se = res["var_after_se"]
        frac = score / res["var_before"]
    else:
        score, se, frac = res["eig"], res["eig_se"], np.full(k, np.nan)
    rank = np.empty(k, int)
    rank[np.lexsort((np.arange(k), -score))] = np.arange(1, k + 1)
    source, stated = _alpha_columns(cands, alphas)
    nan = np.full(k, np.nan)
    data = {
        "name": ("candidate", np.array(cands.names, dtype=object).astype(str)),
        "row": ("candidate", np.array(cands.rows).astype(str)),
        "description": ("candidate", np.array([cands.describe(i) for i in range(k)]).astype(str)),
        "rank": ("candidate", rank),
        "score": ("candidate", score),
        "score_se": ("candidate", se),
        "eig": ("candidate", res["eig"]),
        "eig_se": ("candidate", res["eig_se"]),
        "var_before": ("candidate", res.get("var_before", nan)),
        "var_after": ("candidate", res.get("var_after", nan)),
        "var_reduction_fraction": ("candidate", frac),
        "within_mc_error": ("candidate", within_mc_error(score, se)),
        "alpha": ("candidate", source),
        "alpha_per_km_stated": ("candidate", stated),
    }
    unit = "(log m)^2" if target.is_variance else "nats"
    what = (
        "expected reduction of Var[target]" if target.is_variance else "expected information gain"
    )
    return xr.Dataset(
        data,
        coords={"candidate": np.arange(k)},
        attrs={
            "target": target.text,
            "score": f"{what} [{unit}]",
            "method": method,
            "inner_draws": int(inner),
            "outer_draws": int(outer),
            "posterior_draws": int(s),
            "seed": int(seed),
            "candidates_path": cands.obs.path,
            "candidates_sha256": cands.obs.sha256,
            "alpha_sources": json.dumps(ALPHA_SOURCES),
            "new_conditions": json.dumps(
                [
                    {"label": c.label, "alpha": c.source, "field": c.field, "value": c.value}
                    for c in cands.new_conditions
                ]
            ),
        },
    )


COLUMNS = (
    "rank",
    "name",
    "row",
    "description",
    "score",
    "score_se",
    "var_reduction_fraction",
    "var_before",
    "var_after",
    "eig",
    "eig_se",
    "within_mc_error",
    "alpha",
    "alpha_per_km_stated",
)


#: The printed and plotted value of a score within Monte Carlo error of 0.
ZERO = "≈ 0"


def plan_table(ds: xr.Dataset):
    """One row per candidate, best first (a pandas DataFrame)."""
    import pandas as pd

    df = pd.DataFrame({c: ds[c].values for c in COLUMNS if c in ds})
    return df.sort_values("rank", kind="stable").reset_index(drop=True)


def format_plan(ds: xr.Dataset, top: int | None = None) -> str:
    """The ranked table as text (``top``: the best K only)."""
    a = ds.attrs
    df = plan_table(ds)
    if top is not None:
        df = df.head(top)
    var = np.isfinite(df["var_reduction_fraction"]).any()
    knobs = f"{a['method']}, {a['inner_draws']} inner"
    if a["method"] == "nmc":
        knobs += f" x {a['outer_draws']} outer"
    zero = within_mc_error(df["score"].values, df["score_se"].values)
    eig_zero = within_mc_error(df["eig"].values, df["eig_se"].values)
    lines = [
        f"target: {a['target']}; score: {a['score']} ({knobs} of {a['posterior_draws']} draws)",
        f"{'rank':>4}  {'candidate':<28} {'score':>11} {'± se':>10} "
        + (f"{'shrink':>8} " if var else "")
        + f"{'EIG nats':>9}  {'α from':<10}  description",
    ]
    for i, r in df.iterrows():
        score = f"{ZERO:>11}" if zero[i] else f"{r['score']:11.4g}"
        shrink = f"{ZERO:>8} " if zero[i] else f"{r['var_reduction_fraction']:8.2%} "
        eig = f"{ZERO:>9}" if eig_zero[i] else f"{r['eig']:9.4f}"
        lines.append(
            f"{int(r['rank']):4d}  {str(r['name'])[:28]:<28} {score} {r['score_se']:10.2g} "
            + (shrink if var else "")
            + f"{eig}  {str(r.get('alpha', '')):<10}  {r['description']}"
        )
    if var:
        lines.append("shrink: expected fraction of the target's posterior variance removed")
    if zero.any() or eig_zero.any():
        lines.append(
            f"{ZERO} (within MC error): the estimate is at most {ZERO_SE:g} s.e. above 0 (it "
            "cannot be negative; --out keeps the raw estimate and its s.e.)"
        )
    used = [w for w in ALPHA_SOURCES if w in set(df.get("alpha", ()))]
    if used and used != ["calibrated"]:
        lines.append("α from: " + "; ".join(f"{w}: {ALPHA_SOURCES[w]}" for w in used))
    return "\n".join(lines)


def write_plan(ds: xr.Dataset, path: str | Path) -> Path:
    """``.nc``: the Dataset; ``.csv``: the ranked table after one ``# lrfcal plan:``
    comment line (read it with ``pandas.read_csv(f, comment="#")``). Atomic."""
    from lrfcal._io import atomic_netcdf, atomic_text

    path = Path(path)
    if path.suffix.lower() == ".nc":
        return atomic_netcdf(path, ds)
    a = ds.attrs
    head = (
        f"# lrfcal plan: target {a['target']!r}; score {a['score']}; method {a['method']}; "
        f"inner_draws {a['inner_draws']}; outer_draws {a['outer_draws']}; candidates "
        f"{a['candidates_path']}; posterior {a.get('posterior_path', '')}; scene "
        f"{a.get('scene_name', '')} sha256 {a.get('scene_sha256', '')}\n"
    )
    return atomic_text(path, head + plan_table(ds).to_csv(index=False))


def plot_plan(ds: xr.Dataset, top: int | None = None):
    """Ranked horizontal bar chart of the score, with ±2 s.e. Monte Carlo error bars
    where nested MC gave one. A score within 2 s.e. of 0 is drawn as ``≈ 0`` with a
    one-sided bar to its upper 2 s.e. bound (the score cannot be negative; a negative
    estimate is Monte Carlo noise). Returns a matplotlib Figure."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from lrfcal.report.figures import target_label

    df = plan_table(ds)
    if top is not None:
        df = df.head(top)
    var = np.isfinite(df["var_reduction_fraction"]).any()
    vals = df["var_reduction_fraction"].values * 100 if var else df["score"].values
    se = df["score_se"].values
    if var:
        se = se / ds["var_before"].values[0] * 100
    zero = within_mc_error(df["score"].values, df["score_se"].values)
    has_se = bool(np.any(se > 0))
    fig = Figure(figsize=(7.5, 1.6 + 0.32 * len(df)), layout="constrained")
    ax = fig.add_subplot()
    y = np.arange(len(df))[::-1]
    shown = np.where(zero, 0.0, vals)  # a score that cannot be negative: no negative bar
    ax.barh(y, shown, color="C0")
    if has_se:
        lo = np.where(zero, 0.0, np.minimum(2 * se, shown))  # not below 0
        hi = np.where(zero, np.maximum(vals + 2 * se, 0.0), 2 * se)
        ax.errorbar(shown, y, xerr=[lo, hi], fmt="none", ecolor="k", capsize=2, lw=1)
    ax.set_yticks(y, [f"{int(r)}. {n}" for r, n in zip(df["rank"], df["name"], strict=True)])
    ax.axvline(0, color="k", lw=0.8)
    ends = np.maximum(vals + 2 * se, 0.0) if has_se else np.zeros_like(vals)
    for yi, xe in zip(y[zero], ends[zero], strict=True):  # right of the one-sided bar
        ax.annotate(ZERO, (xe, yi), xytext=(5, 0), va="center",
                    textcoords="offset points", fontsize=7)  # fmt: skip
    what = "expected variance reduction [%]" if var else "expected information gain [nats]"
    ax.set_xlabel(what)
    ax.set_xlim(left=min(0.0, ax.get_xlim()[0]))
    method = {"nmc": "nested Monte Carlo", "linear": "Bayes linear"}.get(
        ds.attrs["method"], ds.attrs["method"]
    )
    ax.set_title(
        f"Which trial to run next: {target_label(ds.attrs['target'])}\n({method})", fontsize=10
    )
    handles = []
    if has_se:
        handles.append(
            Line2D([], [], color="k", marker="|", ms=8, lw=1, label="± 2 s.e. (Monte Carlo)")
        )
    if zero.any():
        handles.append(
            Line2D([], [], ls="none",
                   label=f"{ZERO}: within {ZERO_SE:g} s.e. of 0, Monte Carlo noise (the\n"
                   "score cannot be negative; bar: up to +2 s.e.)")
        )  # fmt: skip
    if handles:
        ax.legend(handles=handles, fontsize=7, loc="lower right")
    return fig
