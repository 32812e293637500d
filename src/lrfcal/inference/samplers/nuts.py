"""NUTS over ``model(spec, data)`` (see :mod:`lrfcal.inference.samplers.core`).

numpyro's ``hmc`` kernels (``algo="NUTS"``, window adaptation; the mass matrix of
:func:`mass_structure`: dense up to :data:`DENSE_MASS_MAX_DIM` coordinates) run in
a ``lax.scan``, the chain axis sharded over the local devices (``shard_map``) so that
host devices or GPUs run chains side by side. The scan is cut into equal segments so
that a progress bar can advance between them; every segment is the same compiled
program.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jax.sharding import Mesh, PartitionSpec

from lrfcal.errors import SamplerError
from lrfcal.inference.model import (
    SHEAR_COORDINATE,
    SHEAR_PARAMETER,
    Problem,
    Spec,
    model,
    shear_coordinate,
)
from lrfcal.inference.samplers.core import (
    SEGMENTS,
    SamplerResult,
    check_sizes,
    compiled_density,
    count_trace,
    density,
    find_map,
    map_max_steps,
    map_program,
)

__all__ = ["run_nuts", "run_nuts_batch", "mass_structure", "DENSE_MASS_MAX_DIM", "MASS_MATRICES"]


def _chain_devices(chains: int) -> int:
    """As many local devices as divide the chain count (each runs chains/n chains)."""
    n_local = len(jax.local_devices())
    return max(k for k in range(1, min(n_local, chains) + 1) if chains % k == 0)


def _over_chains(fn, n_dev: int, method: str):
    """Run ``fn(per_chain_args..., shared)`` over a leading chain axis: the chain axis is
    split over ``n_dev`` local devices (``shard_map``), and within a device the chains
    run one after another (``lax.map``, the default on CPU) or side by side (``vmap``,
    the default on accelerators)."""
    mesh = Mesh(np.array(jax.local_devices()[:n_dev]), ("chain",))

    def local(per_chain, shared):
        if method == "vmap":
            return jax.vmap(lambda c: fn(c, shared))(per_chain)
        return jax.lax.map(lambda c: fn(c, shared), per_chain)

    return jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(PartitionSpec("chain"), PartitionSpec()),
        out_specs=PartitionSpec("chain"),
        check_vma=False,
    )


@functools.lru_cache(maxsize=16)
def _nuts_program(
    spec: Spec,
    warmup: int,
    seg_len: int,
    dense_mass: bool | tuple[tuple[str, ...], ...],
    target_accept: float,
    max_tree: int,
    n_dev: int,
    method: str,
):
    from numpyro.infer.hmc import hmc
    from numpyro.infer.util import potential_energy

    m = functools.partial(model, spec)
    init_kernel, sample_kernel = hmc(
        potential_fn_gen=lambda d: lambda z: potential_energy(m, (d,), {}, z), algo="NUTS"
    )

    def init_one(per_chain, data):
        key, x_init = per_chain
        return init_kernel(
            compiled_density(spec).unravel(x_init),
            warmup,
            dense_mass=dense_mass if isinstance(dense_mass, bool) else list(dense_mass),
            target_accept_prob=target_accept,
            max_tree_depth=max_tree,
            model_args=(data,),
            rng_key=key,
        )

    def segment_one(state, data):
        def step(s, _):
            s = sample_kernel(s, model_args=(data,))
            rec = (s.z, s.diverging, s.energy, s.num_steps, s.accept_prob, s.potential_energy)
            return s, rec

        return jax.lax.scan(step, state, None, length=seg_len)

    def init(keys, x_init, data):
        count_trace("nuts_init")
        return _over_chains(init_one, n_dev, method)((keys, x_init), data)

    def segment(states, data):
        count_trace("nuts_segment")
        return _over_chains(segment_one, n_dev, method)(states, data)

    return jax.jit(init), jax.jit(segment)


@dataclasses.dataclass(frozen=True)
class _Setup:
    """The checked settings of one NUTS run (lone or batched): the sizes, the segment
    plan, the chain method and devices, the mass matrix, the arguments after the spec
    of the compiled programs, and the ``settings`` record every result carries."""

    chains: int
    warmup: int
    draws: int
    seg_len: int
    n_seg: int
    program_args: tuple
    settings: dict


def _setup(
    d, chains, warmup, draws, dense_mass, target_accept, max_tree_depth, chain_method, init_at_map
) -> _Setup:
    """Check the settings of a run on the flat density ``d`` and plan it (one place for
    :func:`run_nuts` and :func:`run_nuts_batch`, so the two cannot drift apart)."""
    check_sizes(chains, warmup, draws)
    if not 0.0 < target_accept < 1.0:
        raise SamplerError(f"target_accept must be in (0, 1), got {target_accept!r}")
    total = warmup + draws
    seg_len = -(-total // SEGMENTS)
    n_seg = -(-total // seg_len)
    if chain_method is None:
        chain_method = "map" if jax.default_backend() == "cpu" else "vmap"
    if chain_method not in ("map", "vmap"):
        raise SamplerError(f"chain_method must be 'map' or 'vmap', got {chain_method!r}")
    n_dev = _chain_devices(chains)
    mass, structure = mass_structure(d, dense_mass)
    args = (
        warmup,
        seg_len,
        structure,
        float(target_accept),
        int(max_tree_depth),
        n_dev,
        chain_method,
    )
    settings = {
        "sampler": "nuts",
        "chains": chains,
        "warmup": warmup,
        "draws": draws,
        "dense_mass": mass == "dense",
        "mass_matrix": mass,
        "target_accept": float(target_accept),
        "max_tree_depth": int(max_tree_depth),
        "chain_devices": n_dev,
        "chain_method": chain_method,
        "init_at_map": bool(init_at_map),
    }
    return _Setup(chains, warmup, draws, seg_len, n_seg, args, settings)


def _result(run: _Setup, recs, d, data, secs: float, map_info, **settings) -> SamplerResult:
    """One run's (or one unit's) :class:`SamplerResult` from its segment records."""
    samples, stats = _collect(recs, d, data, run.chains, run.warmup, run.draws)
    return SamplerResult(samples, stats, {**run.settings, **settings}, secs, {"map": map_info})


#: The largest unconstrained dimension at which ``dense_mass="auto"`` adapts a dense
#: mass matrix; above it, a dense block over the scalar sites and a diagonal over the
#: per-group ones (``"block"``). Measured on the pooled fleet model (C per unit, 10 rows
#: each, 2 chains x 500 draws after 300 warmup): at 10 units (15 coordinates) dense
#: takes 31-43 leapfrog steps per draw and a diagonal 65-67 with 11-13 divergences; at
#: 100 units (105 coordinates) dense takes 166-197 steps and a diagonal 82-95, none
#: divergent. A dense matrix costs O(d²) per step and O(d³) per adaptation window.
DENSE_MASS_MAX_DIM = 40
MASS_MATRICES = ("auto", "dense", "diagonal", "block")


def mass_structure(d, dense_mass) -> tuple[str, bool | tuple[tuple[str, ...], ...]]:
    """(name, numpyro structure) of the mass matrix that ``dense_mass`` asks for on the
    flat density ``d``: ``True``/``"dense"`` one dense matrix, ``False``/``"diagonal"``
    a diagonal, ``"block"`` a dense block over the scalar sites (hyperparameters, the
    ridge, sigma_obs) and a diagonal over every per-group site (numpyro's structured
    mass matrix: a cost linear in the groups), ``"auto"`` dense up to
    :data:`DENSE_MASS_MAX_DIM` coordinates, else block."""
    if isinstance(dense_mass, bool):
        dense_mass = "dense" if dense_mass else "diagonal"
    if dense_mass not in MASS_MATRICES:
        raise SamplerError(
            f"dense_mass must be True, False or one of {', '.join(MASS_MATRICES)}, "
            f"got {dense_mass!r}"
        )
    if dense_mass == "auto":
        dense_mass = "dense" if d.x0.shape[0] <= DENSE_MASS_MAX_DIM else "block"
    if dense_mass != "block":
        return dense_mass, dense_mass == "dense"
    sites = d.unravel(d.x0)
    scalar = tuple(sorted(k for k, v in sites.items() if jnp.size(v) == 1))
    return "block", (scalar,) if scalar else False


@functools.lru_cache(maxsize=16)
def _batch_programs(spec: Spec, map_steps: int, *nuts_args):
    """The MAP search (:func:`~lrfcal.inference.samplers.core.map_program`) and the NUTS
    initialisation and segment (:func:`_nuts_program`), vmapped over a leading unit axis
    of the data: one compiled program per spec, settings and batch size."""
    init, segment = _nuts_program(spec, *nuts_args)
    find = map_program(spec, map_steps)
    return (
        jax.jit(jax.vmap(find, (None, 0))),
        jax.jit(jax.vmap(init, (None, 0, 0))),
        jax.jit(jax.vmap(segment, (0, 0))),
    )


def run_nuts_batch(
    problems: list[Problem],
    *,
    chains: int = 4,
    warmup: int = 500,
    draws: int = 1000,
    seed: int = 0,
    dense_mass: bool | str = "auto",
    target_accept: float = 0.9,
    max_tree_depth: int = 10,
    init_at_map: bool = True,
    chain_method: str | None = None,
) -> list[SamplerResult]:
    """:func:`run_nuts` on several problems of one spec at once (a fleet's units whose
    rows fall in the same buckets): their data are stacked on a leading axis and every
    program is vmapped over it, so a batch runs one compiled program. Each unit gets
    the chain keys of ``seed``, as a :func:`run_nuts` call of its own would."""
    spec = problems[0].spec
    if any(p.spec != spec for p in problems):
        raise SamplerError("run_nuts_batch: the problems of one batch must share a spec")
    d = density(spec, problems[0].data)
    run = _setup(
        d,
        chains,
        warmup,
        draws,
        dense_mass,
        target_accept,
        max_tree_depth,
        chain_method,
        init_at_map,
    )
    data = jax.tree.map(lambda *a: jnp.stack(a), *[p.data for p in problems])
    t0 = time.perf_counter()
    find, init, segment = _batch_programs(spec, map_max_steps(d.x0.shape[0]), *run.program_args)
    n_units = len(problems)
    x_init = jnp.broadcast_to(d.x0, (n_units,) + d.x0.shape)
    maps: list = [None] * n_units
    units = [p.data for p in problems]
    if init_at_map:
        x_map, ok, steps = find(d.x0, data)
        x_init = jnp.where(ok[:, None], x_map, x_init)
        maps = [
            {"x_map": np.asarray(x_map[u]), "converged": bool(ok[u]), "steps": int(steps[u])}
            for u in range(n_units)
        ]
        fitted = [k for k in ("ridge_noise", "ridge_shear") if k in data]
        if fitted:  # each converged unit's own coordinates, as run_nuts
            starts = []
            for u in range(n_units):
                if maps[u]["converged"]:
                    units[u], start, info = _reparameterised(spec, d, units[u], x_map[u])
                    maps[u].update(info)
                    starts.append(start)
                else:
                    starts.append(x_init[u])
            x_init = jnp.stack(starts)
            data = dict(data, **{k: jnp.stack([u[k] for u in units]) for k in fitted})
    keys = jax.random.split(jax.random.PRNGKey(seed), chains)
    x_inits = jnp.broadcast_to(x_init[:, None], (n_units, chains) + d.x0.shape)
    states = init(keys, x_inits, data)
    recs = _run_segments(
        segment, states, data, run.n_seg, chains, run.seg_len, False, warmup + draws
    )
    jax.block_until_ready(recs)
    secs = (time.perf_counter() - t0) / n_units
    return [
        _result(
            run,
            [jax.tree.map(lambda a, u=u: np.asarray(a[u]), r) for r in recs],
            d,
            units[u],
            secs,
            maps[u],
            batch_units=n_units,
        )
        for u in range(n_units)
    ]


def run_nuts(
    problem: Problem,
    *,
    chains: int = 4,
    warmup: int = 500,
    draws: int = 1000,
    seed: int = 0,
    progress: bool = True,
    dense_mass: bool | str = "auto",
    target_accept: float = 0.9,
    max_tree_depth: int = 10,
    init_at_map: bool = True,
    chain_method: str | None = None,
) -> SamplerResult:
    """numpyro NUTS, the chains split over the local devices; within a device they run
    in sequence (``chain_method="map"``, the CPU default: measured 2x faster per step and
    2.5x faster to compile than ``vmap`` on reference problem (a), because a vmapped
    tree build runs every branch of every chain) or side by side (``"vmap"``, the
    default on GPU/TPU).

    The chains start at the MAP point (all the same point, as numpyro's
    ``init_to_value``) when ``init_at_map`` and the search converged; otherwise at the
    fixed uniform start (and ``extra["map"]`` says so).
    """
    spec, data = problem.spec, problem.data
    d = density(spec, data)
    run = _setup(
        d,
        chains,
        warmup,
        draws,
        dense_mass,
        target_accept,
        max_tree_depth,
        chain_method,
        init_at_map,
    )
    t0 = time.perf_counter()
    x_init, map_info = d.x0, None
    if init_at_map:
        map_info = find_map(spec, data)
        if map_info["converged"]:
            x_init = jnp.asarray(map_info["x_map"])
            data, x_init, info = _reparameterised(spec, d, data, x_init)
            map_info.update(info)
    init, segment = _nuts_program(spec, *run.program_args)
    keys = jax.random.split(jax.random.PRNGKey(seed), chains)
    x_inits = jnp.broadcast_to(x_init, (chains,) + x_init.shape)
    states = init(keys, x_inits, data)
    recs = _run_segments(
        segment, states, data, run.n_seg, chains, run.seg_len, progress, warmup + draws
    )
    jax.block_until_ready(recs)  # the seconds are the sampling's, not its dispatch's
    return _result(run, recs, d, data, time.perf_counter() - t0, map_info)


#: Step in log sigma_obs of the central difference that gives the noise-scaling power: a
#: factor e each way, about the spread of sigma_obs that a few rows leave.
NOISE_POWER_STEP = 1.0


@functools.lru_cache(maxsize=16)
def _product_curvature(spec: Spec):
    """(xs, data, i) -> -d²log p/dx_i² at each row of ``xs``: the curvature of the log
    density along flat coordinate ``i`` (compiled once per spec)."""
    logp = compiled_density(spec).logp

    def curvature(x, data, i):
        def along(t):
            return logp(x.at[i].set(t), data)

        return -jax.grad(jax.grad(along))(x[i])

    return jax.jit(jax.vmap(curvature, (0, None, None)))


def _flat_index(d, x, site: str) -> int:
    """The position of scalar site ``site`` in the flat unconstrained vector."""
    z = jax.tree.map(jnp.zeros_like, d.unravel(x))
    z[site] = jnp.ones_like(z[site])
    return int(np.argmax(np.asarray(ravel_pytree(z)[0])))


def _noise_scaled(spec: Spec, d, data: dict, x_map):
    """The data with the ridge's noise scaling set at the MAP point ``x_map``, and
    ``x_map`` in the scaled coordinates (its product coordinate 0): the same point and
    the same posterior (:func:`lrfcal.inference.model.sample_ridge`).

    Centre: the MAP's product coordinate t0; σ_ref: the MAP's sigma_obs; power g: how
    the width of t0 at fixed other coordinates, curvature^(-1/2), scales with sigma_obs
    at the MAP, g = -½ d log(curvature)/d log σ (a central difference of
    :data:`NOISE_POWER_STEP`), clipped to [0, 1]. g = 1 where the rows alone set that
    width (it is proportional to σ: the full non-centring), g = 0 where the prior does
    (no scaling): the partially non-centred parameterisation of Papaspiliopoulos,
    Roberts and Sköld (2007, Statistical Science 22(1), §3) for the funnel that few
    rows leave between the product and sigma_obs. Unchanged without a ridge or
    without sigma_obs."""
    if "ridge_noise" not in data:
        return data, x_map
    i_t, i_s = _flat_index(d, x_map, "ridge_t_log_product"), _flat_index(d, x_map, "sigma_obs")
    h = NOISE_POWER_STEP
    xs = jnp.stack([x_map.at[i_s].add(-h), x_map.at[i_s].add(h)])
    lo, hi = np.asarray(_product_curvature(spec)(xs, data, i_t))
    power = -0.5 * (np.log(hi) - np.log(lo)) / (2 * h) if lo > 0 and hi > 0 else 0.0
    power = float(np.clip(power, 0.0, 1.0)) if np.isfinite(power) else 0.0
    centre, p0, log_ref = (float(v) for v in np.asarray(data["ridge_noise"]))
    log_sigma = float(x_map[i_s])  # the unconstrained sigma_obs is its log
    t0 = centre + np.exp(p0 * (log_sigma - log_ref)) * float(x_map[i_t])
    data = dict(data, ridge_noise=jnp.asarray([t0, power, log_sigma]))
    return data, x_map.at[i_t].set(0.0)


@functools.lru_cache(maxsize=16)
def _ridge_slope(spec: Spec):
    """(x, data, i, j) -> (dx_i/dx_j along the ridge of the log density at x, dα/dx_j,
    dκ/dx_i): the slope -H_ij/H_ii of the maximum over coordinate ``i`` (the
    product's) as coordinate ``j`` (α's) moves, with H the Hessian of the log density
    in (x_i, x_j), and the derivatives of the constrained α and κ = ln(C·ρ·cos φ)
    along them (compiled once per spec)."""
    dens = compiled_density(spec)

    def slope(x, data, i, j):
        def logp(u):
            return dens.logp(x.at[i].set(u[0]).at[j].set(u[1]), data)

        h = jax.hessian(logp)(jnp.stack([x[i], x[j]]))

        def alpha(xj):
            return dens.constrain_v(x.at[j].set(xj)[None], data)[SHEAR_PARAMETER][0]

        def kappa(xi):
            cons = dens.constrain_v(x.at[i].set(xi)[None], data)
            return sum(jnp.log(cons[k][0]) for k in spec.ridge)

        return -h[0, 1] / h[0, 0], jax.grad(alpha)(x[j]), jax.grad(kappa)(x[i])

    return jax.jit(slope)


def _sheared(spec: Spec, d, data: dict, x_map):
    """The data with the ridge's shear by α set at the MAP point ``x_map``, and
    ``x_map`` in the sheared coordinates: the same point and the same posterior
    (:func:`lrfcal.inference.model.sample_ridge`).

    The slope b = dκ/dα of the ridge at the MAP: the product coordinate t0 that
    maximises the log density as α moves has dt0/dα = -H_tα/(H_tt · dα/dx_α), from the
    Hessian H in the flat coordinates (x_α: α's unconstrained coordinate), and b is
    that times dκ/dt0. Along the line κ_MAP + b·(α − α_MAP) the rows' combination
    κ − 2αR̄ stays put to first order, so the sheared coordinate is what the rows pin
    and α moves along the ridge. Unchanged without a shear
    (:func:`lrfcal.inference.model.sheared`); b = 0 (no shear) where the slope is not
    finite. At the MAP the shear is 0, so the start point keeps its product coordinate;
    α's coordinate moves to the scale that the shear samples α on
    (:func:`lrfcal.inference.model.sample_shear_parameter`)."""
    if "ridge_shear" not in data:
        return data, x_map
    i_t = _flat_index(d, x_map, "ridge_t_log_product")
    i_a = _flat_index(d, x_map, SHEAR_COORDINATE)
    slope, dalpha, dkappa = (float(v) for v in _ridge_slope(spec)(x_map, data, i_t, i_a))
    b = slope * dkappa / dalpha if dalpha != 0 else 0.0
    b = b if np.isfinite(b) else 0.0
    cons = d.constrain_v(x_map[None], data)
    alpha = float(cons[SHEAR_PARAMETER][0])
    kappa = float(np.log(np.prod([float(cons[k][0]) for k in spec.ridge])))
    shear = [b, alpha, kappa]
    data = dict(data, ridge_shear=jnp.asarray(shear, x_map.dtype))
    return data, x_map.at[i_a].set(shear_coordinate(spec, alpha, shear))


def _reparameterised(spec: Spec, d, data: dict, x_map) -> tuple[dict, Any, dict]:
    """The data with every MAP-fitted change of coordinates of the ridge set (the noise
    scaling, :func:`_noise_scaled`; the shear, :func:`_sheared`), ``x_map`` in those
    coordinates, and what was fitted (``noise_power``, ``shear``) for the run's
    record. The same for a lone run and for every unit of a batch."""
    data, x = _noise_scaled(spec, d, data, x_map)
    data, x = _sheared(spec, d, data, x)
    info = {}
    if "ridge_noise" in data:
        info["noise_power"] = float(data["ridge_noise"][1])
    if "ridge_shear" in data:
        info["shear_dkappa_dalpha"] = float(data["ridge_shear"][0])
    return data, x, info


def _run_segments(segment, states, data, n_seg, chains, seg_len, progress, total) -> list:
    """Run the ``n_seg`` scan segments, advancing the progress bar after each."""
    bar = _progress_bar(progress, chains * total)
    recs = []
    try:
        for _ in range(n_seg):
            states, rec = segment(states, data)
            recs.append(rec)
            if bar is not None:
                jax.block_until_ready(rec[1])
                bar.set_description("NUTS (chains x steps)", refresh=False)
                bar.update(min(chains * seg_len, bar.total - bar.n))
    finally:
        if bar is not None:
            bar.close()
    return recs


def _collect(recs, d, data, chains: int, warmup: int, draws: int) -> tuple[dict, dict]:
    """The segments' records after warmup: constrained draws {site: (chain, draw, ...)}
    and the sampler statistics {field: (chain, draw)}."""
    total = warmup + draws
    rec = jax.tree.map(lambda *a: np.concatenate(a, axis=1)[:, warmup:total], *recs)
    z, diverging, energy, n_steps, accept, pot = rec
    flat_z = jax.tree.map(lambda a: a.reshape((chains * draws,) + a.shape[2:]), z)
    xs = jax.vmap(lambda zz: ravel_pytree(zz)[0])(flat_z)
    cons = d.constrain_v(xs, data)
    samples = {k: np.asarray(v).reshape((chains, draws) + v.shape[1:]) for k, v in cons.items()}
    stats = {
        "diverging": np.asarray(diverging),
        "energy": np.asarray(energy),
        "n_steps": np.asarray(n_steps),
        "acceptance_rate": np.asarray(accept),
        "lp": -np.asarray(pot),
    }
    return samples, stats


def _progress_bar(progress: bool, total: int):
    """A tqdm bar on stderr, or None: off when ``progress`` is False, and off when stderr
    is not a terminal (a log file or a pipe would get a carriage-return frame per
    segment), unless a notebook shows the bar as a widget."""
    if not progress:
        return None
    from tqdm.auto import tqdm
    from tqdm.autonotebook import tqdm as shown  # tqdm.auto's choice: widget or text
    from tqdm.std import tqdm as text_bar

    try:
        terminal = sys.stderr.isatty()
    except (AttributeError, OSError, ValueError):  # no stderr, or a closed one
        terminal = False
    if shown is text_bar and not terminal:
        return None
    return tqdm(total=total, desc="NUTS (compiling)", file=sys.stderr, leave=False)
