"""The one sampler driver over ``model(spec, data)``: NUTS (default), emcee, MAP (+ Laplace).

Every program here is compiled once per :class:`~lrfcal.inference.model.Spec` and sampler
settings, and takes the data as an argument: a second calibration on a new dataset of
the same structure reuses the compiled programs (``calibrate``, SBC and the benchmarks
all call these functions). All return draws of the *constrained* sites as
``{name: array (chain, draw, ...)}`` plus sampler statistics, which
:mod:`lrfcal.inference.calibrate` turns into one DataTree.

NUTS runs numpyro's ``hmc`` kernels (``algo="NUTS"``, window adaptation, the mass
matrix of :func:`lrfcal.inference.samplers.nuts.mass_structure`) in a ``lax.scan``,
vmapped over chains, the chain axis sharded over the local devices (``NamedSharding``)
so that host devices or GPUs run chains side by side. The scan is cut into equal
segments so that a progress bar can advance between them; every segment is the same
compiled program.

Modules: the log density, the MAP search and the results are here; NUTS is in
:mod:`lrfcal.inference.samplers.nuts`, emcee in :mod:`lrfcal.inference.samplers.emcee`
(``run_nuts`` and ``run_emcee`` are importable from here too).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from lrfcal.errors import SamplerError
from lrfcal.inference.model import Problem, Spec, model

__all__ = [
    "SamplerResult",
    "run_map",
    "find_map",
    "density",
    "compiled_density",
    "potential",
    "check_sizes",
    "count_trace",
    "trace_counts",
    "NUTS_FIELDS",
    "map_program",
    "MAP_MAX_STEPS",
    "MAP_DIM_PER_CAP",
    "map_max_steps",
]

#: Progress segments per NUTS run (warmup + draws cut into this many equal scans).
SEGMENTS = 20
#: MAP start (BFGS) settings: tolerances near float64 round-off of the log density
#: (1e-10 relative) and a step cap that the reference problems meet in < 100 steps.
MAP_RTOL = MAP_ATOL = 1e-10
MAP_MAX_STEPS = 500
#: Coordinates per MAP_MAX_STEPS BFGS steps: a quasi-Newton search builds its curvature
#: one direction per step, so the steps it needs grow with the dimension (the pooled
#: fleet model: 425 steps at 45 coordinates, 40 units of 6 rows; 500 at 105, 100 units
#: of 10 rows; not converged in 500 at 505, 500 units).
MAP_DIM_PER_CAP = 100


def map_max_steps(dim: int) -> int:
    """The BFGS step cap for a density of ``dim`` coordinates: MAP_MAX_STEPS per
    started MAP_DIM_PER_CAP coordinates (500 up to 100 coordinates, 3000 at 505)."""
    return MAP_MAX_STEPS * max(1, -(-int(dim) // MAP_DIM_PER_CAP))


#: Unconstrained start of the MAP search, and the fallback start when it fails:
#: uniform in (-0.5, 0.5) per coordinate (numpyro's ``init_to_uniform(radius=0.5)``).
INIT_RADIUS = 0.5
NUTS_FIELDS = ("diverging", "energy", "n_steps", "acceptance_rate", "lp")

#: Number of times each program was traced (compiled), by name; tests read it.
trace_counts: dict[str, int] = {}


def count_trace(name: str) -> None:
    """Record that program ``name`` was traced (called from inside the traced functions)."""
    trace_counts[name] = trace_counts.get(name, 0) + 1


@dataclasses.dataclass
class SamplerResult:
    draws: dict[str, np.ndarray]  # (chain, draw, ...)
    stats: dict[str, np.ndarray]  # (chain, draw)
    settings: dict
    seconds: float
    extra: dict = dataclasses.field(default_factory=dict)


# ----------------------------------------------------------------------- the log density
@dataclasses.dataclass(frozen=True)
class _Density:
    x0: jax.Array  # flat unconstrained start (uniform in ±INIT_RADIUS, key 0)
    unravel: object
    logp: object  # (x, data) -> log density (jitted)
    logp_v: object  # (xs, data) -> (n,) (jitted, vmapped)
    constrain_v: object  # (xs, data) -> {site: (n, ...)} constrained + deterministic


_densities: dict[Spec, _Density] = {}


def _unconstrained_shapes(spec: Spec, data):
    from numpyro import handlers
    from numpyro.distributions.transforms import biject_to
    from numpyro.infer.initialization import init_to_uniform

    def proto(d):
        seeded = handlers.seed(functools.partial(model, spec), 0)
        tr = handlers.trace(handlers.substitute(seeded, substitute_fn=init_to_uniform)).get_trace(d)
        return {
            name: biject_to(site["fn"].support).inv(site["value"])
            for name, site in tr.items()
            if site["type"] == "sample" and not site["is_observed"]
        }

    return jax.eval_shape(proto, data)


def density(spec: Spec, data) -> _Density:
    """The flat unconstrained log density of ``model(spec, ·)`` and its helpers, compiled
    once per spec (shapes depend on the spec only; ``data`` is an argument)."""
    if spec in _densities:
        return _densities[spec]
    from numpyro.infer.util import constrain_fn, potential_energy

    shapes = _unconstrained_shapes(spec, data)
    z0 = {k: jnp.zeros(v.shape, v.dtype) for k, v in shapes.items()}
    proto, unravel = ravel_pytree(z0)
    x0 = jax.random.uniform(
        jax.random.PRNGKey(0), proto.shape, proto.dtype, -INIT_RADIUS, INIT_RADIUS
    )
    m = functools.partial(model, spec)

    def logp(x, d):
        count_trace("log_density")
        return -potential_energy(m, (d,), {}, unravel(x))

    def constrain(x, d):
        return constrain_fn(m, (d,), {}, unravel(x), return_deterministic=True)

    def constrain_v(xs, d):
        count_trace("constrain")
        return jax.vmap(constrain, (0, None))(xs, d)

    out = _Density(
        x0, unravel, jax.jit(logp), jax.jit(jax.vmap(logp, (0, None))), jax.jit(constrain_v)
    )
    _densities[spec] = out
    return out


def compiled_density(spec: Spec) -> _Density:
    """The density already built by :func:`density` for ``spec`` (for code that runs
    inside a traced program, where the data are tracers)."""
    return _densities[spec]


def potential(problem: Problem):
    """(x0, logp, vmapped logp, vmapped constrain, unravel) on the flat unconstrained
    space, with the problem's data bound (compiled once per spec)."""
    d = density(problem.spec, problem.data)
    data = problem.data
    return (
        d.x0,
        lambda x: d.logp(x, data),
        lambda xs: d.logp_v(xs, data),
        lambda xs: d.constrain_v(xs, data),
        d.unravel,
    )


# ----------------------------------------------------------------------------------- MAP
def map_program(spec: Spec, max_steps: int):
    """(x0, data) -> (x, converged, steps) of the BFGS search (not jitted: callers jit
    it, alone or vmapped over a batch of data sets)."""
    import optimistix as optx

    solver = optx.BFGS(rtol=MAP_RTOL, atol=MAP_ATOL)

    def run(x0, data):
        count_trace("map")
        logp = compiled_density(spec).logp
        sol = optx.minimise(
            lambda x, d: -logp(x, d), solver, x0, args=data, max_steps=max_steps, throw=False
        )
        ok = (sol.result == optx.RESULTS.successful) & jnp.isfinite(logp(sol.value, data))
        return sol.value, ok, sol.stats["num_steps"]

    return run


@functools.lru_cache(maxsize=32)
def _map_program(spec: Spec, max_steps: int):
    return jax.jit(map_program(spec, max_steps))


@functools.lru_cache(maxsize=32)
def _laplace_program(spec: Spec):
    def run(x_map, data, z):
        count_trace("laplace")
        logp = compiled_density(spec).logp
        h = jax.hessian(lambda x: -logp(x, data))(x_map)
        cov = jnp.linalg.inv(h)
        cov = 0.5 * (cov + cov.T)
        chol = jnp.linalg.cholesky(cov + 1e-12 * jnp.eye(cov.shape[0]))  # jitter, not a unit
        return x_map + z @ chol.T, cov

    return jax.jit(run)


def find_map(spec: Spec, data, *, max_steps: int | None = None) -> dict:
    """MAP on the unconstrained space by optimistix BFGS from the fixed start.

    Returns {"x_map", "converged", "steps"}; a failed search returns the last iterate
    with ``converged`` False (the caller decides, and records, what to do)."""
    d = density(spec, data)
    max_steps = map_max_steps(d.x0.shape[0]) if max_steps is None else max_steps
    x, ok, steps = _map_program(spec, int(max_steps))(d.x0, data)
    return {"x_map": np.asarray(x), "converged": bool(ok), "steps": int(steps)}


def run_map(
    problem: Problem, *, seed: int = 0, laplace_draws: int = 0, max_steps: int | None = None
):
    """MAP by optimistix BFGS on the unconstrained space; optional Laplace draws."""
    spec, data = problem.spec, problem.data
    d = density(spec, data)
    t0 = time.perf_counter()
    out = find_map(spec, data, max_steps=max_steps)
    x_map = jnp.asarray(out["x_map"])
    if laplace_draws:
        z = jax.random.normal(jax.random.PRNGKey(seed), (laplace_draws, x_map.shape[0]))
        xs, cov = _laplace_program(spec)(x_map, data, z)
        out["cov"] = np.asarray(cov)
        out["laplace_positive_definite"] = bool(np.all(np.linalg.eigvalsh(out["cov"]) > 0))
    else:
        xs = x_map[None]
    draws = {k: np.asarray(v)[None] for k, v in d.constrain_v(xs, data).items()}
    secs = time.perf_counter() - t0
    settings = {"sampler": "map", "laplace_draws": laplace_draws}
    return SamplerResult(draws, {}, settings, secs, out)


def check_sizes(chains, warmup, draws) -> None:
    """Chains and draws are integers >= 1, warmup an integer >= 0, else SamplerError."""
    for name, v, lo in (("chains", chains, 1), ("draws", draws, 1), ("warmup", warmup, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise SamplerError(f"{name} must be an integer >= {lo}, got {v!r}")
