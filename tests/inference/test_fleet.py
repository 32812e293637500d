"""Fleets: rows padded to bucket sizes (one compiled program for nearby row counts, the
padded rows in no group and adding nothing to the log density) and calibrate_many
(units batched through one program, a bad unit reported, in-process or on a dask
cluster with the same numbers).

Compilations are counted with JAX's monitoring events, as in test_model.py.
"""

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import DATA, MODELS

import lrfcal
from lrfcal.errors import LrfcalError, ObservationError
from lrfcal.inference.calibrate import calibrate
from lrfcal.inference.fleet import SUMMARY_COLUMNS, calibrate_many, default_batch, fleet_summary
from lrfcal.inference.model import BUCKET_MIN, bucket_size, build_problem, noise_scaled
from lrfcal.inference.observations import load_observations, split_observations
from lrfcal.inference.pointwise import pointwise
from lrfcal.inference.posterior import read_posterior, write_posterior
from lrfcal.inference.samplers.core import density, find_map
from lrfcal.inference.samplers.nuts import run_nuts, run_nuts_batch

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

SCENE = MODELS / "kruapech2010.toml"
PRIORS = MODELS / "kruapech2010_priors.toml"
REF_A = DATA / "ref_a_kruapech_visibility.csv"
TINY = {"chains": 2, "warmup": 60, "draws": 60, "progress": False}


@pytest.fixture(scope="module")
def ref():
    return lrfcal.load_scene(SCENE), lrfcal.load_priors(PRIORS)


def unit_rows(n: int, unit: str | None = None) -> pd.DataFrame:
    """``n`` rows of reference problem (a) (its 24 rows, then again), each range scaled
    by its own lognormal factor (seed ``n``): a unit of ``n`` rows."""
    base = pd.read_csv(REF_A, comment="#")
    rng = np.random.default_rng(n)
    df = pd.concat([base, base], ignore_index=True).iloc[:n].copy()
    df["max_range_m"] = (df["max_range_m"] * np.exp(0.03 * rng.standard_normal(n))).round(2)
    if unit is not None:
        df.insert(0, "unit", unit)
    return df


# ------------------------------------------------------------------ buckets
def test_bucket_sizes_are_two_per_octave():
    assert [bucket_size(n) for n in (0, 1, BUCKET_MIN)] == [0, BUCKET_MIN, BUCKET_MIN]
    assert {bucket_size(n) for n in range(25, 33)} == {32}  # 27, 30, 31: one program
    assert [bucket_size(n) for n in (9, 12, 13, 16, 17, 24, 33, 48, 49)] == [
        12, 12, 16, 16, 24, 24, 48, 48, 64,
    ]  # fmt: skip
    for n in range(BUCKET_MIN + 1, 5000):
        b = bucket_size(n)
        assert n <= b <= 1.5 * n  # at most 1.5x the rows (just above a power of two)
        assert b in (2 ** (b.bit_length() - 1), 3 * 2 ** (b.bit_length() - 2))


def test_padded_density_and_rows_are_the_unpadded_ones(ref):
    """Same log density and gradient as the unpadded problem (an exact identity: the
    padded rows add 0), and per-row groups of the real rows only."""
    scene, priors = ref
    obs = load_observations(unit_rows(27))
    pp = build_problem(scene, obs, priors, pad_rows=True)
    pu = build_problem(scene, obs, priors, pad_rows=False)
    assert pp.spec.counts == (32, 0, 0) and pu.spec.counts == (27, 0, 0)
    dp, du = density(pp.spec, pp.data), density(pu.spec, pu.data)
    x = jax.numpy.asarray(find_map(pu.spec, pu.data)["x_map"])
    xs = x + 0.05 * jax.random.normal(jax.random.PRNGKey(1), (16, *x.shape))
    np.testing.assert_allclose(dp.logp_v(xs, pp.data), du.logp_v(xs, pu.data), rtol=1e-13)
    grad = lambda d, data: jax.vmap(jax.grad(lambda z: d.logp(z, data)))(xs)  # noqa: E731
    np.testing.assert_allclose(grad(dp, pp.data), grad(du, pu.data), rtol=1e-11, atol=1e-11)
    draws = {k: v for k, v in du.constrain_v(xs, pu.data).items() if k in (*pu.free, "sigma_obs")}
    pred_p, ll_p = pointwise(pp, draws)
    pred_u, ll_u = pointwise(pu, draws)
    assert ll_p["point"].shape == (16, 27)
    np.testing.assert_allclose(ll_p["point"], ll_u["point"], rtol=1e-13)
    np.testing.assert_allclose(pred_p["point"], pred_u["point"], rtol=1e-13)


def test_27_30_and_31_rows_compile_once(ref, compiles, tmp_path):
    """After the 27-row fit, the 30- and 31-row fits build no XLA program; each tree and
    file holds its own rows and no padded one."""
    scene, priors = ref
    calibrate(scene, unit_rows(27), priors, seed=0, **TINY)
    for n in (30, 31):
        with compiles as c:
            dt = calibrate(scene, unit_rows(n), priors, seed=0, **TINY)
        assert c.n == 0, f"{c.n} XLA compilations for {n} rows after 27"
        back = read_posterior(write_posterior(dt, tmp_path / f"{n}.nc"))
        for group in ("observed_data", "log_likelihood", "posterior_predictive", "constant_data"):
            assert back[group].sizes["point"] == n, group
        assert back["prior_predictive"].sizes["point"] == n
        np.testing.assert_array_equal(back["observed_data"]["point"].values, np.arange(n))


def test_padded_map_fit_is_the_unpadded_one(ref):
    """The MAP of the padded and the unpadded problem agree to the search's tolerance:
    BFGS stops at rtol = atol = 1e-10 of the log density, which pins the optimum to
    about sqrt(1e-10) = 1e-5 relative."""
    scene, priors = ref
    kw = {"sampler": "map", "laplace_draws": 0, "progress": False, "prior_draws": 100}
    a = calibrate(scene, unit_rows(27), priors, seed=0, **kw)
    b = calibrate(scene, unit_rows(27), priors, seed=0, pad_rows=False, **kw)
    for v in ("C", "log_identified", "sigma_obs", "alpha_per_km"):
        np.testing.assert_allclose(a["posterior"][v], b["posterior"][v], rtol=1e-5)
    np.testing.assert_allclose(
        a["log_likelihood"]["max_range_m"], b["log_likelihood"]["max_range_m"], rtol=1e-4
    )


@pytest.mark.slow  # an unpadded NUTS program of its own (~30 s to compile)
def test_padded_nuts_posterior_is_the_unpadded_one_within_mcse(ref):
    """The same posterior by NUTS, padded and unpadded, same seed: every posterior mean
    within 4.5 combined Monte Carlo standard errors (az.mcse).

    Not draw for draw: the two log densities are equal only to 1 ulp (XLA sums 27 and 32
    values in different orders; the gradient of a batch of chains is bit-identical, that
    of one point not always), and the step-size search of the warmup, near the
    leapfrog's stability limit, turns 1 ulp into different chains."""
    import arviz as az

    scene, priors = ref
    kw = {"chains": 4, "warmup": 300, "draws": 300, "progress": False}
    fits = [
        calibrate(scene, unit_rows(27), priors, seed=0, pad_rows=p, **kw) for p in (True, False)
    ]
    stats = []
    for dt in fits:
        ds = dt["posterior"].to_dataset()[["log_identified", "alpha_per_km", "sigma_obs"]]
        stats.append((ds.mean(("chain", "draw")), az.mcse(ds, method="mean")))
    (ma, sa), (mb, sb) = stats
    for v in ma.data_vars:
        z = np.abs(ma[v].values - mb[v].values) / np.hypot(sa[v].values, sb[v].values)
        assert np.all(z < 4.5), (v, ma[v].values, mb[v].values, z)


# ------------------------------------------------------------------ splitting by unit
def test_split_observations_keeps_file_rows_and_isolates_a_bad_unit(tmp_path):
    df = pd.concat([unit_rows(9, "a"), unit_rows(10, "b")], ignore_index=True)
    df.loc[12, "max_range_m"] = -1.0  # unit b's 4th row, file row 14
    path = tmp_path / "fleet.csv"
    df.to_csv(path, index=False)
    units = split_observations(path, by="unit")
    assert list(units) == ["a", "b"]
    assert units["a"].n == 9 and "unit" not in units["a"].groups
    assert isinstance(units["b"], ObservationError)
    assert str(units["b"]).startswith(f"{path}: row 14, column 'max_range_m'")
    with pytest.raises(ObservationError, match="no column 'unit'"):
        split_observations(REF_A, by="unit")


# ------------------------------------------------------------------ calibrate_many
@pytest.mark.parametrize("batch_size", [None, 3])
def test_calibrate_many_is_each_unit_alone_and_reports_a_bad_unit(ref, batch_size):
    """Three units of one bucket, one at a time (the default on a CPU) or as one vmapped
    batch; each posterior is the one its own calibrate call gives (same seed: bit for
    bit alone, to round-off in a batch), and a unit with a bad row gets its error."""
    scene, priors = ref
    bad = unit_rows(28)
    bad.loc[3, "max_range_m"] = -5.0
    units = {"u27": unit_rows(27), "u30": unit_rows(30), "u31": unit_rows(31), "bad": bad}
    res = calibrate_many(scene, units, priors, seed=0, batch_size=batch_size, **TINY)
    assert list(res) == ["u27", "u30", "u31", "bad"]
    assert isinstance(res["bad"], LrfcalError)
    alone = calibrate(scene, units["u30"], priors, seed=0, **TINY)
    for v in ("C", "log_identified", "sigma_obs"):
        got, want = res["u30"]["posterior"][v], alone["posterior"][v]
        if batch_size is None:
            assert default_batch() == 1  # the tests run on the CPU
            np.testing.assert_array_equal(got, want)
        else:
            np.testing.assert_allclose(got, want, rtol=1e-9)
    assert res["u30"]["log_likelihood"].sizes["point"] == 30
    rows = fleet_summary(res)
    assert [r["unit"] for r in rows] == list(units) and set(rows[0]) == set(SUMMARY_COLUMNS)
    assert rows[3]["error"] == (
        "DataFrame: row 5, column 'max_range_m': range must be positive, got -5.0"
    )
    assert rows[3]["C_median"] == "" and rows[1]["error"] == ""
    c = alone["posterior"]["C"].values.ravel()
    np.testing.assert_allclose(
        [rows[1]["C_q05"], rows[1]["C_median"], rows[1]["C_q95"]],
        np.quantile(c, [0.05, 0.5, 0.95]),
        rtol=1e-9,
    )
    assert rows[1]["n_rows"] == 30 and rows[1]["gate"].split(":")[0] in ("passed", "failed")


def test_noise_scaled_units_get_their_own_noise_scaling_in_a_batch():
    """Units whose free parameters are the ridge and sigma_obs only (α from the stated
    visibility, default priors) take the ridge's noise scaling, fitted at each unit's
    own MAP point: in a batch the same power as in a run of their own. (The draws are
    not compared: the vmapped MAP search ends within its tolerance of the single one,
    about 1e-9 apart here, and NUTS trajectories amplify any such difference.)"""
    scene = lrfcal.load_scene(SCENE)
    problems = []
    for ranges in ([3400.0, 3300.0, 2500.0, 2400.0], [3200.0, 3350.0, 2450.0, 2600.0]):
        df = pd.DataFrame({"max_range_m": ranges, "visibility_km": [20.0, 20.0, 5.0, 5.0]})
        problems.append(build_problem(scene, load_observations(df)))
    assert noise_scaled(problems[0].spec) and problems[0].spec == problems[1].spec
    kw = {"chains": 2, "warmup": 20, "draws": 20, "seed": 1}
    batch = run_nuts_batch(problems, **kw)
    for problem, res in zip(problems, batch, strict=True):
        alone = run_nuts(problem, **kw).extra["map"]["noise_power"]
        assert 0 < alone <= 1
        np.testing.assert_allclose(res.extra["map"]["noise_power"], alone, rtol=1e-6)


def test_sheared_units_get_their_own_shear_in_a_batch():
    """Units of trial rows with α free (reference problem (c)'s rows and a copy with other
    counts, the scene's default priors) take the ridge's shear by α, fitted at each
    unit's own MAP point: in a batch the same slope dκ/dα as in a run of their own
    (draws not compared, as for the noise scaling above)."""
    from lrfcal.examples import load
    from lrfcal.inference.model import sheared

    ex = load("ref_c")
    table = pd.read_csv(ex.paths["data"], comment="#")
    other = table.assign(detections=np.maximum(table["detections"] - 2, 0))
    problems = [
        build_problem(ex.scene, load_observations(df), pad_rows=True) for df in (table, other)
    ]
    assert sheared(problems[0].spec) and problems[0].spec == problems[1].spec
    kw = {"chains": 2, "warmup": 20, "draws": 20, "seed": 1}
    batch = run_nuts_batch(problems, **kw)
    for problem, res in zip(problems, batch, strict=True):
        alone = run_nuts(problem, **kw).extra["map"]["shear_dkappa_dalpha"]
        # ln G falls by 2R per unit of α at range R, so the rows (2.9-3.3 km) pin
        # κ − 2αR̄ and dκ/dα ≤ 2·3.3 km (the priors' curvature in κ only lowers it)
        assert 0 < alone <= 2 * table["range_m"].max() / 1e3
        np.testing.assert_allclose(res.extra["map"]["shear_dkappa_dalpha"], alone, rtol=1e-6)


def test_a_dask_cluster_gives_the_in_process_numbers(ref):
    """The same batches on a 2-worker LocalCluster: the same numbers as in-process."""
    pytest.importorskip("distributed")
    scene, priors = ref
    units = {f"u{n}": unit_rows(n) for n in (27, 30, 31, 20)}
    here = calibrate_many(scene, units, priors, seed=3, batch_size=2, **TINY)
    there = calibrate_many(scene, units, priors, seed=3, batch_size=2, workers=2, **TINY)
    assert list(there) == list(units)
    for u in units:
        for v in ("C", "log_identified", "sigma_obs"):
            np.testing.assert_array_equal(there[u]["posterior"][v], here[u]["posterior"][v])
