"""ArviZ and CF conventions of the files a calibration and a forecast write.

* ``posterior`` holds the model's parameters (and the derived ``log_identified``), the
  sampler's ridge coordinates are in ``unconstrained_posterior``;
* ``constant_data`` is on the dimensions of ``observed_data``, group labels as strings;
* every variable and coordinate whose name carries a unit has a CF ``units`` attribute
  that UDUNITS-2 (the ``cf_units`` package) parses and converts to that unit;
* a file in the earlier layout (ridge coordinates in posterior, constant_data on one
  dimension ``obs`` with integer group codes) is converted on reading;
* the numpyro model has one observed site per row kind, so that
  ``arviz.from_numpyro`` on a user's own ``MCMC(NUTS(model))`` run has a pointwise
  log likelihood.

Expected parameter names come from the priors file (read with ``tomllib``), row labels
from the data file (read with ``csv``), likelihood values from scipy and mpmath.
"""

import csv
import re
import tomllib

import arviz as az
import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest
import scipy.stats
import xarray as xr
from conftest import DATA, MODELS

import lrfcal
from lrfcal.forecasting.output import write_forecast
from lrfcal.inference.model import IntervalCensoredNormal, build_problem, model, predict_rows
from lrfcal.inference.observations import load_observations
from lrfcal.inference.posterior import read_posterior, write_posterior
from lrfcal.inference.priors import load_priors

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

REF_A = DATA / "ref_a_kruapech_visibility.csv"
PRIORS = MODELS / "kruapech2010_priors.toml"
#: Name suffix -> the unit it states (UDUNITS spelling).
UNIT_SUFFIXES = {
    "_per_km": "km-1",
    "_km": "km",
    "_m": "m",
    "_W": "W",
    "_J": "J",
}
ROW_DIMS = ("point", "censored", "trial")


def _suffix_unit(name: str) -> str | None:
    for suffix, unit in UNIT_SUFFIXES.items():
        if name.endswith(suffix):
            return unit
    return None


def _csv_rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _walk(dt: xr.DataTree):
    """(group, name, variable) of every data variable and coordinate of every group."""
    for group in dt.children:
        ds = dt[group].to_dataset()
        for name, var in ds.variables.items():
            yield group, str(name), var


# ------------------------------------------------------------------ posterior group
def test_summary_lists_the_model_parameters_only(ref_posterior):
    priors = tomllib.loads(PRIORS.read_text())["priors"]
    expected = set(priors) | {"log_identified"}  # the derived ln(C·ρ·cos φ), documented
    summary = az.summary(ref_posterior)
    names = {re.sub(r"\[.*\]$", "", str(i)) for i in summary.index}
    assert names == expected, names
    assert not any(n.startswith("ridge_t_") for n in ref_posterior["posterior"].data_vars)
    inner = ref_posterior["unconstrained_posterior"]
    assert "ridge_t_log_product" in inner.data_vars
    # the ridge has one coordinate per component: the product and all but the pivot
    ridge = [v for v in inner.data_vars if str(v).startswith("ridge_t_")]
    assert len(ridge) == len({"C", "rho", "cos_phi"} & set(priors))


# ------------------------------------------------------------------ units
def test_every_unit_bearing_name_has_units_that_udunits_reads(ref_posterior_path):
    cf_units = pytest.importorskip("cf_units")
    dt = read_posterior(ref_posterior_path)
    checked = 0
    for group, name, var in _walk(dt):
        unit = _suffix_unit(name)
        if unit is None and name not in ("C", "rho", "cos_phi", "sigma_obs"):
            continue
        assert "units" in var.attrs, (group, name)
        assert var.attrs.get("long_name"), (group, name)
        got = cf_units.Unit(var.attrs["units"])  # raises on a string UDUNITS cannot parse
        if group == "log_likelihood":
            # named after the observed variable it scores (ArviZ pairs them): a log
            # density of ln R, dimensionless
            assert got == cf_units.Unit("1"), (group, name)
        elif unit is not None:
            assert got.is_convertible(cf_units.Unit(unit)), (group, name, got)
            assert got.convert(1.0, unit) == 1.0, (group, name, got)
        else:
            assert got == cf_units.Unit("1"), (group, name, got)
        checked += 1
    assert checked >= 12  # posterior, prior, observed, predictive, log likelihood


def test_forecast_file_has_cf_units(ref_posterior, tmp_path):
    cf_units = pytest.importorskip("cf_units")
    ds = lrfcal.forecast(
        ref_posterior,
        ranges_m=[1000.0, 2000.0],
        group={"condition": "haze"},
        max_draws=64,
        visibility_km=[5.0, 10.0],
    )
    path = write_forecast(ds, tmp_path / "f.nc")
    back = xr.open_dataset(path, engine="h5netcdf").load()
    for name, var in back.variables.items():
        unit = _suffix_unit(str(name))
        if unit is None:
            continue
        assert "units" in var.attrs, name
        got = cf_units.Unit(var.attrs["units"])
        assert got.convert(1.0, unit) == 1.0, (name, got)
    for name in ("max_range_quantiles", "p_detect", "quantile"):
        assert "units" in back[name].attrs, name
    assert back["status"].attrs["flag_meanings"].split()[0] == "success"


# ------------------------------------------------------------------ constant data
def test_constant_data_is_on_the_dimensions_of_observed_data(ref_posterior):
    od, const = ref_posterior["observed_data"], ref_posterior["constant_data"]
    assert const.data_vars
    assert set(const.dims) <= set(od.dims), (set(const.dims), set(od.dims))
    for dim in const.dims:
        np.testing.assert_array_equal(const[dim].values, od[dim].values)


def test_group_labels_are_strings(ref_posterior_path):
    dt = read_posterior(ref_posterior_path)
    rows = _csv_rows(REF_A)
    for group, name, var in _walk(dt):
        if name == "condition" or name.endswith("__condition"):
            assert all(isinstance(x, str) for x in var.values.tolist()), (group, name)
    got = [str(x) for x in dt["constant_data"]["point__condition"].values]
    assert got == [r["condition"] for r in rows if r["max_range_m"]]
    labels = list(dict.fromkeys(r["condition"] for r in rows))
    assert [str(x) for x in dt["posterior"]["condition"].values] == labels


# ------------------------------------------------------------------ earlier layout
def _earlier_layout(dt: xr.DataTree) -> xr.DataTree:
    """``dt`` as files were written before: ridge coordinates in posterior,
    constant_data on one dimension ``obs`` (``row_kind``, integer ``condition_code``),
    no CF attributes."""
    groups = {}
    for name in dt.children:
        ds = dt[name].to_dataset().copy()
        for var in ds.variables.values():
            var.attrs.pop("units", None)
            var.attrs.pop("long_name", None)
        groups[name] = ds
    inner = groups.pop("unconstrained_posterior")
    groups["posterior"] = groups["posterior"].merge(inner)
    labels = [str(x) for x in dt["posterior"]["condition"].values]
    cond = [str(x) for x in dt["constant_data"]["point__condition"].values]
    n = len(cond)
    groups["constant_data"] = xr.Dataset(
        {
            "row_kind": ("obs", np.zeros(n, np.int32)),
            "condition_code": ("obs", np.array([labels.index(c) for c in cond], np.int32)),
        },
        coords={"obs": np.arange(n)},
    )
    out = xr.DataTree.from_dict({"/": xr.Dataset(attrs=dict(dt.attrs)), **groups})
    return out


def test_a_file_in_the_earlier_layout_is_converted_on_reading(ref_posterior, tmp_path):
    old_path = write_posterior(_earlier_layout(ref_posterior), tmp_path / "old.nc")
    with xr.open_datatree(old_path, engine="h5netcdf") as raw:  # the file is the old layout
        assert "ridge_t_log_product" in raw["posterior"].data_vars
        assert raw["constant_data"]["condition_code"].dims == ("obs",)
    back = read_posterior(old_path)
    new = ref_posterior
    assert set(back["posterior"].data_vars) == set(new["posterior"].data_vars)
    for group in ("posterior", "unconstrained_posterior", "constant_data", "observed_data"):
        assert set(back[group].data_vars) == set(new[group].data_vars), group
        for v in new[group].data_vars:
            np.testing.assert_array_equal(back[group][v].values, new[group][v].values)
    assert back["posterior"]["alpha_per_km"].attrs["units"] == "km-1"
    assert back["constant_data"]["point__condition"].dims == ("point",)


# ------------------------------------------------------------------ the numpyro model
def test_from_numpyro_on_a_users_mcmc_run_has_a_pointwise_log_likelihood(ref_scene):
    from numpyro.infer import MCMC, NUTS

    obs = load_observations(REF_A)
    problem = build_problem(ref_scene, obs, load_priors(PRIORS))
    mcmc = MCMC(NUTS(model), num_warmup=20, num_samples=10, num_chains=1, progress_bar=False)
    mcmc.run(jax.random.PRNGKey(0), problem.spec, problem.data)
    idata = az.from_numpyro(mcmc, log_likelihood=True)
    assert "log_likelihood" in idata.children
    ll = idata["log_likelihood"]["point_obs"]
    assert ll.dims == ("chain", "draw", "point") and ll.sizes["point"] == obs.n
    # each entry is the Normal log density of ln R_obs about ln R_max (scipy)
    draws = mcmc.get_samples()
    for s in (0, 9):
        one = {k: v[s] for k, v in draws.items()}
        u = np.asarray(predict_rows(problem.spec, problem.data, one)["point"])
        want = scipy.stats.norm.logpdf(np.log(obs.max_range_m), u, float(one["sigma_obs"]))
        np.testing.assert_allclose(ll.values[0, s], want, rtol=1e-12)


def _mixed_csv(path) -> None:
    """Two rows of each kind (point, censored, trial), conditions clear and haze."""
    head = ["max_range_m", "range_lo_m", "range_hi_m", "range_m", "shots", "detections"]
    rows = [
        ["3400", "", "", "", "", "", "clear"],
        ["", "3000", "3250", "", "", "", "haze"],
        ["", "", "", "3000", "40", "30", "clear"],
        ["", "", "", "4000", "40", "5", "haze"],
        ["2600", "", "", "", "", "", "haze"],
        ["", "2750", "3000", "", "", "", "clear"],
    ]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*head, "condition"])
        w.writerows(rows)


def test_every_row_kind_is_an_observed_site(ref_scene, tmp_path):
    from numpyro.infer import log_likelihood

    _mixed_csv(tmp_path / "mixed.csv")
    obs = load_observations(tmp_path / "mixed.csv")
    problem = build_problem(ref_scene, obs, load_priors(PRIORS))
    spec, data = problem.spec, problem.data
    one = {
        "C": jnp.asarray(0.3),
        "rho": jnp.asarray(0.21),
        "cos_phi": jnp.asarray(0.5),
        "alpha_per_km": jnp.asarray([0.06, 0.22]),
        "sigma_obs": jnp.asarray(0.05),
    }
    # the sites at fixed parameters: the ridge coordinates that give them are not needed,
    # the rows' terms depend on the parameters only
    ll = log_likelihood(lambda: model(spec, data, ridge=False), one, batch_ndims=0)
    assert {"point_obs", "censored_obs", "trial_obs"} <= set(ll)
    pred = predict_rows(spec, data, one)
    sig = 0.05
    y = np.log(obs.max_range_m[obs.kind == 0])
    np.testing.assert_allclose(
        ll["point_obs"], scipy.stats.norm.logpdf(y, np.asarray(pred["point"]), sig), rtol=1e-12
    )
    lo, hi = obs.range_lo_m[obs.kind == 1], obs.range_hi_m[obs.kind == 1]
    with mp.workdps(34):
        want = [
            float(mp.log(mp.ncdf((mp.log(b) - u) / sig) - mp.ncdf((mp.log(a) - u) / sig)))
            for a, b, u in zip(lo, hi, np.asarray(pred["censored"]).tolist(), strict=True)
        ]
    np.testing.assert_allclose(ll["censored_obs"], want, rtol=1e-10)
    tr = obs.kind == 2
    want = scipy.stats.binom.logpmf(obs.detections[tr], obs.shots[tr], np.asarray(pred["trial"]))
    np.testing.assert_allclose(ll["trial_obs"], want, rtol=1e-10)


@pytest.mark.parametrize(
    "lo, hi",
    [(-0.3, 1.2), (10.0, 11.0), (-40.0, -39.5), (3.0, 3.0001)],
)
def test_interval_censored_normal_against_mpmath(lo, hi):
    """log(Φ(hi) - Φ(lo)), also far in a tail, where numpyro's
    IntervalCensoredDistribution (F(hi) - F(lo) in float64) gives -inf at (10, 11)."""
    with mp.workdps(34):
        want = float(mp.log(mp.ncdf(hi) - mp.ncdf(lo)))
    got = IntervalCensoredNormal(jnp.zeros(1), 1.0).log_prob(jnp.asarray([[lo, hi]]))
    assert float(got[0]) == pytest.approx(want, rel=1e-13)


# ------------------------------------------------------------------ groups as arviz makes them
@pytest.mark.parametrize(
    "group", ["posterior", "sample_stats", "log_likelihood", "observed_data", "constant_data"]
)
def test_groups_are_built_as_arviz_from_dict_builds_them(group):
    """posterior._dataset (plain variables, no DataArray per variable) gives the dataset
    of arviz_base.dict_to_dataset, the function az.from_dict calls per group (the peer):
    named and unnamed dimensions, given and default coordinates, the log likelihood's
    event dimensions skipped where a coordinate's length disagrees, the attributes."""
    import arviz_base

    from lrfcal.inference.posterior import _dataset

    rng = np.random.default_rng(0)
    sample = () if "data" in group else (2, 5)
    values = {
        "a": rng.normal(size=(*sample,)) if sample else rng.normal(size=3),
        "b": rng.normal(size=(*sample, 3)),
        "c": rng.normal(size=(*sample, 4, 2)),
    }
    if group == "log_likelihood":  # a trailing event axis of length 1, not "extra"'s 2
        values["d"] = rng.normal(size=(*sample, 4, 1))
    dims = {"b": ["condition"], "c": ["point"], "d": ["point", "extra"]}
    coords = {"condition": ["clear", "haze", "mist"], "point": [0, 2, 5, 7], "extra": [0, 1]}
    want = arviz_base.dict_to_dataset(
        values,
        coords=coords,
        dims=dims,
        sample_dims=[] if "data" in group else None,
        skip_event_dims="log_likelihood" in group,
        check_conventions=False,
    )
    got = _dataset(group, values, dims, coords)
    for ds in (want, got):
        ds.attrs.pop("created_at")
    xr.testing.assert_identical(got, want)
    assert all(list(got[v].dims) == list(want[v].dims) for v in want.variables)
