"""Forecasts: coverage on a held-out condition, P_d properties, the variance split, the
budget, sweeps, new groups, sharding, the ``forecast`` command and the plots; the
hard-threshold model (a scene without a noise model) through the API, the CLI and the
report; refraction through the observation model; the cost knobs; the band's sorted
fast path against np.quantile. (The Sobol estimator: tests/test_sensitivity.py.)

One small posterior (Kruapech scene, three conditions) is fitted once per module; a tiny
partially pooled one (C per unit) once more for the new-group test.
"""

from __future__ import annotations

import csv

import jax
import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr
from conftest import MODELS
from matplotlib.figure import Figure

import lrfcal
from lrfcal.cli import main
from lrfcal.errors import ForecastError
from lrfcal.forecasting.core import suggest_ranges
from lrfcal.forecasting.output import forecast_table, format_forecast
from lrfcal.forecasting.request import posterior_draws
from lrfcal.forecasting.sensitivity import uncertainty_budget
from lrfcal.inference.priors import load_priors, parse_priors
from lrfcal.inference.simulate import simulate, write_csv_atomic
from lrfcal.physics.atmosphere import reported_range_factor
from lrfcal.report.figures import (
    plot_budget,
    plot_fan,
    plot_forecast_summary,
    plot_pd_bands,
    save_figure,
)
from lrfcal.report.html import plot_signal_vs_range

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

TRUTH = {"C": 0.3, "rho": 0.21, "cos_phi": 0.5}
CONDITIONS = [("clear", 0.05), ("haze", 0.25), ("mist", 0.8)]
# init_at_map=False skips the MAP start: its compile costs more than these short runs
NUTS = {"chains": 2, "draws": 300, "warmup": 300, "progress": False, "init_at_map": False}
FAST = {"prior_draws": 200}
RANGES = np.arange(250.0, 5001.0, 250.0)


@pytest.fixture(scope="module")
def scene():
    return lrfcal.load_scene(MODELS / "kruapech2010.toml")


@pytest.fixture(scope="module")
def posterior(scene, tmp_path_factory):
    rows, _ = simulate(scene, 8, seed=1, conditions=CONDITIONS, truth=TRUTH)
    path = tmp_path_factory.mktemp("forecast") / "obs.csv"
    write_csv_atomic(rows, path)
    obs = lrfcal.load_observations(path)
    priors = load_priors(MODELS / "kruapech2010_priors.toml")
    return lrfcal.calibrate(scene, obs, priors, **NUTS, **FAST)


@pytest.fixture(scope="module")
def posterior_path(posterior, tmp_path_factory):
    return lrfcal.write_posterior(posterior, tmp_path_factory.mktemp("post") / "post.nc")


@pytest.fixture(scope="module")
def held_out(posterior):
    """Forecast at a condition not in the data (α = 0.4 km⁻¹), with P_d."""
    return lrfcal.forecast(
        posterior, None, RANGES, extinction_per_km=0.4, required_range_m=2e3, devices=jax.devices()
    )


@pytest.fixture(scope="module")
def sweep(posterior):
    return lrfcal.forecast(posterior, None, RANGES, visibility_km=[3.0, 5.0, 10.0])


def true_max_range(scene, **over):
    s = lrfcal.with_params(scene, **TRUTH, **over)
    r = float(lrfcal.max_range(s).range_m)
    return r * float(reported_range_factor(s)) if s.config.refraction else r


# ------------------------------------------------------------------------- (1) coverage
def test_held_out_condition_interval_contains_truth(held_out, scene):
    assert held_out.max_range_m.dims == ("sample",)  # a scalar override adds no dim
    assert float(held_out.extinction_per_km) == 0.4
    truth = true_max_range(scene, extinction_per_km=0.4)
    lo, hi = held_out.max_range_quantiles.sel(quantile=[0.05, 0.95]).values
    assert lo < truth < hi
    # the epistemic interval of the model R_max too (what the data identify)
    mlo, mhi = held_out.model_max_range_quantiles.sel(quantile=[0.05, 0.95]).values
    assert mlo < truth < mhi
    assert np.all(held_out.status.values == 0)


# ------------------------------------------------------------------ (2), (3) P_d
def test_p_detect_monotone_in_range(held_out):
    for name in ("p_detect", "p_detect_lo", "p_detect_hi"):
        assert np.all(np.diff(held_out[name].values) <= 1e-12), name
    pd = held_out.p_detect.values
    assert pd[0] > 0.99 and pd[-1] < 0.01  # the grid spans the fall-off
    assert np.all(held_out.p_detect_lo.values <= pd + 1e-12)
    assert np.all(pd <= held_out.p_detect_hi.values + 1e-12)


def test_law_of_total_variance(held_out, sweep):
    for ds in (held_out, sweep):
        total = ds.p_detect_var_epistemic + ds.p_detect_var_aleatoric
        np.testing.assert_allclose(total.values, ds.p_detect_var_total.values, rtol=0, atol=1e-12)
        assert float(ds.p_detect_var_epistemic.max()) > 0  # not trivially zero
        assert float(ds.p_detect_var_aleatoric.max()) > 0


def test_range_at_pd_and_required(held_out):
    rp = held_out.range_at_pd_m.values
    assert np.all(np.isfinite(rp))
    # P_d >= p at the credible range for at least the requested share of draws
    assert np.mean(rp >= float(held_out.range_at_pd_credible_m)) >= 0.95 - 1e-9
    share = np.mean(held_out.model_max_range_m.values > 2e3)
    assert float(held_out.p_exceeds_required) == pytest.approx(share)


# ------------------------------------------------------------------------- (4) budget
def test_budget_names_the_identified_product(posterior):
    draws = posterior_draws(posterior, {"condition": "haze"})
    log_r = np.log(draws["C"] * draws["rho"] * draws["cos_phi"])
    out = uncertainty_budget(draws, log_r)
    assert out["log_identified"] > 0.9
    assert set(out) <= {"C", "rho", "alpha_per_km", "cos_phi", "log_identified"}


# ---------------------------------------------------------------------- (5) overrides
def test_overrides_broadcast(sweep, held_out, posterior):
    assert sweep.max_range_m.dims == ("visibility_km", "sample")
    assert sweep.model_max_range_m.dims == ("visibility_km", "sample")
    assert sweep.max_range_quantiles.dims == ("quantile", "visibility_km")
    assert sweep.p_detect.dims == ("visibility_km", "range_m")
    assert sweep.range_at_pd_credible_m.dims == ("visibility_km",)
    np.testing.assert_array_equal(sweep.visibility_km.values, [3.0, 5.0, 10.0])
    med = sweep.max_range_quantiles.sel(quantile=0.5).values
    assert np.all(np.diff(med) > 0)
    assert np.all(np.diff(sweep.model_max_range_m.values, axis=0) > 0)  # every draw
    # a scalar override gives no extra dim, and the same numbers as that sweep slice
    one = lrfcal.forecast(posterior, None, RANGES, visibility_km=5.0)
    assert "visibility_km" not in one.dims and one.max_range_m.dims == ("sample",)
    assert float(one.visibility_km) == 5.0
    np.testing.assert_allclose(
        one.model_max_range_m.values,
        sweep.model_max_range_m.sel(visibility_km=5.0).values,
        rtol=1e-9,
    )
    assert "visibility_km = 5" in format_forecast(one)


def test_two_sweeps_and_parameter_override(posterior):
    ds = lrfcal.forecast(posterior, None, RANGES[::4], visibility_km=[3.0, 10.0], rho=[0.1, 0.2])
    assert ds.max_range_m.dims == ("visibility_km", "rho", "sample")
    assert ds.max_range_quantiles.dims == ("quantile", "visibility_km", "rho")
    # the override replaces the posterior draws of rho: R_max grows with it, every draw
    assert np.all(ds.model_max_range_m.sel(rho=0.2).values > ds.model_max_range_m.sel(rho=0.1))
    assert "rho" not in ds.parameter.values
    text = format_forecast(ds)
    assert "visibility_km, rho" in text and "10, 0.2" in text
    rows = forecast_table(ds)
    assert {r["visibility_km"] for r in rows} == {"3", "10"}
    assert sum(r["quantity"] == "p_detect" for r in rows) == 4 * RANGES[::4].size
    fig = plot_forecast_summary(ds)
    assert isinstance(fig, Figure)
    plt.close(fig)


def test_bad_overrides_raise(posterior):
    with pytest.raises(ForecastError, match="unknown scene field"):
        lrfcal.forecast(posterior, None, None, not_a_field=1.0)
    with pytest.raises(ForecastError, match="extinction_per_km"):
        lrfcal.forecast(posterior, None, None, extinction_per_km=[0.1, -0.2])
    with pytest.raises(ForecastError, match="visibility_km"):
        lrfcal.forecast(posterior, None, None, visibility_km=0.0)
    with pytest.raises(ForecastError, match="number"):
        lrfcal.forecast(posterior, None, None, visibility_km="far")
    with pytest.raises(ForecastError, match="ranges"):
        lrfcal.forecast(posterior, None, [2000.0, 1000.0], visibility_km=5.0)
    with pytest.raises(ForecastError, match="credibility"):
        lrfcal.forecast(posterior, None, None, credibility=1.0, visibility_km=5.0)


def test_groups_are_checked(posterior):
    with pytest.raises(ForecastError, match="group condition=<label>"):
        lrfcal.forecast(posterior)  # α is per condition: a group must be chosen
    with pytest.raises(ForecastError, match="unknown condition label"):
        lrfcal.forecast(posterior, group={"condition": "fog"})
    with pytest.raises(ForecastError, match="unknown group column"):
        lrfcal.forecast(posterior, group={"unit": "a"}, visibility_km=5.0)
    with pytest.raises(ForecastError, match="partially pooled"):
        lrfcal.forecast(posterior, group={"condition": "new"})


# ---------------------------------------------------------------------- (6) new group
@pytest.fixture(scope="module")
def pooled(scene, tmp_path_factory):
    rows = []
    for i, (unit, c) in enumerate((("a", 0.25), ("b", 0.35), ("c", 0.45))):
        unit_rows, _ = simulate(scene, 6, seed=10 + i, truth={"C": c})
        rows += [r | {"unit": unit} for r in unit_rows]
    path = tmp_path_factory.mktemp("pooled") / "units.csv"
    write_csv_atomic(rows, path)
    priors = parse_priors(
        {
            "C": {"dist": "uniform", "low": 0.01, "high": 1.0, "per": "unit", "pool": "partial"},
            "sigma_obs": {"dist": "halfnormal", "scale": 0.2},
        }
    )
    tiny = NUTS | {"draws": 200, "warmup": 200}
    return lrfcal.calibrate(scene, lrfcal.load_observations(path), priors, **tiny, **FAST)


def test_new_group_is_wider_than_known(pooled):
    def width(group):
        ds = lrfcal.forecast(pooled, None, None, p=None, group=group)
        q = ds.model_max_range_quantiles.sel(quantile=[0.05, 0.95]).values
        return q[1] - q[0]

    known, new = width({"unit": "b"}), width({"unit": "new"})
    assert new > 2.0 * known > 0
    with pytest.raises(ForecastError, match="group unit=<label> or new"):
        lrfcal.forecast(pooled, None, None, p=None)


# ------------------------------------------------------------------------ (7) devices
def test_one_and_two_devices_agree(posterior):
    if len(jax.devices()) < 2:
        pytest.skip("needs two devices (conftest sets two host devices)")
    kw = {"extinction_per_km": 0.4, "required_range_m": 2e3}
    two = lrfcal.forecast(posterior, None, RANGES, devices=jax.devices()[:2], **kw)
    # one device, and 600 draws in chunks of 256 (the last one padded)
    one = lrfcal.forecast(posterior, None, RANGES, devices=jax.devices()[:1], chunk=256, **kw)
    assert one.attrs["draws"] == two.attrs["draws"] == 600
    for name in one.data_vars:
        np.testing.assert_allclose(one[name].values, two[name].values, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------- (8) CLI
def test_cli_forecast_writes_csv_and_plot(posterior_path, tmp_path, capsys):
    out, fig = tmp_path / "f.csv", tmp_path / "f.png"
    argv = ["forecast", str(posterior_path), "--visibility-km", "5", "10"]
    argv += ["--ranges-km", "0.5:6:0.5", "--out", str(out), "--plot", str(fig)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "R_max quantiles" in text and "P_d" in text
    assert fig.stat().st_size > 0
    with out.open() as f:
        head = f.readline()  # provenance comment (README, "Command line")
        assert head.startswith("# lrfcal forecast: scene_name = kruapech2010"), head
        rows = list(csv.DictReader(f))
    assert set(rows[0]) == {"visibility_km", "quantity", "range_m", "quantile", "value"}
    pd = [r for r in rows if r["quantity"] == "p_detect"]
    assert len(pd) == 2 * 12  # two visibilities, 0.5 .. 6 km in 0.5 km steps
    assert {float(r["range_m"]) for r in pd} == {500.0 * k for k in range(1, 13)}
    quants = {(r["visibility_km"], r["quantile"]) for r in rows if r["quantity"] == "max_range_m"}
    assert quants == {(v, q) for v in ("5", "10") for q in ("0.05", "0.5", "0.95")}
    assert {r["quantity"] for r in rows} >= {"p_detect_lo", "p_detect_hi", "model_max_range_m"}


def test_cli_forecast_netcdf_and_default_ranges(posterior_path, tmp_path, posterior):
    out = tmp_path / "f.nc"
    argv = ["forecast", str(posterior_path), "--group", "condition=haze", "--out", str(out)]
    assert main([*argv, "--required-km", "2"]) == 0
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert "p_detect" in ds and ds.range_m.size > 5
        assert "p_exceeds_required" in ds and ds.attrs["group"] == '{"condition": "haze"}'
        np.testing.assert_allclose(
            ds.range_m.values, suggest_ranges(posterior, None, {"condition": "haze"})
        )
    assert not list(tmp_path.glob(".*"))  # no temporary files left


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--extinction-per-km", "-0.1"], "--extinction-per-km"),
        (["--extinction-per-km", "x"], "--extinction-per-km"),
        (["--visibility-km", "0"], "--visibility-km"),
        (["--visibility-km", "nan"], "--visibility-km: must be finite, got 'nan'"),
        (["--extinction-per-km", "0.1", "0.1"], "--extinction-per-km: value 0.1 given twice"),
        (["--ranges-km", "6:0.5:0.5"], "--ranges-km"),
        (["--ranges-km", "0.5:6:0"], "--ranges-km"),
        (["--ranges-km", "0.5:six:0.5"], "--ranges-km"),
        (["--ranges-km", "0.5:6"], "--ranges-km"),
        (["--group", "condition=fog"], "--group"),
        (["--group", "unit=a"], "--group"),
        (["--group", "condition"], "--group"),
        (["--out", "f.txt"], "--out"),
        (["--plot", "f.nope"], "--plot"),
        (["--pd", "1.5"], "--pd"),
    ],
)
def test_cli_forecast_bad_input_one_line(posterior_path, capsys, extra, flag):
    assert main(["forecast", str(posterior_path), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {flag}") and "\n" not in err, err


def test_cli_forecast_bad_posterior(tmp_path, capsys):
    assert main(["forecast", str(tmp_path / "missing.nc")]) == 2
    assert "\n" not in capsys.readouterr().err.strip()
    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    assert main(["forecast", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a readable lrfcal posterior" in err and "\n" not in err


# -------------------------------------------------------------------------- (9) plots
def test_plots_return_figures(sweep, held_out, posterior, scene, tmp_path):
    figs = [
        plot_fan(sweep),
        plot_fan(held_out),  # no sweep: a histogram
        plot_pd_bands(sweep),
        plot_pd_bands(held_out),
        plot_budget(sweep),
        plot_forecast_summary(sweep),
        plot_forecast_summary(held_out),
    ]
    draws = posterior_draws(posterior, {"condition": "haze"}, max_draws=50)
    figs.append(plot_signal_vs_range(scene, draws, RANGES, n_draws=50))
    for fig in figs:
        assert isinstance(fig, Figure)
    path = save_figure(figs.pop(), tmp_path / "signal.png")
    assert path.stat().st_size > 0
    for fig in figs:
        plt.close(fig)


# --------------------------------------------------- (10) hard threshold (no noise model)
@pytest.fixture(scope="module")
def min_power():
    scene = lrfcal.load_scene(MODELS / "kruapech2010_min_power.toml")
    assert "threshold_factor" not in scene.params and "min_signal" in scene.params
    return scene


@pytest.fixture(scope="module")
def hard(posterior, min_power):
    return lrfcal.forecast(
        posterior, min_power, RANGES, extinction_per_km=0.4, required_range_m=2e3
    )


def test_hard_threshold_forecast(hard, held_out, posterior):
    from scipy.stats import norm

    assert hard.attrs["p_detect_model"] == "hard_threshold"
    assert held_out.attrs["p_detect_model"] == "noise"
    assert "Wilson" in hard.attrs["p_detect_band"]
    # the R_max side needs no noise model: the same draws, the same numbers
    for v in ("model_max_range_m", "max_range_quantiles", "p_exceeds_required"):
        np.testing.assert_allclose(hard[v].values, held_out[v].values, rtol=1e-12)
    # P_d(R) = P(R_max ≥ R) over the predictive R_max: per draw Φ(ln(R_max/R)/σ_obs)
    draws = posterior_draws(posterior, None, max_draws=4000, skip=("alpha_per_km",))
    model, r = hard.model_max_range_m.values[:, None], hard.range_m.values
    sig = draws["sigma_obs"][:, None]
    exact = norm.cdf(np.log(model / r) / sig)
    np.testing.assert_allclose(hard.p_detect.values, exact.mean(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(hard.p_detect_var_epistemic.values, exact.var(0), atol=1e-12)
    # ... which the predictive draws max_range_m estimate (within their MC error)
    n = hard.attrs["draws"]
    share = (hard.max_range_m.values[:, None] >= r).mean(0)
    p = hard.p_detect.values
    assert np.all(np.abs(share - p) <= 4.0 * np.sqrt(p * (1 - p) / n) + 2.0 / n)
    # the band: the Wilson interval around it, inside [0, 1], monotone like P_d
    lo, hi = hard.p_detect_lo.values, hard.p_detect_hi.values
    assert np.all((0 <= lo) & (lo <= p) & (p <= hi) & (hi <= 1))
    assert np.all(np.diff(lo) <= 1e-12) and np.all(np.diff(hi) <= 1e-12)
    assert p[0] > 0.99 and p[-1] < 0.01
    # R_p per draw: Φ(ln(R_max/R)/σ) = p
    rp = model[:, 0] * np.exp(-sig[:, 0] * norm.ppf(0.9))
    np.testing.assert_allclose(hard.range_at_pd_m.values, rp, rtol=1e-12)
    total = hard.p_detect_var_epistemic + hard.p_detect_var_aleatoric
    np.testing.assert_allclose(total.values, hard.p_detect_var_total.values, atol=1e-12)
    text = format_forecast(hard)
    assert "hard threshold" in text and "Wilson" in text


def test_wilson_interval_against_scipy():
    from scipy.stats import binomtest

    from lrfcal.forecasting.kernels import wilson_interval

    for k, n, c in ((0, 400, 0.95), (7, 400, 0.9), (200, 400, 0.95), (399, 400, 0.99)):
        ci = binomtest(k, n).proportion_ci(confidence_level=c, method="wilson")
        lo, hi = wilson_interval(k / n, n, c)
        assert (float(lo), float(hi)) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_cli_forecast_hard_threshold(posterior_path, tmp_path, capsys):
    out = tmp_path / "hard.nc"
    argv = ["forecast", str(posterior_path), "--scene", str(MODELS / "kruapech2010_min_power.toml")]
    argv += ["--extinction-per-km", "0.4", "--ranges-km", "0.5:4:0.5", "--required-km", "2"]
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "hard threshold" in text and "P(R_max > 2000 m)" in text
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.attrs["p_detect_model"] == "hard_threshold"
        assert {"p_detect", "p_detect_lo", "range_at_pd_credible_m"} <= set(ds.data_vars)
    assert main([*argv[:4], "--extinction-per-km", "0.4", "--out", str(tmp_path / "d.csv")]) == 0


@pytest.mark.slow
def test_report_on_a_hard_threshold_scene(posterior_path, tmp_path):
    from lrfcal.report.html import render_report

    out = render_report(
        posterior_path,
        tmp_path / "report.html",
        scene_path=str(MODELS / "kruapech2010_min_power.toml"),
        forecast_visibility_km=[5.0, 10.0],
    )
    html = out.read_text()
    assert "Detection model: hard threshold" in html and "Monte Carlo interval" in html


# ------------------------------------------------- (11) refraction, observation model
def test_refraction_biases_every_forecast_range(posterior, scene, min_power):
    """V(26): with n ≠ n_assumed the LRF reports R·n/n_assumed, so P_d at a reported
    range R is P_d at the true range R/factor, and R_max, R_p are reported ranges."""
    import tomllib

    for base in (scene, min_power):
        text = base.source.replace("[atmosphere]\n", "[atmosphere]\nrefractive_index = 1.02\n")
        refr = lrfcal.parse_scene(tomllib.loads(text), "refr.toml", text)
        f = float(reported_range_factor(refr))
        assert refr.config.refraction and f == pytest.approx(1.02)
        kw = {"extinction_per_km": 0.4, "required_range_m": 2e3}
        a = lrfcal.forecast(posterior, refr, RANGES, **kw)
        b = lrfcal.forecast(posterior, base, RANGES / f, **kw)
        for v in ("p_detect", "p_detect_lo", "p_detect_hi"):
            np.testing.assert_allclose(a[v].values, b[v].values, rtol=1e-9, atol=1e-12)
        for v in ("model_max_range_m", "max_range_m", "range_at_pd_m"):
            np.testing.assert_allclose(a[v].values, f * b[v].values, rtol=1e-9)
        plain = lrfcal.forecast(posterior, base, RANGES, **kw)  # the bias matters here
        assert np.max(np.abs(a.p_detect.values - plain.p_detect.values)) > 1e-3


# ---------------------------------------------------------------- (12) cost knobs
def test_knobs_recorded_and_checked(posterior):
    kw = {"extinction_per_km": 0.4}
    ref = lrfcal.forecast(posterior, None, RANGES[::4], max_draws=200, **kw)
    assert ref.attrs["newton_steps"] == posterior.attrs.get("newton_steps", 6)
    assert ref.attrs["dtype"] == "float64" and ref.attrs["max_draws"] == 200
    assert ref.attrs["draws"] == 200
    assert ref.attrs["ellipse_nodes"] == ref.attrs["fading_nodes"] == "n/a"
    cheap = lrfcal.forecast(
        posterior, None, RANGES[::4], max_draws=200, newton_steps=3, dtype="float32", **kw
    )
    assert cheap.attrs["newton_steps"] == 3 and cheap.attrs["dtype"] == "float32"
    assert cheap.model_max_range_m.dtype == np.float32
    np.testing.assert_allclose(cheap.model_max_range_m, ref.model_max_range_m, rtol=1e-4)
    np.testing.assert_allclose(cheap.p_detect, ref.p_detect, atol=1e-3)
    bad = [
        ({"ellipse_nodes": 8}, "ellipse_nodes: scene kruapech2010 has no ellipse"),
        ({"fading_nodes": 8}, r"fading_nodes: scene kruapech2010 has no \[receiver.fading\]"),
        ({"dtype": "float16"}, "dtype"),
        ({"newton_steps": 0}, "newton_steps"),
        ({"max_draws": 0}, "max_draws"),
    ]
    for extra, match in bad:
        with pytest.raises(ForecastError, match=match):
            lrfcal.forecast(posterior, None, None, **kw, **extra)


def test_node_knobs_on_scenes_that_have_them(posterior, scene):
    import tomllib

    text = scene.source.replace("tilt_shrinks_target = false", "tilt_shrinks_target = true")
    tilted = lrfcal.parse_scene(tomllib.loads(text), "tilted.toml", text)
    kw = {"extinction_per_km": 0.4, "max_draws": 100, "p": None}
    a = lrfcal.forecast(posterior, tilted, RANGES[::4], ellipse_nodes=4, **kw)
    b = lrfcal.forecast(posterior, tilted, RANGES[::4], **kw)
    assert a.attrs["ellipse_nodes"] == 4 and b.attrs["ellipse_nodes"] == 16
    np.testing.assert_allclose(a.model_max_range_m, b.model_max_range_m, rtol=1e-3)
    vehicle = lrfcal.load_scene(MODELS / "vehicle_side.toml")
    c = lrfcal.forecast(posterior, vehicle, RANGES[::4], fading_nodes=8, **kw)
    assert c.attrs["fading_nodes"] == 8 and c.attrs["p_detect_model"] == "noise"


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--ellipse-nodes", "8"], "--ellipse-nodes"),
        (["--fading-nodes", "8"], "--fading-nodes"),
        (["--newton-steps", "0"], "--newton-steps"),
        (["--max-draws", "0"], "--max-draws"),
    ],
)
def test_cli_knob_errors_one_line(posterior_path, capsys, extra, flag):
    argv = ["forecast", str(posterior_path), "--extinction-per-km", "0.4", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {flag}: ") and "\n" not in err, err


def test_cli_knobs_recorded(posterior_path, tmp_path, capsys):
    out = tmp_path / "k.nc"
    argv = ["forecast", str(posterior_path), "--extinction-per-km", "0.4", "--out", str(out)]
    argv += ["--max-draws", "150", "--newton-steps", "4", "--dtype", "float32"]
    assert main(argv) == 0
    assert "150 posterior draws (max_draws 150), float32, newton_steps 4" in capsys.readouterr().out
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.attrs["max_draws"] == 150 and ds.attrs["draws"] == 150
        assert ds.attrs["newton_steps"] == 4 and ds.attrs["dtype"] == "float32"


# ------------------------------------------------- (13) the band's sorted fast path
@pytest.mark.parametrize("kw", [{"extinction_per_km": 0.4}, {"group": {"condition": "haze"}}])
def test_band_equals_np_quantile_over_draws(posterior, scene, kw):
    """Draws sorted by R_max give every column in order where only C·ρ·cos φ varies (α
    replaced); with α drawn the curves cross and columns fall back to np.quantile. Either
    way the band is np.quantile of P_d(R; θ) over the draws."""
    from lrfcal.physics.detection import detection_probability

    ds = lrfcal.forecast(posterior, None, RANGES, **kw)
    skip = ("alpha_per_km",) if "extinction_per_km" in kw else ()
    draws = posterior_draws(posterior, kw.get("group"), max_draws=4000, skip=skip)
    vals = {k: v[:, None] for k, v in draws.items() if k != "sigma_obs"}
    over = {k: v for k, v in kw.items() if k != "group"}
    pd = np.asarray(detection_probability(lrfcal.with_params(scene, **over, **vals), RANGES))
    lo, hi = np.quantile(pd, [0.025, 0.975], axis=0)
    np.testing.assert_allclose(ds.p_detect_lo.values, lo, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ds.p_detect_hi.values, hi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ds.p_detect.values, pd.mean(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ds.p_detect_var_epistemic.values, pd.var(0), atol=1e-12)
    share = ds.attrs["p_detect_band_sorted_share"]
    assert share == 1.0 if skip else share < 1.0


def test_the_text_budget_names_the_identified_product(posterior):
    """The budget's ``log_identified`` input is printed as the product it stands for
    (the first-order index of ln x is that of x), never as the internal variable name."""
    ds = lrfcal.forecast(posterior, None, RANGES[::4], visibility_km=[5.0])
    assert "log_identified" in ds.parameter.values  # the dataset keeps the variable name
    line = [ln for ln in format_forecast(ds).splitlines() if ln.startswith("Uncertainty budget")]
    assert len(line) == 1 and "C*rho*cos_phi " in line[0] and "log_identified" not in line[0]
