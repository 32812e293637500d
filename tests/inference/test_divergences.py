"""The ridge's noise scaling and shear (``sample_ridge``): exact changes of coordinates
of the same posterior, and NUTS without divergences on few rows, where the product and
sigma_obs form a funnel, and on trial rows with α free, where the rows pin κ − 2αR̄.

The funnel: with 4 point rows, sigma_obs ranges over a factor ~17 (1 % to 99 % quantile)
and the rows pin ln(C·ρ·cos φ) to a width proportional to it; at the MAP's sigma_obs
the leapfrog stability bound ε·sqrt(λ_max) < 2 (λ_max of the mass-scaled Hessian) fails
in the neck. Scaling the product coordinate by (σ/σ_ref)^g removes most of it.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DATA, MODELS
from jax.flatten_util import ravel_pytree
from numpyro import handlers

import lrfcal
from lrfcal.examples import load
from lrfcal.inference.model import (
    NOISE_SCALE_OFF,
    SHEAR_MARGIN,
    build_problem,
    model,
    shear_coordinate,
    sheared,
)
from lrfcal.inference.observations import load_observations
from lrfcal.inference.priors import load_priors, parse_priors
from lrfcal.inference.samplers.core import density
from lrfcal.inference.samplers.nuts import run_nuts

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"


#: Four point rows of the Kruapech LRF at two stated visibilities (α known, C, ρ, cos φ
#: and sigma_obs free under the default priors): made by hand, ranges a few percent
#: apart within each visibility, as a field day gives them.
FEW_ROWS = "max_range_m,visibility_km\n3400,20\n3300,20\n2500,5\n2400,5\n"


@pytest.fixture(scope="module")
def few_rows(tmp_path_factory):
    path = tmp_path_factory.mktemp("few") / "few.csv"
    path.write_text(FEW_ROWS)
    scene = lrfcal.load_scene(MODELS / "kruapech2010.toml")
    return build_problem(scene, load_observations(path))


NAMES = ("C", "rho", "cos_phi", "log_identified")


def _values(problem):
    """(z, noise) -> the model's parameter values at sites z (compiled)."""

    def values(z, noise):
        data = dict(problem.data, ridge_noise=noise)
        tr = handlers.trace(handlers.substitute(lambda: model(problem.spec, data), z))
        sites = tr.get_trace()
        return {n: sites[n]["value"] for n in NAMES}

    return jax.jit(values)


def test_noise_scaling_is_the_same_posterior(few_rows):
    """Identity: with noise (c, g, log σ_ref), the coordinate s gives the same parameters
    as t0 = c + s·(σ/σ_ref)^g does unscaled, and the log density differs by exactly the
    log-Jacobian g·(log σ - log σ_ref) of s -> t0."""
    p = few_rows
    assert p.spec.ridge and "ridge_noise" in p.data
    d = density(p.spec, p.data)
    values = _values(p)
    rng = np.random.default_rng(0)
    c, g, log_ref = 1.3, 0.7, np.log(0.05)
    for _ in range(3):
        x = jnp.asarray(rng.normal(size=d.x0.shape))
        z = d.unravel(x)
        sigma = float(jnp.exp(z["sigma_obs"]))
        t0 = c + float(z["ridge_t_log_product"]) * (sigma / 0.05) ** g
        z_off = dict(z, ridge_t_log_product=jnp.asarray(t0))
        on = dict(p.data, ridge_noise=jnp.asarray([c, g, log_ref]))
        off = dict(p.data, ridge_noise=jnp.asarray(NOISE_SCALE_OFF))
        x_off = ravel_pytree(z_off)[0]
        a = values({**z, "sigma_obs": sigma}, jnp.asarray([c, g, log_ref]))
        b = values({**z_off, "sigma_obs": sigma}, jnp.asarray(NOISE_SCALE_OFF))
        for name in NAMES:
            assert float(a[name]) == pytest.approx(float(b[name]), rel=1e-12)
        jac = g * (np.log(sigma) - log_ref)
        assert float(d.logp(x, on)) == pytest.approx(float(d.logp(x_off, off)) + jac, rel=1e-12)


@pytest.fixture(scope="module")
def problem_a():
    scene = lrfcal.load_scene(MODELS / "kruapech2010.toml")
    obs = load_observations(DATA / "ref_a_kruapech_visibility.csv")
    return build_problem(scene, obs, load_priors(MODELS / "kruapech2010_priors.toml"))


def test_no_divergences_on_reference_problem_a_over_ten_seeds(problem_a):
    """Reference problem (a) (24 rows, α per condition, its priors) has no funnel and no
    hard edge in the sampler's coordinates, so NUTS at its defaults (4 chains, 500 + 1000)
    must see no divergent transition at any seed: a divergence is the integrator's
    energy error above 1000 (numpyro), which a posterior whose curvature stays within
    the stability bound ε·sqrt(λ_max) < 2 of the leapfrog (Neal 2011, Handbook of MCMC,
    §5.2.3.4) never gives. Seeds 0-9."""
    counts = [
        int(run_nuts(problem_a, seed=s, progress=False).stats["diverging"].sum()) for s in range(10)
    ]
    assert counts == [0] * 10


@pytest.fixture(scope="module")
def problem_c_alpha_free():
    """Reference problem (c)'s trial rows (2.9-3.3 km) under the scene's default priors:
    α free, a scalar; the rows pin ln(C·ρ·cos φ) − 2αR̄ only."""
    ex = load("ref_c")
    return build_problem(ex.scene, ex.observations)


def test_the_shear_applies_to_a_ridge_with_one_free_alpha(
    problem_c_alpha_free, problem_a, few_rows
):
    """The shear needs the ridge and one scalar α: not α per condition (problem (a)),
    not a fixed α (the bundled priors of (c), the few rows' stated visibilities)."""
    ex = load("ref_c")
    assert sheared(problem_c_alpha_free.spec) and "ridge_shear" in problem_c_alpha_free.data
    for p in (problem_a, few_rows, build_problem(ex.scene, ex.observations, ex.priors)):
        assert not sheared(p.spec) and "ridge_shear" not in p.data


def _logit_interval(lo: float, hi: float, v: float) -> float:
    """The inverse of t -> lo + (hi - lo)·sigmoid(t), written out (finite lo, hi)."""
    u = (v - lo) / (hi - lo)
    return float(np.log(u) - np.log1p(-u))


def _softplus_inverse(v: float) -> float:
    return float(np.log(np.expm1(v)))


def test_the_shear_is_the_same_posterior(problem_c_alpha_free):
    """Identity: with shear (b, α_m, κ_m), the coordinates (s, y) give the same parameters
    as (t0, log α) do unsheared, with t0 = s + g(α), g(α) = T(κ_m + b(α − α_m)) − T(κ_m)
    (T the inverse of the product's interval map) and α = α_m·softplus(y); the log
    densities differ by exactly the log-Jacobians of α's two maps, log(α_m·sigmoid(y))
    against log α (the map (s, α) -> (t0, α) is triangular with unit diagonal:
    log-Jacobian 0). T and the maps are written out here from the priors' supports, not
    taken from the model."""
    p = problem_c_alpha_free
    lo = sum(np.log(p.spec.prior[k].support[0]) for k in p.spec.ridge)
    hi = sum(np.log(p.spec.prior[k].support[1]) for k in p.spec.ridge)
    assert np.isfinite(lo) and np.isfinite(hi)
    assert p.spec.prior["alpha_per_km"].support == (0.0, np.inf)
    d = density(p.spec, p.data)
    names = ("C", "rho", "cos_phi", "alpha_per_km", "log_identified")

    def values(z, shear):
        data = dict(p.data, ridge_shear=shear)
        tr = handlers.trace(handlers.substitute(lambda: model(p.spec, data), z))
        sites = tr.get_trace()
        return {n: sites[n]["value"] for n in names}

    values = jax.jit(values)
    rng = np.random.default_rng(1)
    b, alpha_m, kappa_m = 6.2, 0.15, -3.15
    on = jnp.asarray([b, alpha_m, kappa_m])
    off = jnp.zeros(3)
    for alpha in (0.04, 0.1, 0.2, 0.3):  # the posterior's range of α (1 % to 99 %)
        z = d.unravel(jnp.asarray(0.5 * rng.normal(size=d.x0.shape)))
        y = _softplus_inverse(alpha / alpha_m)
        z["ridge_t_alpha_per_km"] = jnp.asarray(y)
        line = float(np.clip(kappa_m + b * (alpha - alpha_m), lo, hi))
        assert lo + SHEAR_MARGIN * (hi - lo) < line < hi - SHEAR_MARGIN * (hi - lo)
        g = _logit_interval(lo, hi, line) - _logit_interval(lo, hi, kappa_m)
        z_off = dict(
            z,
            ridge_t_log_product=z["ridge_t_log_product"] + g,
            ridge_t_alpha_per_km=jnp.asarray(np.log(alpha)),
        )
        a, c = values(z, on), values(z_off, off)
        for n in names:
            assert float(a[n]) == pytest.approx(float(c[n]), rel=1e-11), n
        assert float(a["alpha_per_km"]) == pytest.approx(alpha, rel=1e-13)
        lp_on = float(d.logp(ravel_pytree(z)[0], dict(p.data, ridge_shear=on)))
        lp_off = float(d.logp(ravel_pytree(z_off)[0], dict(p.data, ridge_shear=off)))
        jac = np.log(alpha_m) - np.log1p(np.exp(-y)) - np.log(alpha)
        assert lp_on == pytest.approx(lp_off + jac, rel=1e-11)


def test_the_shear_removes_the_divergences_of_trial_rows_with_alpha_free(problem_c_alpha_free):
    """Reference problem (c) with α free: NUTS at its defaults (4 chains, 500 + 1000),
    seeds 0-9, with the shear fitted at the MAP against the same runs in the unsheared
    coordinates (the data without ``ridge_shear``). The peer is the unsheared sampler of
    the same posterior, run here: its curved ridge diverges (measured: 294 divergent
    transitions in 40 000 draws), the sheared coordinates with α on its softplus scale
    must not diverge at any seed (a divergence is an energy error above 1000, which a
    smooth density within the leapfrog's stability bound never gives)."""
    p = problem_c_alpha_free
    plain = dataclasses.replace(p, data={k: v for k, v in p.data.items() if k != "ridge_shear"})

    def counts(problem):
        return [
            int(run_nuts(problem, seed=s, progress=False).stats["diverging"].sum())
            for s in range(10)
        ]

    assert sum(counts(plain)) >= 50  # the curved ridge is there to straighten
    assert counts(p) == [0] * 10


def test_reference_c_with_alpha_free_passes_the_gate_at_its_defaults():
    """The command a user runs first on the trial rows, ``lrfcal calibrate
    models/kruapech2010.toml data/ref_c_kruapech_trials.csv`` with no priors (α free, the
    ridge sheared), at every default (seed 0): no divergent transition, and the gate
    passes. Its one divergence there ran into the end of the ridge at high α, where on
    log α the density falls as exp(exp(log α)); α's softplus scale
    (``sample_shear_parameter``) is what removed it."""
    dt = lrfcal.calibrate(
        lrfcal.load_scene(MODELS / "kruapech2010.toml"),
        DATA / "ref_c_kruapech_trials.csv",
        progress=False,
    )
    assert int(dt["sample_stats"]["diverging"].sum()) == 0
    gate = json.loads(dt.attrs["gate"])
    assert gate["passed"], gate["failures"]


@pytest.mark.parametrize("bounded", [False, True], ids=["half-line", "bounded"])
def test_the_shear_coordinate_of_alpha_is_the_inverse_of_its_map(problem_c_alpha_free, bounded):
    """``shear_coordinate`` inverts ``sample_shear_parameter``: on α's half-line support
    with the shear on (α = α_m·softplus(y)) and off (α = e^y), and on a bounded support
    (the prior's interval map at any shear)."""
    p = problem_c_alpha_free
    if bounded:
        ex = load("ref_c")
        table = {
            "C": {"dist": "uniform", "low": 0.01, "high": 1.0},
            "rho": {"dist": "truncnormal", "loc": 0.21, "scale": 0.05, "low": 0.01, "high": 1.0},
            "cos_phi": {"dist": "uniform", "low": 0.2, "high": 1.0},
            "alpha_per_km": {"dist": "uniform", "low": 0.01, "high": 2.0},
        }
        p = build_problem(ex.scene, ex.observations, parse_priors(table))
        assert sheared(p.spec) and p.spec.prior["alpha_per_km"].support == (0.01, 2.0)
    d = density(p.spec, p.data)
    for shear in ([6.2, 0.15, -3.15], [0.0, 0.0, 0.0]):
        for alpha in (0.02, 0.15, 0.6, 1.9):
            y = shear_coordinate(p.spec, alpha, shear)
            z = dict(d.unravel(d.x0), ridge_t_alpha_per_km=jnp.asarray(y))
            data = dict(p.data, ridge_shear=jnp.asarray(shear))
            tr = handlers.trace(handlers.substitute(model, z)).get_trace(p.spec, data)
            got = float(tr["alpha_per_km"]["value"])
            assert got == pytest.approx(alpha, rel=1e-13), (shear, alpha)
