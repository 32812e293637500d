"""``calibrate``: scene + observations + priors -> an arviz DataTree, and its netCDF file.

The DataTree holds the groups posterior, sample_stats, prior, prior_predictive,
posterior_predictive, observed_data, log_likelihood and constant_data, and in its
attributes the scene text, the data hash, the priors, the lrfcal version, the seed, the
sampler settings, the gate and the identifiability report. The same seed gives the same
numbers. :func:`write_posterior` writes it atomically (temporary file, then rename).

Modules: this one checks the options and drives the sampler; the tree is built and
written in :mod:`lrfcal.inference.posterior`, the per-row groups computed in
:mod:`lrfcal.inference.pointwise`.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import xarray as xr

from lrfcal.counts import DEFAULT_NEWTON_STEPS
from lrfcal.errors import OptionError, SamplerError
from lrfcal.inference.model import LIKELIHOODS, build_problem
from lrfcal.inference.observations import Observations, load_observations
from lrfcal.inference.posterior import assemble
from lrfcal.inference.priors import Prior, as_priors
from lrfcal.inference.samplers.core import SamplerResult, run_map
from lrfcal.inference.samplers.emcee import run_emcee
from lrfcal.inference.samplers.nuts import run_nuts
from lrfcal.scene.scene import Scene

if TYPE_CHECKING:
    import numpyro.distributions as dist
    import pandas as pd

__all__ = [
    "calibrate",
    "check_options",
    "run_sampler",
    "warn_if_map_start_failed",
    "MAX_DRAWS",
    "MAX_CHAINS",
    "MAX_WARMUP",
]

SAMPLERS = ("nuts", "emcee", "map")
#: Most stored draws: chains (or emcee walkers) × draws, and each of prior_draws and
#: laplace_draws. The posterior holds that many float64 values per scalar site (32 MB at
#: 4e6; the reference problems have about 15 site and sample-stat variables, ~0.5 GB);
#: 1000 times the default 4 × 1000.
MAX_DRAWS = 4_000_000
#: Most NUTS chains: the CLI makes one XLA host device per chain, and every chain keeps
#: its own state, trace and compile-time copy of the program; 64 is 16 times the default.
MAX_CHAINS = 64
#: Most warmup (or emcee burn-in) steps per chain: each costs up to 2^max_tree_depth
#: gradients and is not stored, so this bounds time only (1000 times the default 500).
MAX_WARMUP = 500_000
_SAMPLER_OPTIONS = {
    "nuts": {"dense_mass", "target_accept", "max_tree_depth", "init_at_map", "chain_method"},
    "emcee": {"walkers"},
    "map": set(),
}


def check_options(sampler, likelihood, chains, draws, warmup, prior_draws, laplace_draws, kw):
    """The options of :func:`calibrate` (and :func:`lrfcal.calibrate_many`); OptionError."""
    if sampler not in SAMPLERS:
        raise OptionError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    if likelihood not in LIKELIHOODS:
        raise OptionError(f"likelihood must be one of {', '.join(LIKELIHOODS)}, got {likelihood!r}")
    if chains is not None and sampler != "nuts":
        raise OptionError(
            f"chains: the {sampler} sampler has no chains"
            + (" (emcee runs walkers: walkers=N)" if sampler == "emcee" else "")
        )
    if chains is not None and (
        isinstance(chains, bool) or not isinstance(chains, int) or chains < 1
    ):
        raise OptionError(f"chains must be an integer >= 1, got {chains!r}")
    if chains is not None and chains > MAX_CHAINS:
        raise OptionError(f"chains: at most {MAX_CHAINS}, got {chains}")
    unknown = set(kw) - _SAMPLER_OPTIONS[sampler]
    if unknown:
        allowed = ", ".join(sorted(_SAMPLER_OPTIONS[sampler])) or "none"
        raise OptionError(
            f"{sorted(unknown)[0]}: not an option of the {sampler} sampler (options: {allowed})"
        )
    for name, v, lo in (
        ("draws", draws, 1),
        ("warmup", warmup, 0),
        ("prior_draws", prior_draws, 1),
        ("laplace_draws", laplace_draws, 0),
    ):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise OptionError(f"{name} must be an integer >= {lo}, got {v!r}")
        hi = MAX_WARMUP if name == "warmup" else MAX_DRAWS
        if v > hi:
            raise OptionError(f"{name}: at most {hi}, got {v}")
    walkers = kw.get("walkers")
    per_step = chains if chains is not None else (4 if sampler == "nuts" else 1)
    if isinstance(walkers, int) and not isinstance(walkers, bool) and walkers > 0:
        per_step = walkers
    if draws * per_step > MAX_DRAWS:
        what = "walkers" if sampler == "emcee" else "chains"
        raise OptionError(
            f"draws: {draws} draws × {per_step} {what} = {draws * per_step} stored draws, "
            f"above the bound of {MAX_DRAWS}"
        )


def calibrate(
    scene: Scene,
    observations: Observations | str | Path | pd.DataFrame | xr.Dataset,
    priors: Mapping[str, Prior | dist.Distribution | Mapping] | str | Path | None = None,
    *,
    sampler: str = "nuts",
    likelihood: str = "range",
    robust: bool = False,
    chains: int | None = None,
    draws: int = 1000,
    warmup: int = 500,
    seed: int = 0,
    progress: bool = True,
    prior_draws: int = 1000,
    laplace_draws: int = 1000,
    newton_steps: int = DEFAULT_NEWTON_STEPS,
    pointwise_draws: int | None = None,
    pad_rows: bool = True,
    pooled: str = "auto",
    **sampler_kw,
) -> xr.DataTree:
    """Infer C, ρ, α, cos φ (those with priors) and sigma_obs from observations.

    Args:
        scene: the system (from :func:`lrfcal.load_scene`).
        observations: from :func:`lrfcal.load_observations`, or what it reads (a CSV
            path, a pandas DataFrame or an xarray Dataset).
        priors: from :func:`lrfcal.inference.priors.load_priors`, a priors TOML path, a
            dict of numpyro distributions or prior tables
            (:func:`lrfcal.inference.priors.as_priors`: ``{"C": dist.Uniform(0.01, 1.0),
            "alpha_per_km": {"dist": dist.LogNormal(-2.3, 1.0), "per": "condition"}}``),
            or None for the documented defaults (a parameter without a prior stays at
            its scene value).
        sampler: ``"nuts"`` (numpyro, default), ``"emcee"`` or ``"map"`` (optimistix
            BFGS; ``laplace_draws`` > 0 adds a Laplace approximation).
        likelihood: ``"range"`` (exact, root solve per row) or ``"signal"``.
        chains: NUTS chains (default 4); emcee and MAP take none.
        draws, warmup: sampler sizes (for emcee: steps; ``walkers=None`` picks 4·dim).
        newton_steps: Newton steps of the R_max solve in the likelihood (recorded; the
            forecast uses it unless told otherwise).
        pointwise_draws: draws per chain kept in the per-row groups (predictive, log
            likelihood); None keeps all while rows × draws ≤ :data:`POINTWISE_BUDGET`.
        pad_rows: pad each row kind to a bucket size
            (:func:`lrfcal.inference.model.bucket_size`: 27, 30 and 31 rows all run as
            32) with a mask, so data sets of nearby row counts reuse one compiled
            program; the posterior is the unpadded one (padded rows add exactly 0 to
            the log density and are in no group of the tree). False: the exact shape.
        pooled: the coordinates of a partially pooled C (or ρ, cos φ) beside a ridge of
            the other factors: ``"auto"`` each group's log product
            (:func:`lrfcal.inference.model.sample_pooled_ridge`; for rows that pin each
            group more tightly than the population spreads), ``"offsets"`` the
            non-centred offsets (for groups that agree to within what their rows pin).
            Recorded in ``attrs["pooled_parameterisation"]``.
        sampler_kw: NUTS: ``dense_mass`` (``"auto"``, the default: dense up to
            :data:`lrfcal.inference.samplers.nuts.DENSE_MASS_MAX_DIM` unconstrained
            coordinates, else ``"block"``, a dense block over the scalar sites and a
            diagonal over the per-group ones; or ``"dense"``/True, ``"diagonal"``/False;
            recorded as ``mass_matrix`` in ``attrs["sampler_settings"]``),
            ``target_accept``, ``max_tree_depth``, ``init_at_map``; emcee: ``walkers``.

    Returns:
        an arviz DataTree (see the module docstring); ``dt.attrs["gate"]`` holds the
        diagnostics verdict as JSON.

    Raises:
        OptionError: a bad option or combination, before anything is compiled.
    """
    check_options(
        sampler, likelihood, chains, draws, warmup, prior_draws, laplace_draws, sampler_kw
    )
    if not isinstance(observations, Observations):
        observations = load_observations(observations)
    priors = as_priors(priors)
    problem = build_problem(
        scene,
        observations,
        priors,
        likelihood=likelihood,
        robust=robust,
        newton_steps=newton_steps,
        pad_rows=pad_rows,
        pooled=pooled,
    )
    res = run_sampler(
        problem, sampler, chains, draws, warmup, seed, progress, laplace_draws, sampler_kw
    )
    warn_if_map_start_failed(res)
    return assemble(
        problem, res, seed=seed, prior_draws=prior_draws, pointwise_draws=pointwise_draws
    )


def run_sampler(problem, sampler, chains, draws, warmup, seed, progress, laplace_draws, kw):
    """The chosen sampler on ``problem``; its settings errors become OptionError."""
    try:
        if sampler == "nuts":
            return run_nuts(
                problem,
                chains=4 if chains is None else chains,
                warmup=warmup,
                draws=draws,
                seed=seed,
                progress=progress,
                **kw,
            )
        elif sampler == "emcee":
            return run_emcee(
                problem, warmup=warmup, draws=draws, seed=seed, progress=progress, **kw
            )
        else:
            return run_map(problem, seed=seed, laplace_draws=laplace_draws)
    except SamplerError as e:
        raise OptionError(str(e)) from None


def warn_if_map_start_failed(res: SamplerResult) -> None:
    """Say on stderr when a sampler could not start at the MAP point."""
    m = res.extra.get("map")
    if m is not None and not m["converged"] and res.settings["sampler"] != "map":
        print(
            f"warning: the MAP start did not converge in {m['steps']} BFGS steps; "
            "the sampler started from the fixed uniform start instead",
            file=sys.stderr,
        )
