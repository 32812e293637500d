"""Per-row quantities of a calibration (used by :mod:`lrfcal.inference.posterior`):
predictions and log-likelihoods per draw and row, replicated observations, the prior
draws, and which draws the per-row groups keep.

Every program takes the data as an argument and compiles once per spec (and chunk size
or draw count); :data:`pointwise_trace_counts` counts the traces (tests read it).
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from lrfcal.inference.model import (
    Problem,
    Spec,
    log_identified,
    predict_rows,
    prior_model,
    row_log_likelihood,
)
from lrfcal.inference.observations import KIND_TRIAL

__all__ = [
    "POINTWISE_BUDGET",
    "POINTWISE_CHUNK_VALUES",
    "pointwise_trace_counts",
    "pointwise",
    "replicate",
    "pointwise_draw_index",
    "prior_program",
]

#: Per-draw per-row groups (posterior and prior predictive, log likelihood) hold at most
#: this many values per variable: 4e6 float64 values are 32 MB. With more rows × draws,
#: those groups keep an evenly spaced subset of the draws (``pointwise_draws``).
POINTWISE_BUDGET = 4_000_000
#: Rows × draws evaluated per compiled pointwise call (bounds the memory of the solver's
#: intermediates; one compilation per spec and chunk size).
POINTWISE_CHUNK_VALUES = 2_000_000
pointwise_trace_counts: dict[str, int] = {}


@functools.lru_cache(maxsize=32)
def _pointwise_program(spec: Spec, chunk: int):
    """(draws {site: (chunk, ...)}, data) -> (predictions, log-likelihoods) per row kind."""

    def one(draw, data):
        pred = predict_rows(spec, data, draw)
        return pred, row_log_likelihood(spec, data, draw, pred)

    def run(draws, data):
        pointwise_trace_counts["pointwise"] = pointwise_trace_counts.get("pointwise", 0) + 1
        return jax.vmap(one, (0, None))(draws, data)

    return jax.jit(run)


def _chunk_size(spec: Spec) -> int:
    n = max(sum(spec.counts), 1)
    return int(max(1, min(1024, POINTWISE_CHUNK_VALUES // n)))


def pointwise(problem: Problem, flat_draws: dict) -> tuple[dict, dict]:
    """Per-row predictions and log-likelihoods for draws {name: (S, ...)}, in chunks of a
    fixed size (the last one padded), so any S runs the same compiled program; the rows
    of the observations only (a problem padded to bucket sizes drops its padded rows)."""
    spec, data = problem.spec, problem.data
    keep = [*spec.free, "sigma_obs"] if spec.needs_sigma else list(spec.free)
    draws = {k: np.asarray(flat_draws[k]) for k in keep}
    n = next(iter(draws.values())).shape[0] if draws else 1
    chunk = _chunk_size(spec)
    fn = _pointwise_program(spec, chunk)
    preds, lls = [], []
    for a in range(0, n, chunk):
        part = {k: v[a : a + chunk] for k, v in draws.items()}
        m = next(iter(part.values())).shape[0] if part else 1
        padded = {k: np.concatenate([v, np.repeat(v[-1:], chunk - m, 0)]) for k, v in part.items()}
        p, ll = fn(padded, data)
        preds.append(jax.tree.map(lambda x, m=m: np.asarray(x)[:m], p))
        lls.append(jax.tree.map(lambda x, m=m: np.asarray(x)[:m], ll))
    real = problem.obs.counts()  # a padded problem's rows past these are padding

    def cat(parts: list) -> dict:
        return {k: np.concatenate([q[k] for q in parts])[:, : real[k]] for k in parts[0]}

    return cat(preds), cat(lls)


def replicate(problem: Problem, pred: dict, sigma, seed: int) -> dict[str, np.ndarray]:
    """Replicated observations from per-row predictions: max_range_m (point rows),
    censored_range_m (censored rows), detections (trial rows)."""
    rng = np.random.default_rng(seed)
    out = {}
    sig = np.asarray(sigma)[:, None] if sigma is not None else 0.0
    # an unbounded draw (a Laplace sd that is infinite) replicates as inf, not a warning
    with np.errstate(over="ignore", invalid="ignore"):
        return _replicate(problem, pred, sig, rng, out)


def _replicate(problem: Problem, pred: dict, sig, rng, out: dict) -> dict:
    if "point" in pred:
        u = pred["point"]
        out["max_range_m"] = np.exp(u + sig * rng.standard_normal(u.shape))
        out["model_max_range_m"] = np.exp(u)
    if "censored" in pred:
        u = pred["censored"]
        out["censored_range_m"] = np.exp(u + sig * rng.standard_normal(u.shape))
    if "trial" in pred:
        p = pred["trial"]
        shots = problem.obs.shots[problem.obs.rows(KIND_TRIAL)].astype(int)
        out["detections"] = rng.binomial(shots, p)
        out["p_detect"] = p
    return out


def pointwise_draw_index(draws: int, rows: int, chains: int, pointwise_draws) -> np.ndarray:
    """Draw indices (per chain) kept in the per-row groups: all of them when
    chains·draws·rows ≤ :data:`POINTWISE_BUDGET`, else an evenly spaced subset;
    ``pointwise_draws`` (per chain) overrides the rule."""
    if pointwise_draws is None:
        k = max(1, POINTWISE_BUDGET // max(rows * chains, 1))
    else:
        k = int(pointwise_draws)
    k = min(k, draws)
    if k >= draws:
        return np.arange(draws)
    return np.unique(np.round(np.linspace(0, draws - 1, k)).astype(int))


@functools.lru_cache(maxsize=32)
def prior_program(spec: Spec, n: int):
    """(key, data) -> ``n`` prior draws {site: (n, ...)} with ``log_identified`` (jitted)."""
    from numpyro.infer import Predictive

    def run(key, data):
        pointwise_trace_counts["prior"] = pointwise_trace_counts.get("prior", 0) + 1
        draws = Predictive(functools.partial(prior_model, spec), num_samples=n)(key)
        draws["log_identified"] = jax.vmap(lambda d: log_identified(spec, data, d))(draws)
        return draws

    return jax.jit(run)
