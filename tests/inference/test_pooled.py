"""The pooled fleet model: a partially pooled C per unit beside one ρ and cos φ, sampled
through each unit's log product (``sample_pooled_ridge``), with a mass matrix whose
size grows linearly in the units (``dense_mass="auto"``: dense up to
``DENSE_MASS_MAX_DIM`` coordinates, then a dense block over the scalar sites and a
diagonal over the per-unit ones).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MODELS
from scipy import stats

import lrfcal
from lrfcal.errors import CalibrationError
from lrfcal.inference.model import (
    Spec,
    build_problem,
    pooled_coordinate,
    pooled_ridge,
    pooled_ridge_reference,
    sample_pooled_ridge,
)
from lrfcal.inference.priors import parse_priors
from lrfcal.inference.samplers.core import density
from lrfcal.inference.samplers.nuts import DENSE_MASS_MAX_DIM, mass_structure
from lrfcal.inference.simulate import simulate, write_csv_atomic

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

SCENE = MODELS / "kruapech2010.toml"
TRUTH = {"C": 0.3, "rho": 0.21, "cos_phi": 0.5}
C_LO, C_HI = 0.01, 1.0
RHO_LOC, RHO_SCALE, RHO_LO, RHO_HI = 0.21, 0.03, 0.01, 1.0
COS_LO, COS_HI = 0.2, 1.0


def fleet_priors(scale: float = 0.5):
    return parse_priors(
        {
            "C": {
                "dist": "uniform",
                "low": C_LO,
                "high": C_HI,
                "per": "unit",
                "pool": "partial",
                "pool_scale": scale,
            },
            "rho": {
                "dist": "truncnormal",
                "loc": RHO_LOC,
                "scale": RHO_SCALE,
                "low": RHO_LO,
                "high": RHO_HI,
            },
            "cos_phi": {"dist": "uniform", "low": COS_LO, "high": COS_HI},
            "sigma_obs": {"dist": "halfnormal", "scale": 0.2},
        }
    )


def _logit(c):
    return np.log(c - C_LO) - np.log(C_HI - c)


def test_pooled_ridge_density_is_exact():
    """The map (w, t0, t_rho) -> (C_u, rho, cos_phi) and its factor: the factor equals
    log|det J| of the map (numerical Jacobian) plus the prior log densities (scipy):
    logit(C_u) ~ Normal(logit(C_pop), tau) with the change of variables to C_u, and the
    truncated normal and uniform priors of rho and cos_phi."""
    from numpyro import handlers

    priors = fleet_priors()
    labels = ("a", "b", "c")
    spec = Spec(
        tuple(sorted(priors.items())),
        (("unit", labels),),
        (3, 0, 0),
        (),
        ridge=("rho", "cos_phi"),
    )
    assert pooled_ridge(spec) == "C" and pooled_coordinate(spec, "C") == "C_w"
    pop, tau = 0.35, 0.4
    x = jnp.asarray([0.1, -0.2, 0.25, 0.3, -0.4])  # C_w (3), t0, t_rho

    def trace(x):
        values = {
            "C_pop": pop,
            "C_tau": tau,
            "C_w": x[:3],
            "ridge_t_log_product": x[3],
            "ridge_t_rho": x[4],
        }
        return handlers.trace(
            handlers.substitute(lambda: sample_pooled_ridge(spec), values)
        ).get_trace()

    def comps(x):
        tr = trace(x)
        return jnp.concatenate(
            [tr["C"]["value"], jnp.stack([tr["rho"]["value"], tr["cos_phi"]["value"]])]
        )

    comps = jax.jit(comps)
    out = np.asarray(comps(x))
    c, rho, cos = out[:3], out[3], out[4]
    assert np.all((C_LO < c) & (c < C_HI)) and RHO_LO < rho < RHO_HI and COS_LO < cos < COS_HI
    # each unit's log product is its coordinate plus the fixed offset
    np.testing.assert_allclose(
        np.log(c * rho * cos), np.asarray(x[:3]) + pooled_ridge_reference(spec), rtol=1e-12
    )
    log_det = float(jnp.linalg.slogdet(jax.jacfwd(comps)(x))[1])
    a, b = (RHO_LO - RHO_LOC) / RHO_SCALE, (RHO_HI - RHO_LOC) / RHO_SCALE
    slope = 1 / (c - C_LO) + 1 / (C_HI - c)  # d logit(C)/dC
    log_prior = (
        np.sum(stats.norm.logpdf(_logit(c), _logit(pop), tau) + np.log(slope))
        + stats.truncnorm.logpdf(rho, a, b, RHO_LOC, RHO_SCALE)
        + stats.uniform.logpdf(cos, COS_LO, COS_HI - COS_LO)
    )
    factor = float(trace(x)["ridge_prior"]["fn"].log_factor)
    assert factor == pytest.approx(log_det + log_prior, rel=1e-9)


def _fleet_observations(tmp_path, units: int, rows_per_unit: int, seed: int = 0):
    """``units`` units of ``rows_per_unit`` simulated rows; each unit's C drawn from a
    logit-normal population (centre 0.3, scale 0.3 on the logit scale)."""
    scene = lrfcal.load_scene(SCENE)
    rng = np.random.default_rng(seed)
    y = _logit(0.3) + 0.3 * rng.standard_normal(units)
    c_true = C_LO + (C_HI - C_LO) / (1 + np.exp(-y))
    rows = []
    for u, c in enumerate(c_true):
        unit_rows, _ = simulate(scene, rows_per_unit, seed=seed * 1000 + u, truth=TRUTH | {"C": c})
        rows += [r | {"unit": f"u{u:03d}"} for r in unit_rows]
    path = tmp_path / f"fleet{units}.csv"
    write_csv_atomic(rows, path)
    return scene, lrfcal.load_observations(path), c_true


def _unit_rows(units: int):
    """One point row per unit (the structure only: the values play no part)."""
    import pandas as pd

    return lrfcal.load_observations(
        pd.DataFrame(
            {"max_range_m": 3000.0 + np.arange(units), "unit": [f"u{u}" for u in range(units)]}
        )
    )


def test_mass_matrix_is_dense_for_few_units_and_a_block_for_many():
    """``dense_mass="auto"``: one dense matrix at 10 units (15 coordinates), a dense block
    over the scalar sites and a diagonal over the units' ``C_w`` above
    DENSE_MASS_MAX_DIM coordinates, and numpyro's inverse mass matrix has that
    structure (a vector of one entry per unit for ``C_w``)."""
    scene = lrfcal.load_scene(SCENE)
    problem = build_problem(scene, _unit_rows(DENSE_MASS_MAX_DIM + 1), fleet_priors())
    d = density(problem.spec, problem.data)
    n = d.x0.shape[0]
    assert n == DENSE_MASS_MAX_DIM + 6  # C_w per unit; C_pop, C_tau, t0, t_rho, sigma_obs
    scalars = ("C_pop", "C_tau", "ridge_t_log_product", "ridge_t_rho", "sigma_obs")
    assert mass_structure(d, "auto") == ("block", (scalars,))
    assert mass_structure(d, True) == ("dense", True)
    assert mass_structure(d, "diagonal") == ("diagonal", False)

    from numpyro.infer.hmc import hmc
    from numpyro.infer.util import potential_energy

    from lrfcal.inference.model import model

    init_kernel, _ = hmc(
        potential_fn_gen=lambda data: (
            lambda z: potential_energy(lambda dd: model(problem.spec, dd), (data,), {}, z)
        ),
        algo="NUTS",
    )

    def init(x0, data):
        return init_kernel(
            d.unravel(x0),
            10,
            dense_mass=list(mass_structure(d, "auto")[1]),
            model_args=(data,),
            rng_key=jax.random.PRNGKey(0),
        ).adapt_state.inverse_mass_matrix

    inv = jax.eval_shape(init, d.x0, problem.data)
    assert inv[scalars].shape == (5, 5)
    assert inv[("C_w",)].shape == (DENSE_MASS_MAX_DIM + 1,)

    problem = build_problem(scene, _unit_rows(10), fleet_priors())
    assert mass_structure(density(problem.spec, problem.data), "auto") == ("dense", True)


def test_pooled_offsets_turn_the_group_log_products_off():
    """``pooled="offsets"``: the non-centred offsets ``C_z`` (one per unit) in place of
    ``C_w``; a value outside POOLED_COORDINATES is a one-line error."""
    scene, obs = lrfcal.load_scene(SCENE), _unit_rows(3)
    problem = build_problem(scene, obs, fleet_priors(), pooled="offsets")
    assert pooled_ridge(problem.spec) is None
    assert pooled_coordinate(problem.spec, "C") == "C_z"
    sites = density(problem.spec, problem.data).unravel(jnp.zeros(8))
    assert sites["C_z"].shape == (3,) and "C_w" not in sites
    with pytest.raises(CalibrationError, match="pooled must be one of auto, offsets"):
        build_problem(scene, obs, fleet_priors(), pooled="centred")


def test_pooled_posterior_recovers_the_simulated_fleet(tmp_path):
    """40 units of 6 rows from a known population: the gate passes, the units' log
    products log(C_u·ρ·cos φ) (what the rows identify) fall in their 90 % intervals for
    at least 30 of 40 units (binomial(40, 0.9): P(X < 30) = 0.0015, scipy), and the
    population centre and scale (truth: C 0.3, 0.3 on the logit scale) in their 99 %
    intervals; the tree records the block mass matrix and the coordinate."""
    import json

    scene, obs, c_true = _fleet_observations(tmp_path, 40, 6, seed=3)
    dt = lrfcal.calibrate(
        scene, obs, fleet_priors(), chains=4, warmup=300, draws=1000, seed=0, progress=False
    )
    assert json.loads(dt.attrs["gate"])["passed"], dt.attrs["gate"]
    settings = json.loads(dt.attrs["sampler_settings"])
    assert settings["mass_matrix"] == "block"
    assert json.loads(dt.attrs["pooled_parameterisation"]) == {"C": "group log product (C_w)"}
    assert "C_w" in dt["unconstrained_posterior"] and "C_w" not in dt["posterior"]
    post = dt["posterior"]
    ident = post["log_identified"].values.reshape(-1, 40)
    lo, hi = np.quantile(ident, [0.05, 0.95], axis=0)
    truth = np.log(c_true * TRUTH["rho"] * TRUTH["cos_phi"])
    assert stats.binom.cdf(29, 40, 0.9) < 0.002
    assert np.sum((lo < truth) & (truth < hi)) >= 30
    for name, value in (("C_pop", 0.3), ("C_tau", 0.3)):
        q = np.quantile(post[name].values, [0.005, 0.995])
        assert q[0] < value < q[1], (name, q)
