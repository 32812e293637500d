r"""Simulation-based calibration (SBC; Talts et al. 2018) of the calibration pipeline.

For each of N simulations: draw the parameters from the prior (numpyro ``Predictive`` on
:func:`lrfcal.inference.model.prior_model`), simulate point observations
``log R_obs = log R_max + sigma_obs·ε`` (``rows_per_condition`` rows for every
combination of the group labels the priors name: e.g. ``alpha_per_km`` per
``condition`` with a ``loc`` table gets one group of rows per label), fit them with NUTS
in the same unconstrained space, ridge coordinates, dense mass matrix and MAP start as
:func:`lrfcal.inference.samplers_nuts.run_nuts`, and record the rank of every true value
among L (thinned) posterior draws: ``rank = #{draws < truth}`` in {0, ..., L}. If the
sampler and the model are right, every rank is uniform on {0, ..., L}.

Uniformity (a chi-square test and a simultaneous ECDF band) is tested in
:mod:`lrfcal.sbc_stats`; the outputs are written by :mod:`lrfcal.sbc_io`.

Cost: every fit goes through the one NUTS driver,
:func:`lrfcal.inference.samplers_nuts.run_nuts`, whose programs take the data as an argument:
the MAP search, warmup and sampling compile once per (scene, priors, data shape,
settings), and each further simulation only runs them.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import sys
import time
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from lrfcal.data import KIND_POINT, Observations
from lrfcal.inference import observation
from lrfcal.inference.model import (
    Problem,
    build_problem,
    log_identified,
    prior_model,
)
from lrfcal.inference.priors import Prior
from lrfcal.inference.samplers_nuts import run_nuts
from lrfcal.parameters import PHYSICAL_PARAMETERS, RIDGE_PARAMETERS
from lrfcal.rmax import Status
from lrfcal.sbc_io import (
    format_table,
    plot_ecdf_differences,
    run_sbc_cli,
    sbc_summary,
    write_sbc_outputs,
)
from lrfcal.sbc_stats import (
    BAND_LEVEL,
    BAND_SIMULATIONS,
    ECDF_POINTS,
    chi2_uniformity,
    default_bins,
    ecdf_difference,
    rank_statistic,
    simultaneous_band,
    uniformity_report,
)
from lrfcal.scene import Scene

__all__ = [
    "SBCResult",
    "group_labels",
    "template_observations",
    "run_sbc",
    "run_sbc_cli",
    "rank_statistic",
    "chi2_uniformity",
    "ecdf_difference",
    "simultaneous_band",
    "uniformity_report",
    "plot_ecdf_differences",
    "write_sbc_outputs",
    "format_table",
    "default_bins",
    "BAND_LEVEL",
    "BAND_SIMULATIONS",
    "ECDF_POINTS",
]


# ------------------------------------------------------------------------- set-up
def group_labels(priors: Mapping[str, Prior], groups) -> dict[str, tuple[str, ...]]:
    """Group column -> labels: from the call, else a prior's per-group table, else g1, g2."""
    out: dict[str, tuple[str, ...]] = {}
    given = dict(groups or {})
    for pr in priors.values():
        if pr.per is None or pr.per in out:
            continue
        if pr.per in given:
            out[pr.per] = tuple(str(x) for x in given[pr.per])
            continue
        tables = [v for _, v in pr.args if isinstance(v, tuple)]
        out[pr.per] = tuple(lab for lab, _ in tables[0]) if tables else ("g1", "g2")
    return out


def template_observations(labels: dict[str, tuple[str, ...]], n: int) -> Observations:
    """Point rows, ``n`` per combination of labels; template ranges of 1 km (each
    simulation replaces them with its own draws)."""
    cols = list(labels)
    cells = list(itertools.product(*(range(len(labels[c])) for c in cols)))  # [()] if none
    codes = np.array([cell for cell in cells for _ in range(n)], np.int32)
    m = len(cells) * n
    codes = codes.reshape(m, len(cols))
    nan = np.full(m, np.nan)
    return Observations(
        kind=np.full(m, KIND_POINT, np.int32),
        max_range_m=np.full(m, 1000.0),
        range_lo_m=nan,
        range_hi_m=nan,
        range_m=nan,
        shots=nan,
        detections=nan,
        groups={c: (codes[:, i].copy(), labels[c]) for i, c in enumerate(cols)},
        overrides={},
        override_columns={},
        path="<sbc>",
    )


def _rank_targets(problem: Problem) -> list[tuple[str, str, int | None]]:
    """(label, site, index) for every ranked quantity."""
    out: list[tuple[str, str, int | None]] = []
    if all(problem.group(k) is None for k in RIDGE_PARAMETERS):
        out.append(("log_identified", "log_identified", None))  # per row otherwise
    for name in PHYSICAL_PARAMETERS:
        if name not in problem.priors:
            continue
        g = problem.group(name)
        if g is None:
            out.append((name, name, None))
        else:
            out += [(f"{name}[{lab}]", name, i) for i, lab in enumerate(g[1])]
    if problem.needs_sigma:
        out.append(("sigma_obs", "sigma_obs", None))
    return out


@dataclasses.dataclass
class SBCResult:
    """Ranks and diagnostics of one SBC run.

    Attributes:
        ranks: label -> int array (n_ok,) of ranks in {0, ..., draws}.
        truths: label -> float array (n_ok,) of the prior draws.
        draws: L, the posterior draws each rank is taken among.
        sims: the simulation indices that were fitted (skipped ones are left out).
        divergences, accept_prob, map_ok: per fitted simulation.
        summary: the JSON summary (settings, timings, per-parameter report).
        band: the simultaneous band (see :func:`simultaneous_band`).
    """

    ranks: dict[str, np.ndarray]
    truths: dict[str, np.ndarray]
    draws: int
    sims: np.ndarray
    divergences: np.ndarray
    accept_prob: np.ndarray
    map_ok: np.ndarray
    summary: dict
    band: dict


def _fit(problem: Problem, key_seed: int, *, chains, warmup, per_chain, thin, target_accept):
    """One SBC fit through the one NUTS driver (:func:`lrfcal.inference.samplers_nuts.run_nuts`):
    (flat draws of every site, divergences, mean acceptance, MAP start converged)."""
    res = run_nuts(
        problem,
        chains=chains,
        warmup=warmup,
        draws=per_chain * thin,
        seed=key_seed,
        progress=False,
        target_accept=target_accept,
    )
    keep = slice(thin - 1, None, thin)
    post = {
        k: v[:, keep].reshape((chains * per_chain,) + v.shape[2:]) for k, v in res.draws.items()
    }
    m = res.extra["map"]
    return (
        post,
        int(res.stats["diverging"][:, keep].sum()),
        float(res.stats["acceptance_rate"][:, keep].mean()),
        bool(m["converged"]),
    )


def run_sbc(
    scene: Scene,
    priors: dict[str, Prior] | None,
    n_sims: int,
    *,
    seed: int = 0,
    draws: int = 100,
    chains: int = 2,
    warmup: int = 200,
    thin: int = 2,
    rows_per_condition: int = 8,
    groups: Mapping[str, list[str]] | None = None,
    target_accept: float = 0.9,
    bins: int | None = None,
    progress: bool = False,
) -> SBCResult:
    """Run SBC: ``n_sims`` prior draws, simulated data, NUTS fits, ranks, uniformity.

    Args:
        priors: as for :func:`lrfcal.calibrate` (None: the documented defaults).
        draws: L, the retained posterior draws per fit (split over ``chains``, each
            chain kept every ``thin``-th step after ``warmup``); ranks lie in 0..L.
        rows_per_condition: point rows per combination of group labels.
        groups: group column -> labels, for priors with ``per`` but no per-group table
            (default: the table's labels, else two groups g1, g2).
    """
    if n_sims < 1:
        raise ValueError(f"n_sims must be >= 1, got {n_sims}")
    if draws < chains or chains < 1 or thin < 1 or warmup < 0 or rows_per_condition < 1:
        raise ValueError("need draws >= chains >= 1, thin >= 1, warmup >= 0, rows >= 1")
    t_start = time.perf_counter()
    per_chain = -(-draws // chains)
    n_draws = per_chain * chains
    labels = group_labels(priors or {}, groups)
    obs0 = template_observations(labels, rows_per_condition)
    problem = build_problem(scene, obs0, priors)
    if not problem.needs_sigma:  # pragma: no cover - point rows always need sigma_obs
        raise ValueError("SBC simulates point rows, which need sigma_obs")
    targets = _rank_targets(problem)
    sim = _simulate(problem, obs0, targets, n_sims, seed)
    t_setup = time.perf_counter() - t_start
    fits = _fit_all(
        problem,
        targets,
        sim,
        progress=progress,
        chains=chains,
        warmup=warmup,
        per_chain=per_chain,
        thin=thin,
        target_accept=target_accept,
    )
    times = {"wall_seconds": time.perf_counter() - t_start, "setup_seconds": t_setup}
    settings = {
        "n_sims": n_sims,
        "seed": seed,
        "draws": n_draws,
        "chains": chains,
        "warmup": warmup,
        "thin": thin,
        "rows_per_condition": rows_per_condition,
        "target_accept": target_accept,
    }
    return _result(problem, labels, settings, times, sim, fits, bins)


def _result(problem, labels, settings, times, sim, fits, bins) -> SBCResult:
    """Ranks as arrays, the band, the uniformity report and the summary of a run."""
    if not fits["sims"]:
        raise ValueError(
            f"{problem.scene.config.source_path}: no prior draw gave a valid R_max for every row"
        )
    n_draws, seed = settings["draws"], settings["seed"]
    ranks_a = {k: np.asarray(v, np.int64) for k, v in fits["ranks"].items()}
    truths_a = {k: np.asarray(v) for k, v in fits["truths"].items()}
    band = simultaneous_band(len(fits["sims"]), n_draws, seed=seed)
    report = {lab: uniformity_report(ranks_a[lab], n_draws, band, bins) for lab in ranks_a}
    summary = sbc_summary(problem, labels, settings, times, sim, fits, band, report)
    return SBCResult(
        ranks_a,
        truths_a,
        n_draws,
        np.asarray(fits["sims"]),
        np.asarray(fits["divs"]),
        np.asarray(fits["accs"]),
        np.asarray(fits["map_ok"]),
        summary,
        band,
    )


def _simulate(problem: Problem, obs0: Observations, targets, n_sims: int, seed: int) -> dict:
    """Prior draws of the ranked sites, the simulated ranges and which draws are valid.

    Returns {"prior": site -> (n_sims, ...), "y": (n_sims, rows) simulated R_obs [m],
    "valid": (n_sims,) bool, "fit_seeds": (n_sims,) int}.
    """
    sites = sorted({site for _, site, _ in targets})
    # Prior draws (the components directly, not the ridge coordinates).
    from numpyro.infer import Predictive

    key = jax.random.PRNGKey(seed)
    k_prior, k_fit = jax.random.split(key)
    spec, data = problem.spec, problem.data
    prior = Predictive(functools.partial(prior_model, spec), num_samples=n_sims)(k_prior)
    prior["log_identified"] = jax.vmap(lambda d: log_identified(spec, data, d))(prior)
    prior = {k: np.asarray(v) for k, v in prior.items() if k in sites}

    # Simulated observations: R_max at the true values, log-normal scatter.
    pt = obs0.rows(KIND_POINT)
    free = list(problem.free)

    @jax.jit
    @jax.vmap
    def true_range(vals):
        s = observation.row_scene(spec, data["scene"], data["point"], vals)
        u, status = observation.log_reported_max_range(s, newton_steps=spec.newton_steps)
        # A scene with no per-row field solves once: broadcast to the rows.
        return jnp.broadcast_to(u, pt.shape), jnp.broadcast_to(status, pt.shape)

    u_true, status = true_range({k: jnp.asarray(prior[k]) for k in free})
    u_true, status = np.asarray(u_true), np.asarray(status)
    rng = np.random.default_rng(seed)
    eps = rng.standard_normal(u_true.shape)
    y_all = np.exp(u_true + prior["sigma_obs"][:, None] * eps)
    valid = (
        np.all(status == Status.SUCCESS, axis=1)
        & np.all(np.isfinite(y_all), axis=1)
        & (prior["sigma_obs"] > 0)
    )
    fit_seeds = np.asarray(jax.random.randint(k_fit, (n_sims,), 0, 2**31 - 1))
    return {"prior": prior, "y": y_all, "valid": valid, "fit_seeds": fit_seeds}


def _fit_all(problem: Problem, targets, sim: dict, *, progress: bool, **fit_kw) -> dict:
    """Fit every valid simulation (:func:`_fit`) and rank its truths; per-fit lists."""
    prior, data = sim["prior"], problem.data
    n_sims = len(sim["valid"])
    out = {
        "ranks": {lab: [] for lab, _, _ in targets},
        "truths": {lab: [] for lab, _, _ in targets},
        **{k: [] for k in ("sims", "divs", "accs", "map_ok", "fit_secs")},
        "nonfinite": 0,
    }
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_sims, desc="SBC", file=sys.stderr)
    for i in range(n_sims):
        if not sim["valid"][i]:
            if bar is not None:
                bar.update()
            continue
        t0 = time.perf_counter()
        log_y = jnp.log(jnp.asarray(sim["y"][i]))
        sim_data = dict(data, point=dict(data["point"], log_y=log_y))
        post, ndiv, acc, ok = _fit(
            dataclasses.replace(problem, data=sim_data), int(sim["fit_seeds"][i]), **fit_kw
        )
        out["fit_secs"].append(time.perf_counter() - t0)
        if not all(np.all(np.isfinite(v)) for v in post.values()):
            out["nonfinite"] += 1
        for lab, site, idx in targets:
            d = post[site] if idx is None else post[site][:, idx]
            t = prior[site][i] if idx is None else prior[site][i, idx]
            out["ranks"][lab].append(int(rank_statistic(d, t)))
            out["truths"][lab].append(float(t))
        out["sims"].append(i)
        out["divs"].append(int(ndiv))
        out["accs"].append(float(acc))
        out["map_ok"].append(bool(ok))
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    return out
