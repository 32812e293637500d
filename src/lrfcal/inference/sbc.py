"""Simulation-based calibration (SBC; Talts et al. 2018) of the calibration pipeline.

For each of N simulations: draw the parameters from the prior (numpyro ``Predictive`` on
:func:`lrfcal.inference.model.prior_model`), simulate point observations
``log R_obs = log R_max + sigma_obs·ε`` (``rows_per_condition`` rows for every
combination of the group labels the priors name: e.g. ``alpha_per_km`` per
``condition`` with a ``loc`` table gets one group of rows per label), fit them with NUTS
in the same unconstrained space, ridge coordinates, mass-matrix rule and MAP start as
:func:`lrfcal.inference.samplers.nuts.run_nuts`, and record the rank of every true value
among L (thinned) posterior draws: ``rank = #{draws < truth}`` in {0, ..., L}. If the
sampler and the model are right, every rank is uniform on {0, ..., L}.

Uniformity (a chi-square test and a simultaneous ECDF band) is tested in
:mod:`lrfcal.inference.uniformity`.

Cost: every fit goes through the one NUTS driver,
:func:`lrfcal.inference.samplers.nuts.run_nuts`, whose programs take the data as an argument:
the MAP search, warmup and sampling compile once per (scene, priors, data shape,
settings), and each further simulation only runs them.

Outputs: the summary, the printed table, the
ECDF-difference plot, the files ``sbc_ranks.csv``, ``sbc_summary.json`` and
``sbc_ecdf.png``, and the ``lrfcal sbc`` command that writes them.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import itertools
import json
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from lrfcal.inference import observation_model as observation
from lrfcal.inference.model import (
    Problem,
    build_problem,
    log_identified,
    prior_model,
)
from lrfcal.inference.observations import KIND_POINT, Observations
from lrfcal.inference.priors import Prior
from lrfcal.inference.samplers.nuts import run_nuts
from lrfcal.inference.uniformity import (
    ecdf_difference,
    rank_statistic,
    simultaneous_band,
    uniformity_report,
)
from lrfcal.physics.rmax import Status
from lrfcal.scene.parameters import PHYSICAL_PARAMETERS, RIDGE_PARAMETERS
from lrfcal.scene.scene import Scene

__all__ = [
    "SBCResult",
    "group_labels",
    "template_observations",
    "run_sbc",
    "run_sbc_cli",
    "plot_ecdf_differences",
    "write_sbc_outputs",
    "format_table",
    "sbc_summary",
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
    """One SBC fit through the one NUTS driver (:func:`lrfcal.inference.samplers.nuts.run_nuts`):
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


def plot_ecdf_differences(result: SBCResult, params: list[str] | None = None):
    """ECDF-difference curves with the simultaneous band, one panel per ranked
    quantity (default: every one); a matplotlib Figure."""
    from matplotlib import pyplot as plt  # lrfcal.report.figures picks Agg unless a backend is set

    from lrfcal.report.figures import label

    params = list(result.ranks) if params is None else list(params)
    ncol = min(4, len(params))
    nrow = -(-len(params) // ncol)
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(3.6 * ncol, 2.9 * nrow + 0.6), squeeze=False,
        sharex=True, sharey=True, layout="constrained",
    )  # fmt: skip
    band = result.band
    n = len(result.sims)
    for ax, p in zip(axes.ravel(), params):
        z, diff = ecdf_difference(result.ranks[p], result.draws)
        ax.fill_between(
            band["z"],
            band["lower"],
            band["upper"],
            step="post",
            color="0.85",
            label=f"{band['level']:.0%} simultaneous band",
        )
        rep = result.summary["parameters"][p]
        inside = rep["inside_band"]
        ax.step(
            z, diff, where="post", color="C0" if inside else "C3", lw=1.4,
            label="ECDF − uniform" + ("" if inside else " (leaves the band)"),
        )  # fmt: skip
        ax.axhline(0.0, color="0.4", lw=0.6)
        ax.set_title(f"{label(p, units=False)}  (χ² p = {rep['chi2_p']:.3g})", fontsize=9)
        ax.set_xlim(0, 1)
    for ax in axes[-1]:
        ax.set_xlabel("fractional rank")
    for ax in axes[:, 0]:
        ax.set_ylabel("ECDF − uniform")
    for ax in axes.ravel()[len(params) :]:
        ax.set_visible(False)
    axes.ravel()[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"SBC {result.summary['scene']}: {n} simulations, L = {result.draws} draws "
        "(red: a curve that leaves the band)",
        fontsize=10,
    )
    return fig


def format_table(result: SBCResult) -> str:
    """The printed summary: parameter, chi² p-value, max ECDF deviation, inside band."""
    s = result.summary
    w = max(9, *(len(p) for p in s["parameters"]))
    lines = [
        f"SBC {s['scene']}: {s['n_fitted']} of {s['n_sims']} simulations fitted, "
        f"L = {s['draws']} draws ({s['chains']} chains x {s['warmup']} warmup, thin "
        f"{s['thin']}), {s['rows']} rows each",
        f"{'parameter':<{w}}  {'chi2 p':>8}  {'max|dECDF|':>10}  "
        f"inside {s['band']['level']:.0%} band",
    ]
    for p, r in s["parameters"].items():
        lines.append(
            f"{p:<{w}}  {r['chi2_p']:>8.3g}  {r['max_ecdf_dev']:>10.3f}  "
            f"{'yes' if r['inside_band'] else 'NO'}"
        )
    lines.append(
        f"divergences: {s['divergences_total']} in {s['sims_with_divergences']} fits; "
        f"MAP start failed in {s['map_start_failed']}; "
        f"skipped (no valid R_max at the truth): {s['n_skipped_invalid_truth']}"
    )
    lines.append(
        f"wall time {s['wall_seconds']:.1f} s (set-up {s['setup_seconds']:.1f} s, first fit "
        f"incl. compile {s['first_fit_seconds_incl_compile']:.1f} s, then "
        f"{s['seconds_per_sim_after_first']:.2f} s/sim)"
    )
    return "\n".join(lines)


def write_sbc_outputs(result: SBCResult, out: str | Path) -> dict[str, Path]:
    """Write ``sbc_ranks.csv``, ``sbc_summary.json`` and ``sbc_ecdf.png`` into ``out``
    (each atomically). Returns their paths."""
    from lrfcal._io import atomic_text
    from lrfcal.report.figures import save_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labels = list(result.ranks)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        ["sim", *(f"rank_{p}" for p in labels), *(f"true_{p}" for p in labels)]
        + ["divergences", "accept_prob", "map_start_ok"]
    )
    for k, sim in enumerate(result.sims):
        w.writerow(
            [int(sim)]
            + [int(result.ranks[p][k]) for p in labels]
            + [repr(float(result.truths[p][k])) for p in labels]
            + [int(result.divergences[k]), f"{result.accept_prob[k]:.4f}", int(result.map_ok[k])]
        )
    paths = {
        "ranks": out / "sbc_ranks.csv",
        "summary": out / "sbc_summary.json",
        "plot": out / "sbc_ecdf.png",
    }
    atomic_text(paths["ranks"], buf.getvalue())
    atomic_text(paths["summary"], json.dumps(_jsonable(result.summary), indent=2) + "\n")
    save_figure(plot_ecdf_differences(result), paths["plot"])
    return paths


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def sbc_summary(problem, labels, settings, times, sim, fits, band, report) -> dict:
    """The JSON summary of one SBC run (settings, counts, timings, per-parameter report).

    Args:
        problem: the :class:`lrfcal.inference.model.Problem` of the template rows.
        labels: group column -> labels.
        settings: n_sims, seed, draws (L), chains, warmup, thin, rows_per_condition,
            target_accept.
        times: wall_seconds, setup_seconds [s].
        sim: the simulations ("valid" per simulation).
        fits: per-fit lists: fit_secs [s], divs, accs, map_ok, sims, and nonfinite.
        band: from :func:`lrfcal.inference.uniformity.simultaneous_band`.
        report: label -> :func:`lrfcal.inference.uniformity.uniformity_report`.
    """
    scene = problem.scene
    fit_secs, divs, n_ok = fits["fit_secs"], fits["divs"], len(fits["sims"])
    t_first = fit_secs[0] if fit_secs else None
    later = float(np.mean(fit_secs[1:])) if n_ok > 1 else t_first
    return {
        "scene": scene.config.name,
        "scene_path": scene.config.source_path,
        "priors_toml": "\n".join(p.to_toml() for p in problem.priors.values()),
        "group_labels": {c: list(v) for c, v in labels.items()},
        "n_sims": settings["n_sims"],
        "n_fitted": n_ok,
        "n_skipped_invalid_truth": int(settings["n_sims"] - np.sum(sim["valid"])),
        "n_nonfinite_posteriors": fits["nonfinite"],
        "seed": settings["seed"],
        "draws": settings["draws"],
        "chains": settings["chains"],
        "warmup": settings["warmup"],
        "thin": settings["thin"],
        "rows_per_condition": settings["rows_per_condition"],
        "rows": int(problem.obs.n),
        "target_accept": settings["target_accept"],
        "divergences_total": int(np.sum(divs)),
        "sims_with_divergences": int(np.sum(np.asarray(divs) > 0)),
        "map_start_failed": int(np.sum(~np.asarray(fits["map_ok"]))),
        "mean_accept_prob": float(np.mean(fits["accs"])),
        "wall_seconds": times["wall_seconds"],
        "setup_seconds": times["setup_seconds"],
        "first_fit_seconds_incl_compile": t_first,
        "seconds_per_sim_after_first": later,
        "fit_seconds": [round(x, 3) for x in fit_secs],
        "band": {
            "method": "simultaneous ECDF band by simulation (Säilynoja et al. 2022)",
            "level": band["level"],
            "pointwise_gamma": band["gamma"],
            "simulations": band["simulations"],
        },
        "parameters": report,
    }


def run_sbc_cli(
    scene_path: str,
    n_sims: int,
    priors_path: str | None,
    seed: int,
    out: Path,
    draws: int,
    progress: bool,
) -> int:
    """``lrfcal sbc``: run SBC, write ranks/summary/plot into ``out``, print the table.

    Returns 0 when the run completed (the verdict is in the table and the summary: a
    parameter outside its band is a finding, not an error), 2 for bad arguments.
    SceneError/PriorError/CalibrationError propagate to the CLI's handler.
    """
    jax.config.update("jax_enable_x64", True)  # as every lrfcal command (a no-op if set)
    from lrfcal.inference.priors import load_priors, scene_priors
    from lrfcal.scene.parse import load_scene

    if n_sims < 1:
        print(f"error: --n-sims: must be >= 1, got {n_sims}", file=sys.stderr)
        return 2
    if draws < 2:
        print(f"error: --draws: must be >= 2 (one per chain), got {draws}", file=sys.stderr)
        return 2
    scene = load_scene(scene_path)
    priors = load_priors(priors_path) if priors_path else scene_priors(scene)
    result = run_sbc(scene, priors, n_sims, seed=seed, draws=draws, progress=progress)
    paths = write_sbc_outputs(result, out)
    print(format_table(result))
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
