"""Samplers over the one numpyro model: NUTS (default), emcee, MAP (+ Laplace).

All return draws of the *constrained* sites as ``{name: array (chain, draw, ...)}`` plus
sampler statistics, which :mod:`lrfcal.inference.calibrate` turns into one DataTree.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from numpyro.infer import MCMC, NUTS, init_to_uniform, init_to_value
from numpyro.infer.util import initialize_model

from lrfcal.inference.model import Problem, model

__all__ = ["SamplerResult", "run_nuts", "run_emcee", "run_map", "potential"]


@dataclasses.dataclass
class SamplerResult:
    draws: dict[str, np.ndarray]  # (chain, draw, ...)
    stats: dict[str, np.ndarray]  # (chain, draw)
    settings: dict
    seconds: float
    extra: dict = dataclasses.field(default_factory=dict)


def _bound_model(problem: Problem):
    return functools.partial(model, problem)


@functools.lru_cache(maxsize=16)
def _potential_cache(problem_id, problem):
    m = _bound_model(problem)
    info = initialize_model(
        jax.random.PRNGKey(0), m, init_strategy=init_to_uniform(radius=0.5), dynamic_args=False
    )
    x0, unravel = ravel_pytree(info.param_info.z)
    pot = info.potential_fn
    post = info.postprocess_fn

    def logp(x):
        return -pot(unravel(x))

    def constrain(x):
        return post(unravel(x))

    return x0, jax.jit(logp), jax.jit(jax.vmap(logp)), jax.jit(jax.vmap(constrain)), unravel


def potential(problem: Problem):
    """(x0, logp, vmapped logp, vmapped constrain, unravel) on the flat unconstrained space.

    Cached per problem, so the emcee log density and MAP compile once.
    """
    return _potential_cache(id(problem), problem)


def run_map(problem: Problem, *, seed: int = 0, laplace_draws: int = 0, max_steps: int = 500):
    """MAP by optimistix BFGS on the unconstrained space; optional Laplace draws."""
    import optimistix as optx

    x0, logp, _, constrain, _ = potential(problem)
    t0 = time.perf_counter()
    solver = optx.BFGS(rtol=1e-10, atol=1e-10)
    sol = optx.minimise(lambda x, _: -logp(x), solver, x0, max_steps=max_steps, throw=False)
    x_map = sol.value
    ok = bool(sol.result == optx.RESULTS.successful)
    out = {"x_map": np.asarray(x_map), "converged": ok, "steps": int(sol.stats["num_steps"])}
    if laplace_draws:
        h = jax.hessian(lambda x: -logp(x))(x_map)
        cov = jnp.linalg.inv(h)
        cov = 0.5 * (cov + cov.T)
        chol = jnp.linalg.cholesky(cov + 1e-12 * jnp.eye(cov.shape[0]))
        z = jax.random.normal(jax.random.PRNGKey(seed), (laplace_draws, x_map.shape[0]))
        xs = x_map + z @ chol.T
        draws = {k: np.asarray(v)[None] for k, v in constrain(xs).items()}
        out["cov"] = np.asarray(cov)
    else:
        draws = {k: np.asarray(v)[None] for k, v in constrain(x_map[None]).items()}
    secs = time.perf_counter() - t0
    return SamplerResult(draws, {}, {"sampler": "map", "laplace_draws": laplace_draws}, secs, out)


def run_nuts(
    problem: Problem,
    *,
    chains: int = 4,
    warmup: int = 500,
    draws: int = 1000,
    seed: int = 0,
    progress: bool = True,
    dense_mass: bool = True,
    target_accept: float = 0.9,
    chain_method: str | None = None,
    init_at_map: bool = True,
) -> SamplerResult:
    """numpyro NUTS. Chains run in parallel over host devices when there are enough
    (``numpyro.set_host_device_count`` before JAX starts), else vectorised."""
    if chain_method is None:
        chain_method = "parallel" if jax.local_device_count() >= chains else "vectorized"
    init = init_to_uniform(radius=0.5)
    if init_at_map:
        m = run_map(problem, seed=seed)
        if m.extra["converged"]:
            init = init_to_value(
                values={k: jnp.asarray(v[0, 0] if v.ndim >= 2 else v) for k, v in m.draws.items()}
            )
    kernel = NUTS(
        _bound_model(problem),
        dense_mass=dense_mass,
        target_accept_prob=target_accept,
        init_strategy=init,
    )
    mcmc = MCMC(
        kernel,
        num_warmup=warmup,
        num_samples=draws,
        num_chains=chains,
        chain_method=chain_method,
        progress_bar=progress,
    )
    t0 = time.perf_counter()
    mcmc.run(
        jax.random.PRNGKey(seed),
        extra_fields=("diverging", "energy", "num_steps", "accept_prob", "potential_energy"),
    )
    samples = mcmc.get_samples(group_by_chain=True)
    jax.block_until_ready(samples)
    secs = time.perf_counter() - t0
    ex = mcmc.get_extra_fields(group_by_chain=True)
    stats = {
        "diverging": np.asarray(ex["diverging"]),
        "energy": np.asarray(ex["energy"]),
        "n_steps": np.asarray(ex["num_steps"]),
        "acceptance_rate": np.asarray(ex["accept_prob"]),
        "lp": -np.asarray(ex["potential_energy"]),
    }
    settings = {
        "sampler": "nuts",
        "chains": chains,
        "warmup": warmup,
        "draws": draws,
        "dense_mass": dense_mass,
        "target_accept": target_accept,
        "chain_method": chain_method,
        "init_at_map": init_at_map,
    }
    return SamplerResult({k: np.asarray(v) for k, v in samples.items()}, stats, settings, secs)


def run_emcee(
    problem: Problem,
    *,
    walkers: int | None = None,
    warmup: int = 1000,
    draws: int = 2000,
    seed: int = 0,
    progress: bool = True,
) -> SamplerResult:
    """emcee's affine-invariant ensemble on the same log density (vectorised, jitted).

    Burn-in (``warmup`` steps) is dropped; the ESS reported is N·walkers/τ from emcee's
    integrated autocorrelation time, the honest one for correlated walkers.
    """
    import emcee

    x0, _, logp_v, constrain, _ = potential(problem)
    m = run_map(problem, seed=seed)
    start = np.asarray(m.extra["x_map"]) if m.extra["converged"] else np.asarray(x0)
    ndim = start.shape[0]
    walkers = walkers or max(4 * ndim, 16)
    rng = np.random.default_rng(seed)
    p0 = start + 1e-3 * rng.standard_normal((walkers, ndim))

    def lp(x):
        v = np.asarray(logp_v(jnp.asarray(x)))
        return np.where(np.isfinite(v), v, -np.inf)

    t0 = time.perf_counter()
    sampler = emcee.EnsembleSampler(
        walkers,
        ndim,
        lp,
        vectorize=True,
        moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)],
    )
    sampler._random = np.random.mtrand.RandomState(seed)
    sampler.run_mcmc(p0, warmup + draws, progress=progress)
    secs = time.perf_counter() - t0
    chain = sampler.get_chain(discard=warmup)  # (draws, walkers, ndim)
    tau = sampler.get_autocorr_time(discard=warmup, quiet=True, tol=0)
    flat = chain.transpose(1, 0, 2).reshape(-1, ndim)
    cons = constrain(jnp.asarray(flat))
    out = {k: np.asarray(v).reshape((walkers, draws) + v.shape[1:]) for k, v in cons.items()}
    lp_chain = sampler.get_log_prob(discard=warmup).T
    ess = draws * walkers / np.maximum(tau, 1.0)
    settings = {
        "sampler": "emcee",
        "walkers": walkers,
        "warmup": warmup,
        "draws": draws,
        "moves": "DE 0.8 + DESnooker 0.2",
    }
    return SamplerResult(
        out,
        {
            "lp": lp_chain,
            "acceptance_rate": np.repeat(sampler.acceptance_fraction[:, None], draws, 1),
        },
        settings,
        secs,
        {"autocorr_time": tau, "ess_autocorr": ess},
    )
