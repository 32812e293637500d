"""``calibrate``: scene + observations + priors -> an arviz DataTree, and its netCDF file.

The DataTree holds the groups posterior, sample_stats, prior, prior_predictive,
posterior_predictive, observed_data, log_likelihood and constant_data, and in its
attributes the scene text, the data hash, the priors, the lrfcal version, the seed, the
sampler settings, the gate and the identifiability report. The same seed gives the same
numbers. :func:`write_posterior` writes it atomically (temporary file, then rename).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from numpyro.infer import Predictive

from lrfcal._io import atomic_write
from lrfcal.data import KIND_CENSORED, KIND_POINT, KIND_TRIAL, Observations
from lrfcal.detection import detection_probability
from lrfcal.inference.diagnostics import gate, identifiability
from lrfcal.inference.model import (
    Problem,
    build_problem,
    log_model_range,
    model,
    row_values,
    take_rows,
)
from lrfcal.inference.priors import Prior
from lrfcal.inference.samplers import run_emcee, run_map, run_nuts
from lrfcal.scene import Scene, with_params

__all__ = ["calibrate", "write_posterior", "read_posterior", "site_dims"]


def site_dims(problem: Problem) -> tuple[dict, dict]:
    """dims and coords for every posterior site (group coordinates named after columns)."""
    dims, coords = {}, {}
    for name in problem.free:
        pr = problem.priors[name]
        if pr.per:
            labels = list(problem.obs.groups[pr.per][1])
            coords[pr.per] = labels
            dims[name] = [pr.per]
            if pr.pool:
                dims[f"{name}_z"] = [pr.per]
    if any(problem.group(n) is not None for n in ("C", "rho", "cos_phi")):
        dims["log_identified"] = ["obs"]
    return dims, coords


@functools.lru_cache(maxsize=8)
def _predictive_fns(problem: Problem):
    obs = problem.obs
    pt, ce, tr = obs.rows(KIND_POINT), obs.rows(KIND_CENSORED), obs.rows(KIND_TRIAL)

    def one(draw):
        values = row_values(problem, draw)
        out = {}
        if pt.size:
            out["point"] = log_model_range(problem, values, pt)[0]
        if ce.size:
            out["censored"] = log_model_range(problem, values, ce)[0]
        if tr.size:
            sub = with_params(
                take_rows(problem.rows, tr, obs.n),
                **{k: (v[..., tr] if jnp.ndim(v) >= 1 else v) for k, v in values.items()},
            )
            out["trial"] = detection_probability(sub, jnp.asarray(obs.range_m[tr]))
        return out

    return jax.jit(jax.vmap(one))


def predictive(problem: Problem, flat_draws: dict, seed: int) -> dict[str, np.ndarray]:
    """Replicated observations for draws {name: (S, ...)}: max_range_m (point rows),
    censored_range_m (censored rows), detections (trial rows)."""
    fn = _predictive_fns(problem)
    keep = {k: jnp.asarray(flat_draws[k]) for k in (*problem.free, "sigma_obs") if k in flat_draws}
    res = fn(keep)
    rng = np.random.default_rng(seed)
    out = {}
    sig = np.asarray(flat_draws["sigma_obs"])[:, None] if "sigma_obs" in flat_draws else 0.0
    if "point" in res:
        u = np.asarray(res["point"])
        out["max_range_m"] = np.exp(u + sig * rng.standard_normal(u.shape))
        out["model_max_range_m"] = np.exp(u)
    if "censored" in res:
        u = np.asarray(res["censored"])
        out["censored_range_m"] = np.exp(u + sig * rng.standard_normal(u.shape))
    if "trial" in res:
        p = np.asarray(res["trial"])
        out["detections"] = rng.binomial(
            problem.obs.shots[problem.obs.rows(KIND_TRIAL)].astype(int), p
        )
        out["p_detect"] = p
    return out


def _flat(draws: dict) -> dict:
    return {k: v.reshape((-1,) + v.shape[2:]) for k, v in draws.items()}


def _unflat(flat: dict, chains: int) -> dict:
    return {k: v.reshape((chains, -1) + v.shape[1:]) for k, v in flat.items()}


def _log_likelihood(problem: Problem, draws: dict) -> dict:
    from numpyro.infer.util import log_likelihood

    flat = _flat({k: v for k, v in draws.items()})
    ll = log_likelihood(
        functools.partial(model, problem, ridge=False), {k: jnp.asarray(v) for k, v in flat.items()}
    )
    rename = {"log_max_range": "max_range_m", "censored": "censored", "detections": "detections"}
    chains = next(iter(draws.values())).shape[0]
    return _unflat({rename[k]: np.asarray(v) for k, v in ll.items() if k in rename}, chains)


def calibrate(
    scene: Scene,
    observations: Observations,
    priors: dict[str, Prior] | None = None,
    *,
    sampler: str = "nuts",
    likelihood: str = "range",
    robust: bool = False,
    chains: int = 4,
    draws: int = 1000,
    warmup: int = 500,
    seed: int = 0,
    progress: bool = True,
    prior_draws: int = 1000,
    laplace_draws: int = 1000,
    **sampler_kw,
) -> xr.DataTree:
    """Infer C, ρ, α, cos φ (those with priors) and sigma_obs from observations.

    Args:
        scene: the system (from :func:`lrfcal.load_scene`).
        observations: from :func:`lrfcal.load_observations`.
        priors: from :func:`lrfcal.inference.priors.load_priors`, or None for the
            documented defaults (a parameter without a prior stays at its scene value).
        sampler: ``"nuts"`` (numpyro, default), ``"emcee"`` or ``"map"`` (optimistix
            BFGS; ``laplace_draws`` > 0 adds a Laplace approximation).
        likelihood: ``"range"`` (exact, root solve per row) or ``"signal"``.
        chains, draws, warmup: sampler sizes (for emcee: walkers=None picks 4·dim,
            draws/warmup are steps).

    Returns:
        an arviz DataTree (see the module docstring); ``dt.attrs["gate"]`` holds the
        diagnostics verdict as JSON.
    """
    problem = build_problem(scene, observations, priors, likelihood=likelihood, robust=robust)
    if sampler == "nuts":
        res = run_nuts(
            problem,
            chains=chains,
            warmup=warmup,
            draws=draws,
            seed=seed,
            progress=progress,
            **sampler_kw,
        )
    elif sampler == "emcee":
        res = run_emcee(
            problem, warmup=warmup, draws=draws, seed=seed, progress=progress, **sampler_kw
        )
    elif sampler == "map":
        res = run_map(problem, seed=seed, laplace_draws=laplace_draws)
    else:
        raise ValueError(f"sampler must be nuts, emcee or map, got {sampler!r}")
    return assemble(problem, res, seed=seed, prior_draws=prior_draws)


def assemble(problem: Problem, res, *, seed: int, prior_draws: int) -> xr.DataTree:
    import lrfcal

    obs = problem.obs
    post = {k: v for k, v in res.draws.items()}
    chains = next(iter(post.values())).shape[0]
    pp = _unflat(predictive(problem, _flat(post), seed + 1), chains)
    prior_sites = [*problem.free, "sigma_obs", "log_identified"]
    prior_sites += [
        f"{n}_{s}" for n in problem.free for s in ("pop", "tau", "z") if problem.priors[n].pool
    ]
    prior = Predictive(
        functools.partial(model, problem, ridge=False),
        num_samples=prior_draws,
        return_sites=prior_sites,
    )(jax.random.PRNGKey(seed + 2))
    prior = {k: np.asarray(v)[None] for k, v in prior.items()}
    prior_pp = _unflat(predictive(problem, _flat(prior), seed + 3), 1)
    dims, coords = site_dims(problem)
    pt, ce, tr = obs.rows(KIND_POINT), obs.rows(KIND_CENSORED), obs.rows(KIND_TRIAL)
    coords |= {
        "point": pt.tolist(),
        "censored": ce.tolist(),
        "trial": tr.tolist(),
        "obs": list(range(obs.n)),
    }
    ddims = dict(dims) | {
        "max_range_m": ["point"],
        "model_max_range_m": ["point"],
        "censored_range_m": ["censored"],
        "detections": ["trial"],
        "p_detect": ["trial"],
        "censored": ["censored"],
        "range_lo_m": ["censored"],
        "range_hi_m": ["censored"],
        "range_m": ["trial"],
        "shots": ["trial"],
        "row_kind": ["obs"],
    }
    observed = {}
    if pt.size:
        observed["max_range_m"] = obs.max_range_m[pt]
    if ce.size:
        observed["range_lo_m"] = obs.range_lo_m[ce]
        observed["range_hi_m"] = obs.range_hi_m[ce]
    if tr.size:
        observed["detections"] = obs.detections[tr].astype(int)
    const = {"row_kind": obs.kind}
    if tr.size:
        const["range_m"] = obs.range_m[tr]
        const["shots"] = obs.shots[tr].astype(int)
    for col, (codes, _labels) in obs.groups.items():
        const[f"{col}_code"] = codes
        ddims[f"{col}_code"] = ["obs"]
    for field, vals in obs.overrides.items():
        key = field.replace(".", "__")
        const[key] = vals
        ddims[key] = ["obs"]
    groups = {
        "posterior": post,
        "posterior_predictive": pp,
        "prior": prior,
        "prior_predictive": prior_pp,
        "observed_data": observed,
        "constant_data": const,
        "log_likelihood": _log_likelihood(problem, post),
    }
    if res.stats:
        groups["sample_stats"] = res.stats
    group_labels = {c: list(labels) for c, (_codes, labels) in obs.groups.items()}
    attrs = {
        "lrfcal_version": lrfcal.__version__,
        "scene_toml": problem.scene.source,
        "scene_name": problem.scene.config.name,
        "scene_path": problem.scene.config.source_path,
        "data_path": obs.path,
        "data_sha256": obs.sha256,
        "priors_toml": "\n".join(p.to_toml() for p in problem.priors.values()),
        "priors_json": json.dumps(
            {
                k: {
                    "family": p.family,
                    "args": dict(p.args),
                    "per": p.per,
                    "pool": p.pool,
                    "pool_scale": p.pool_scale,
                }
                for k, p in problem.priors.items()
            }
        ),
        "free_parameters": json.dumps(list(problem.free)),
        "group_labels": json.dumps(group_labels),
        "seed": int(seed),
        "likelihood": problem.likelihood,
        "robust": int(problem.robust),
        "newton_steps": int(problem.newton_steps),
        "sampler_settings": json.dumps(res.settings),
        "sampling_seconds": float(res.seconds),
    }
    if res.settings["sampler"] == "emcee":
        attrs["emcee_ess"] = json.dumps([float(x) for x in res.extra["ess_autocorr"]])
        attrs["emcee_autocorr_time"] = json.dumps([float(x) for x in res.extra["autocorr_time"]])
    dt = az.from_dict(groups, dims=ddims, coords=coords, check_conventions=False)
    dt.attrs.update(attrs)
    dt.attrs["gate"] = json.dumps(gate(dt))
    dt.attrs["identifiability"] = json.dumps(identifiability(dt))
    return dt


def write_posterior(dt: xr.DataTree, path: str | Path) -> Path:
    """Write the DataTree to netCDF atomically: a temporary file beside it, then rename."""
    return atomic_write(path, lambda tmp: dt.to_netcdf(tmp, engine="h5netcdf"))


def read_posterior(path: str | Path) -> xr.DataTree:
    """Open a posterior written by :func:`write_posterior` (loaded into memory)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such posterior file")
    try:
        # load and close: a file replaced later must not be served from xarray's cache
        with xr.open_datatree(path, engine="h5netcdf") as handle:
            dt = handle.load()
    except Exception as e:  # noqa: BLE001 - any reader failure is a bad file for the user
        raise ValueError(
            f"{path}: not a readable lrfcal posterior ({type(e).__name__}: {e})"
        ) from None
    if "scene_toml" not in dt.attrs:
        raise ValueError(f"{path}: not an lrfcal posterior (no scene_toml attribute)")
    return dt
