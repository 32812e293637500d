"""SBC outputs (used by :mod:`lrfcal.sbc`): the summary, the printed table, the
ECDF-difference plot, the files ``sbc_ranks.csv``, ``sbc_summary.json`` and
``sbc_ecdf.png``, and the ``lrfcal sbc`` command that writes them."""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import numpy as np

from lrfcal.sbc_stats import ecdf_difference

if TYPE_CHECKING:
    from lrfcal.sbc import SBCResult

__all__ = [
    "plot_ecdf_differences",
    "format_table",
    "write_sbc_outputs",
    "sbc_summary",
    "run_sbc_cli",
]


def plot_ecdf_differences(result: SBCResult, params: list[str] | None = None):
    """ECDF-difference curves with the simultaneous band; a matplotlib Figure."""
    from lrfcal.plots import plt  # lrfcal.plots picks Agg unless a backend is set

    if params is None:
        params = [
            p
            for p in result.ranks
            if p == "log_identified" or p.startswith("alpha_per_km") or p == "sigma_obs"
        ] or list(result.ranks)
    ncol = min(3, len(params))
    nrow = -(-len(params) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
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
        color = "C0" if rep["inside_band"] else "C3"
        ax.step(z, diff, where="post", color=color, lw=1.4)
        ax.axhline(0.0, color="0.4", lw=0.6)
        ax.set_title(f"{p}  (χ² p = {rep['chi2_p']:.3g})", fontsize=9)
        ax.set_xlabel("fractional rank")
        ax.set_ylabel("ECDF − uniform")
        ax.set_xlim(0, 1)
    for ax in axes.ravel()[len(params) :]:
        ax.set_visible(False)
    axes.ravel()[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"SBC {result.summary['scene']}: {n} simulations, L = {result.draws} draws",
        fontsize=10,
    )
    fig.tight_layout()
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
    from lrfcal.plots import save_figure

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
        band: from :func:`lrfcal.sbc_stats.simultaneous_band`.
        report: label -> :func:`lrfcal.sbc_stats.uniformity_report`.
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
    from lrfcal.sbc import run_sbc  # lrfcal.sbc re-exports this module
    from lrfcal.scene import load_scene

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
