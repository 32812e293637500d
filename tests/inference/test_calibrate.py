"""Calibration end to end: recovery on reference problem (a), NUTS vs emcee vs MAP,
reproducibility, the DataTree contract and its netCDF round trip, a bounded number of
traces, the signal-space likelihood, censored-only and trial-only data.

Cost: every ``calibrate`` call traces and compiles its own programs, so the runs are
module fixtures shared by the tests, at small settings, and the XLA executables are
shared between identical programs through a per-session persistent compilation cache.
"""

import hashlib
import json
import os

import arviz as az
import h5py
import numpy as np
import pytest
from conftest import DATA, MODELS

import lrfcal
import lrfcal.inference.pointwise as pointwise
import lrfcal.inference.samplers.core as samplers
from lrfcal.inference.calibrate import calibrate
from lrfcal.inference.model import build_problem
from lrfcal.inference.observations import load_observations
from lrfcal.inference.posterior import read_posterior, write_posterior
from lrfcal.inference.priors import load_priors
from lrfcal.inference.samplers.core import run_map
from lrfcal.inference.simulate import simulate, write_csv_atomic

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

REF_A = DATA / "ref_a_kruapech_visibility.csv"
SCENE = MODELS / "kruapech2010.toml"
PRIORS = MODELS / "kruapech2010_priors.toml"
CONDITIONS = ("clear", "haze", "mist")
PHYSICAL_VARS = {"C", "rho", "alpha_per_km", "cos_phi", "sigma_obs", "log_identified"}
GROUPS = {
    "posterior",
    "sample_stats",
    "prior",
    "prior_predictive",
    "posterior_predictive",
    "observed_data",
    "log_likelihood",
    "constant_data",
}
ATTRS = {
    "scene_toml",
    "data_sha256",
    "priors_toml",
    "lrfcal_version",
    "seed",
    "sampler_settings",
    "gate",
}
# The reference run; the seed and trace tests repeat it (the same program: no new compile)
NUTS_SETTINGS = {"chains": 2, "warmup": 200, "draws": 200, "progress": False}
# Other data sets: a new program each, so they skip the MAP start (a compile of its own)
SMALL = {"chains": 2, "warmup": 100, "draws": 100, "progress": False, "init_at_map": False}


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def ref():
    truth = json.loads(REF_A.with_name(REF_A.name[:-4] + ".truth.json").read_text())
    scene = lrfcal.load_scene(SCENE)
    return scene, load_observations(REF_A), load_priors(PRIORS), truth


@pytest.fixture(scope="module")
def counted(ref):
    """The reference NUTS run (seed 0), counting how often its programs are traced."""
    scene, obs, priors, _ = ref
    before = sum(samplers.trace_counts.values()) + sum(pointwise.pointwise_trace_counts.values())
    dt = calibrate(scene, obs, priors, seed=0, **NUTS_SETTINGS)
    after = sum(samplers.trace_counts.values()) + sum(pointwise.pointwise_trace_counts.values())
    return dt, after - before


@pytest.fixture(scope="module")
def nuts(counted):
    return counted[0]


@pytest.fixture(scope="module")
def emcee_dt(ref):
    scene, obs, priors, _ = ref
    return calibrate(
        scene, obs, priors, sampler="emcee", warmup=300, draws=600, seed=0, progress=False
    )


@pytest.fixture(scope="module")
def map_point(ref):
    """The MAP point (sampler "map" without Laplace draws), as {site: value}."""
    scene, obs, priors, _ = ref
    res = run_map(build_problem(scene, obs, priors), seed=0)
    assert res.extra["converged"]
    return {k: v[0, 0] for k, v in res.draws.items()}


def _flat(dt, var):
    """(samples, k) draws of a posterior variable."""
    x = dt["posterior"][var].values
    return x.reshape(x.shape[0] * x.shape[1], -1)


# ------------------------------------------------------------------------------ (1) recovery
def test_recovers_the_truth_on_reference_problem_a(nuts, ref):
    truth = ref[3]
    lo, hi = np.quantile(_flat(nuts, "log_identified")[:, 0], [0.05, 0.95])
    assert lo <= truth["log_identified"] <= hi, (lo, truth["log_identified"], hi)
    alpha = nuts["posterior"]["alpha_per_km"]
    for c in CONDITIONS:
        x = alpha.sel(condition=c).values.ravel()
        lo, hi = np.quantile(x, [0.05, 0.95])
        assert lo <= truth["alpha_per_km"][c] <= hi, (c, lo, truth["alpha_per_km"][c], hi)


def test_posterior_stays_in_the_prior_supports(nuts):
    post = nuts["posterior"]
    for name, (lo, hi) in {"C": (0.01, 1.0), "rho": (0.01, 1.0), "cos_phi": (0.2, 1.0)}.items():
        x = post[name].values
        assert np.all(np.isfinite(x)) and np.all((x >= lo) & (x <= hi)), name
    assert np.all(post["alpha_per_km"].values > 0) and np.all(post["sigma_obs"].values > 0)
    ident = np.log(post["C"] * post["rho"] * post["cos_phi"]).values
    np.testing.assert_allclose(post["log_identified"].values, ident, rtol=1e-12)


def test_posterior_names_dims_and_coords(nuts):
    post = nuts["posterior"]
    names = set(post.data_vars)
    aux = {v for v in names if v.startswith("ridge_")}  # the sampler's ridge coordinates
    assert names - aux == PHYSICAL_VARS
    assert post["alpha_per_km"].dims == ("chain", "draw", "condition")
    assert list(post["alpha_per_km"].coords["condition"].values) == list(CONDITIONS)
    for v in ("C", "rho", "cos_phi", "sigma_obs", "log_identified"):
        assert post[v].dims == ("chain", "draw")
    assert post.sizes["chain"] == 2 and post.sizes["draw"] == 200


# ------------------------------------------------------------------------------ (2) samplers agree
def _mean_and_mcse(dt):
    ds = dt["posterior"].to_dataset()[["log_identified", "alpha_per_km"]]
    mcse = az.mcse(ds, method="mean")
    out = {"log_identified": (float(ds["log_identified"].mean()), float(mcse["log_identified"]))}
    for c in CONDITIONS:
        out[c] = (
            float(ds["alpha_per_km"].sel(condition=c).mean()),
            float(mcse["alpha_per_km"].sel(condition=c)),
        )
    return out


def test_nuts_and_emcee_agree_within_mcse(nuts, emcee_dt):
    a, b = _mean_and_mcse(nuts), _mean_and_mcse(emcee_dt)
    for key in a:
        (ma, sa), (mb, sb) = a[key], b[key]
        z = abs(ma - mb) / np.hypot(sa, sb)
        assert z < 4.5, (key, ma, sa, mb, sb, z)
    settings = json.loads(emcee_dt.attrs["sampler_settings"])
    assert settings["sampler"] == "emcee" and settings["draws"] == 600
    assert emcee_dt["posterior"].sizes["chain"] == settings["walkers"]


def test_map_lies_near_the_posterior_mode(nuts, map_point):
    x = float(map_point["log_identified"])
    s = _flat(nuts, "log_identified")[:, 0]
    assert abs(x - np.median(s)) < np.std(s), (x, np.median(s), np.std(s))
    for i, c in enumerate(CONDITIONS):
        x = float(map_point["alpha_per_km"][i])
        s = nuts["posterior"]["alpha_per_km"].sel(condition=c).values.ravel()
        assert abs(x - np.median(s)) < np.std(s), (c, x, np.median(s), np.std(s))


# ------------------------------------------------------------------------------ (3) seeds
def test_same_seed_same_numbers_other_seed_other_numbers(ref, nuts):
    scene, obs, priors, _ = ref
    first = nuts["posterior"]
    again = calibrate(scene, obs, priors, seed=0, **NUTS_SETTINGS)["posterior"]
    other = calibrate(scene, obs, priors, seed=1, **NUTS_SETTINGS)["posterior"]
    assert set(again.data_vars) == set(first.data_vars)
    for v in first.data_vars:
        np.testing.assert_array_equal(again[v].values, first[v].values, err_msg=v)
    for v in ("log_identified", "alpha_per_km", "sigma_obs"):
        assert not np.array_equal(other[v].values, first[v].values), v


# ------------------------------------------------------------------------------ (4) DataTree
def test_datatree_groups_and_attrs(nuts, ref):
    scene, obs, priors, _ = ref
    assert GROUPS <= set(nuts.children)
    assert ATTRS <= set(nuts.attrs)
    assert nuts.attrs["scene_toml"] == SCENE.read_text()
    assert nuts.attrs["data_sha256"] == hashlib.sha256(REF_A.read_bytes()).hexdigest()
    assert nuts.attrs["lrfcal_version"] == lrfcal.__version__
    assert int(nuts.attrs["seed"]) == 0
    settings = json.loads(nuts.attrs["sampler_settings"])
    assert settings["sampler"] == "nuts"
    assert (settings["chains"], settings["warmup"], settings["draws"]) == (2, 200, 200)
    gate = json.loads(nuts.attrs["gate"])
    assert isinstance(gate["passed"], bool) and isinstance(gate["failures"], list)
    # the priors written are the priors used
    for name, pr in priors.items():
        assert pr.to_toml() in nuts.attrs["priors_toml"], name
    ss = nuts["sample_stats"]
    assert ss["diverging"].shape == (2, 200)
    assert nuts["observed_data"]["max_range_m"].shape == (obs.n,)
    np.testing.assert_array_equal(nuts["observed_data"]["max_range_m"].values, obs.max_range_m)
    assert nuts["log_likelihood"]["max_range_m"].shape == (2, 200, obs.n)
    assert np.all(np.isfinite(nuts["log_likelihood"]["max_range_m"].values))
    assert nuts["posterior_predictive"]["max_range_m"].shape == (2, 200, obs.n)
    assert "alpha_per_km" in nuts["prior"].data_vars
    codes, labels = obs.groups["condition"]
    np.testing.assert_array_equal(
        nuts["constant_data"]["point__condition"].values, np.asarray(labels)[codes]
    )


def test_write_and_read_posterior_round_trip(nuts, tmp_path):
    out = tmp_path / "post.nc"
    write_posterior(nuts, out)
    assert sorted(os.listdir(tmp_path)) == ["post.nc"]  # no temporary file left
    back = read_posterior(out)
    assert GROUPS <= set(back.children)
    for group in GROUPS:
        for v in nuts[group].data_vars:
            np.testing.assert_array_equal(back[group][v].values, nuts[group][v].values)
    assert [str(c) for c in back["posterior"]["condition"].values] == list(CONDITIONS)
    for key in ATTRS:
        assert back.attrs[key] == nuts.attrs[key], key


def test_write_posterior_replaces_an_existing_file_whole(nuts, emcee_dt, tmp_path):
    out = tmp_path / "post.nc"
    out.write_bytes(b"not a posterior " * 100_000)
    with open(out, "rb") as old:  # a reader of the old file keeps the old file
        write_posterior(emcee_dt, out)
        assert old.read(16) == b"not a posterior "
    assert sorted(os.listdir(tmp_path)) == ["post.nc"]
    assert read_posterior(out)["posterior"].sizes["draw"] == 600
    write_posterior(nuts, out)  # now over a posterior file
    assert sorted(os.listdir(tmp_path)) == ["post.nc"]
    with h5py.File(out, "r") as f:  # read the bytes on disk, not a cached handle
        assert f["posterior"]["log_identified"].shape == (2, 200)


def test_read_posterior_sees_a_replaced_file(nuts, emcee_dt, tmp_path):
    out = tmp_path / "post.nc"
    write_posterior(emcee_dt, out)
    assert read_posterior(out)["posterior"].sizes["draw"] == 600
    write_posterior(nuts, out)
    assert read_posterior(out)["posterior"].sizes["draw"] == 200


# ------------------------------------------------------------------------------ (5) traces
def test_model_traces_are_bounded(counted):
    dt, n = counted
    assert dt["posterior"].sizes["draw"] == 200
    # tracing (MAP, initialisation, the compiled sampling segment, the deterministic
    # sites, the prior and the pointwise groups) is a fixed cost: one trace per program,
    # not one per draw, step or segment (0 when an earlier test compiled the same spec)
    assert 0 <= n <= 7, n


# ------------------------------------------------------------------------------ (6) signal
def test_signal_likelihood_agrees_with_range_likelihood(ref, nuts):
    scene, obs, priors, _ = ref
    dt = calibrate(scene, obs, priors, likelihood="signal", seed=0, **SMALL)
    assert dt.attrs["likelihood"] == "signal"
    x = _flat(dt, "log_identified")[:, 0]
    assert np.all(np.isfinite(x))
    lo, hi = np.quantile(_flat(nuts, "log_identified")[:, 0], [0.05, 0.95])
    assert lo <= np.median(x) <= hi, (lo, np.median(x), hi)


# ------------------------------------------------------------------------------ (7) other kinds
@pytest.fixture(scope="module")
def simulated(ref, tmp_path_factory):
    """Censored-only and trial-only data sets from the reference truth."""
    scene, _, _, truth = ref
    true = {k: truth[k] for k in ("C", "rho", "cos_phi")}
    conds = [(c, truth["alpha_per_km"][c]) for c in CONDITIONS]
    d = tmp_path_factory.mktemp("simulated")
    rows, _ = simulate(scene, 0, seed=3, conditions=conds, censored=6, truth=true)
    write_csv_atomic(rows, d / "censored.csv")
    rows, _ = simulate(
        scene, 0, seed=4, conditions=conds, trials=[1500.0, 2500.0, 3500.0], shots=40, truth=true
    )
    write_csv_atomic(rows, d / "trials.csv")
    return load_observations(d / "censored.csv"), load_observations(d / "trials.csv")


@pytest.mark.parametrize("which", ["censored", "trial"])
def test_censored_only_and_trial_only_data(ref, simulated, which):
    scene, _, priors, truth = ref
    obs = simulated[0 if which == "censored" else 1]
    assert obs.counts()[which] == obs.n > 0
    dt = calibrate(scene, obs, priors, seed=0, **SMALL)
    post = dt["posterior"]
    for v in ("C", "rho", "cos_phi", "alpha_per_km", "log_identified"):
        assert np.all(np.isfinite(post[v].values)), v
    assert ("sigma_obs" in post.data_vars) == (which == "censored")
    ll = dt["log_likelihood"]["censored_range_m" if which == "censored" else "detections"]
    assert ll.dims == ("chain", "draw", which) and ll.sizes[which] == obs.n
    assert np.all(np.isfinite(ll.values))
    x = _flat(dt, "log_identified")[:, 0]
    # the data speak: the identified product is well inside its prior range
    assert abs(np.median(x) - truth["log_identified"]) < 0.5
