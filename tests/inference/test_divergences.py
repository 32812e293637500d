"""The ridge's noise scaling (``sample_ridge``): an exact change of coordinates of the
same posterior, and NUTS without divergences on few rows, where the product and
sigma_obs form a funnel.

The funnel: with 4 point rows, sigma_obs ranges over a factor ~17 (1 % to 99 % quantile)
and the rows pin ln(C·ρ·cos φ) to a width proportional to it; at the MAP's sigma_obs
the leapfrog stability bound ε·sqrt(λ_max) < 2 (λ_max of the mass-scaled Hessian) fails
in the neck. Scaling the product coordinate by (σ/σ_ref)^g removes most of it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DATA, MODELS
from jax.flatten_util import ravel_pytree
from numpyro import handlers

import lrfcal
from lrfcal.inference.model import NOISE_SCALE_OFF, build_problem, model
from lrfcal.inference.observations import load_observations
from lrfcal.inference.priors import load_priors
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
