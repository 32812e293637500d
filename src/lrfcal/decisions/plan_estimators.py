"""The two estimators of :mod:`lrfcal.decisions.plan` (its docstring says what they
estimate): Bayes-linear moments of the draws, and nested Monte Carlo."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import binom

from lrfcal.data import KIND_TRIAL
from lrfcal.inference.model import PD_CLIP

__all__ = ["linear_scores", "nmc_scores"]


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
