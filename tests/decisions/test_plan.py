"""lrfcal.decisions.plan: candidate trials ranked by expected information.

References:

* a linear-Gaussian case where every answer is closed-form: (g, y) jointly Gaussian,
  E[Var(g|y)] = Var g − Cov(g, y)²/Var y and EIG = ½ log(1 + Var μ/σ²) (the Gaussian
  conditioning formulas); nested MC must reach them within its Monte Carlo error
  (spread of independent replications);
* the Bayes-linear bound: for any model, the best *linear* estimator's mean squared
  error bounds E_y[Var(g|y)] from above, so the nested-MC variance reduction is at
  least the linear one, up to Monte Carlo error, on reference problem (a);
* the simulation study (slow): adding the top-ranked candidate must shrink the
  forecast interval more than adding a random one, over 20 simulated datasets of
  reference problem (a) (lrfcal.inference.simulate, truth C = 0.3, ρ = 0.21, cos φ = 0.5),
  each recalibrated with MAP + Laplace; one-sided paired t-test at level 0.05.
"""

import jax
import numpy as np
import pytest

import lrfcal
from lrfcal.cli import main
from lrfcal.decisions.plan import linear_scores, nmc_scores, plan
from lrfcal.decisions.target import load_candidates, parse_target
from lrfcal.errors import PlanError

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

CANDIDATES = "data/plan_candidates_example.csv"
TARGET = "rmax:visibility_km=10"
KW = {"max_draws": 600, "inner_draws": 300, "outer_draws": 300}


@pytest.fixture(scope="session")
def ranked(ref_posterior, ref_scene, data_dir):
    f = data_dir.parent / CANDIDATES
    return {
        m: plan(ref_posterior, ref_scene, f, target=TARGET, method=m, **KW)
        for m in ("nmc", "linear")
    }


def test_nmc_reaches_the_gaussian_closed_form():
    """(g, u) Gaussian with corr 0.6, y = u + σε: nested MC against the formulas."""
    vg, vu, r, s2 = 9e-4, 4e-4, 0.6, 1e-3
    c = r * np.sqrt(vg * vu)
    want_var = vg - c * c / (vu + s2)
    want_eig = 0.5 * np.log1p(vu / s2)
    m = n = 3000
    kind, shots = np.array([0]), np.array([0.0])
    var, eig, eig_se = [], [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        x = rng.multivariate_normal([0.0, 8.0], [[vg, c], [c, vu]], size=m + n)
        sig = np.full(m + n, np.sqrt(s2))
        res = nmc_scores(x[:m, 1:], x[m:, 1:], sig[:m], sig[m:], x[:m, 0], kind, shots, seed)
        var.append(res["var_after"][0])
        eig.append(res["eig"][0])
        eig_se.append(res["eig_se"][0])
        lin = linear_scores(x[:, 1:], sig, x[:, 0], kind, shots)  # exact here, up to sampling
        assert lin["eig"][0] == pytest.approx(want_eig, rel=0.1)
    se = np.std(var, ddof=1) / np.sqrt(len(var))
    assert abs(np.mean(var) - want_var) < 4 * se + 0.01 * want_var  # 1 %: the O(1/M) bias
    se = np.std(eig, ddof=1) / np.sqrt(len(eig))
    assert abs(np.mean(eig) - want_eig) < 4 * se
    assert np.mean(eig_se) == pytest.approx(np.std(eig, ddof=1), rel=0.6)  # se is honest


def test_linear_is_conservative_and_close_to_nmc(ranked):
    """Bayes-linear reduction ≤ nested MC (+ 4 se) for every candidate; for point rows
    (nearly linear in θ) the information gains agree within 4 se + 10 % (the stated
    linearisation allowance). Trial rows' Gaussian EIG is not checked here: near
    saturation it overstates (next test)."""
    nmc, lin = ranked["nmc"], ranked["linear"]
    # resolution: 0.1 % of Var[g]; Var[g] itself is known from 600 draws only to
    # sqrt(2/600) = 6 %, and heavy-tailed scores of saturated trials (P_d = 1 but for a
    # few draws) have Monte Carlo errors their standard error does not see
    floor = 1e-3 * float(nmc.var_before[0])
    se = nmc.score_se.values
    assert np.all(lin.score.values <= nmc.score.values + 4 * se + floor)
    point = np.array(["point" in d for d in nmc.description.values])
    gap = np.abs(lin.eig.values - nmc.eig.values)[point]
    assert np.all(gap <= 4 * nmc.eig_se.values[point] + 0.1 * lin.eig.values[point])
    # the same best candidate: the clear-day trial at 3300 m, 40 shots (the P_d
    # transition of the clear condition, where a count says most about C·ρ·cos φ)
    best = {m: str(ds.name.values[ds["rank"].values == 1][0]) for m, ds in ranked.items()}
    assert best == {"nmc": "trial_clear_3300m", "linear": "trial_clear_3300m"}


def test_nmc_trial_rows_match_exact_enumeration(ref_posterior, ref_scene, tmp_path):
    """A trial's outcome takes shots + 1 values, so given the inner and outer draws the
    nested-MC targets are finite sums: E_y[Var_w(g)] and E[log p(y|θ_n) − log mean_m
    p(y|θ_m)] with y summed over its binomial support. P_d and R_max per draw are
    computed here independently (lrfcal.with_params, detection_probability_reported,
    max_range). plan sums a trial's outcome over its support too (no outcome noise),
    so plain nested MC (no control variate) must match to rounding (rel. 1e-8)."""
    from scipy.stats import binom

    from lrfcal.decisions.plan import parameter_draws
    from lrfcal.inference.observation_model import detection_probability_reported

    rows = [("clear", 3300.0), ("haze", 2300.0), ("mist", 1570.0)]  # transition, saturated
    f = tmp_path / "c.csv"
    f.write_text("condition,range_m,shots\n" + "".join(f"{c},{r},40\n" for c, r in rows))
    ds = plan(ref_posterior, ref_scene, f, target=TARGET, control=False, **KW)
    theta, layout = parameter_draws(ref_posterior, max_draws=KW["max_draws"])
    assert [n for n, _, _ in layout] == ["C", "rho", "alpha_per_km", "cos_phi", "sigma_obs"]
    x = np.exp(theta)
    c, rho, cphi = x[:, 0], x[:, 1], x[:, 5]
    g = np.log(np.asarray(lrfcal.max_range(lrfcal.with_params(
        ref_scene, C=c, rho=rho, cos_phi=cphi, visibility_km=10.0)).range_m))  # fmt: skip
    m, n = KW["inner_draws"], KW["outer_draws"]
    inner, outer = slice(0, m), slice(m, m + n)
    ys = np.arange(41)
    for k, (cond, r) in enumerate(rows):
        alpha = x[:, 2 + ["clear", "haze", "mist"].index(cond)]
        s = lrfcal.with_params(ref_scene, C=c, rho=rho, cos_phi=cphi, alpha_per_km=alpha)
        p = np.clip(np.asarray(detection_probability_reported(s, r)), 1e-12, 1 - 1e-12)
        lik_in = binom.pmf(ys[:, None], 40, p[inner][None])  # (y, M)
        p_y = binom.pmf(ys[:, None], 40, p[outer][None]).mean(axis=1)  # outcome law
        w = lik_in / lik_in.sum(axis=1, keepdims=True)
        gi = g[inner]
        var_y = w @ gi**2 - (w @ gi) ** 2
        want_var = np.sum(p_y * var_y)
        assert float(ds.var_after[k]) == pytest.approx(want_var, rel=1e-8, abs=1e-15)
        lik_out = binom.pmf(ys[:, None], 40, p[outer][None])  # (y, N)
        mix = lik_in.mean(axis=1)
        want_eig = np.mean(np.sum(lik_out * (np.log(lik_out + 1e-300) - np.log(mix)[:, None]), 0))
        assert float(ds.eig[k]) == pytest.approx(want_eig, rel=1e-8, abs=1e-12)
    assert float(np.var(g[inner])) == pytest.approx(float(ds.var_before[0]), rel=1e-9)


def test_repeated_observation_still_informs(ranked, ref_posterior, ref_scene, tmp_path):
    """A point row at 'clear' repeats the kind of row the data hold eight of: still
    positive information (a ninth row narrows the clear-day R_max: Var μ > 0), and
    nested MC tells it apart from 0 (more than 2 s.e.: not printed as '≈ 0')."""
    f = tmp_path / "c.csv"
    f.write_text("condition\nclear\n")
    for method in ("linear", "nmc"):
        ds = plan(ref_posterior, ref_scene, f, target="eig", method=method, **KW)
        assert float(ds.eig[0]) > 2 * float(ds.score_se[0]) + 1e-6
        assert not bool(ds.within_mc_error[0])
    lin = ranked["linear"]
    i = list(lin.name.values).index("max_range_clear")
    assert float(lin.score[i]) > 0


def test_ranking_invariant_to_row_order(ranked, ref_posterior, ref_scene, data_dir, tmp_path):
    src = (data_dir.parent / CANDIDATES).read_text().splitlines()
    head = [ln for ln in src if ln.startswith("#")]
    rows = [ln for ln in src if not ln.startswith("#")]
    f = tmp_path / "reversed.csv"
    f.write_text("\n".join([*head, rows[0], *rows[:0:-1]]) + "\n")
    ds = plan(ref_posterior, ref_scene, f, target=TARGET, method="nmc", **KW)
    ref = ranked["nmc"]
    got = dict(zip(ds.name.values, ds.score.values, strict=True))
    want = dict(zip(ref.name.values, ref.score.values, strict=True))
    assert got.keys() == want.keys()
    np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-9, atol=0)
    order = [str(x) for x in ds.name.values[np.argsort(ds["rank"].values)]]
    assert order == [str(x) for x in ref.name.values[np.argsort(ref["rank"].values)]]


def test_parse_target(ref_scene, ref_posterior):
    t = parse_target("r_pd:0.9,visibility_km=10,condition=haze", ref_scene, ref_posterior)
    assert (t.kind, t.p, t.fields, t.group) == ("r_pd", 0.9, (("visibility_km", 10.0),),
                                                (("condition", "haze"),))  # fmt: skip
    assert parse_target("eig").is_variance is False
    for bad, why in [
        ("rmax:visibility_km", "KEY=VALUE"),
        ("r_pd:1.5", "(0, 1)"),
        ("r_pd", "detection probability"),
        ("rmax:condition=fog", "fog"),
        ("eig:visibility_km=3", "no arguments"),
        ("sd", "unknown quantity"),
        ("rmax:visibility_km=-1", "out of range"),
    ]:
        with pytest.raises(PlanError, match=".*" + why.replace("(", r"\(").replace(")", r"\)")):
            parse_target(bad, ref_scene, ref_posterior)


@pytest.mark.parametrize(
    "text, where",
    [
        ("condition,max_range_m\nclear,3000\n", "column 'max_range_m': an observed value"),
        ("condition,range_m,shots\nclear,3000,\n", "row 2, column 'shots': empty"),
        ("condition,range_m,shots\nclear,3000,2.5\n", "row 2, column 'shots'"),
        ("condition\nfog\n", "row 2, column 'condition': 'fog'"),
        ("condition,colour\nclear,red\n", "column 'colour': unknown column"),
        (
            "condition,visibility_km\nclear,10\n",
            "column 'visibility_km': condition 'clear' is a calibrated condition",
        ),
        ("condition\nfog\n", "needs its visibility_km or extinction_per_km"),
        ("name,condition\na,\n", "row 2, column 'condition': empty group label; a trial"),
        ("condition,visibility_km,extinction_per_km\n,2,0.5\n", "stated twice"),
        ("# only a comment\n", "no candidate rows"),
    ],
)
def test_bad_candidate_file_exit_2(ref_posterior_path, tmp_path, capsys, text, where):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    rc = main(["plan", str(ref_posterior_path), "--candidates", str(f)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("error: ")
    assert where in err and "bad.csv" in err


def test_trial_needs_noise_model(ref_posterior, models_dir, tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("condition,range_m,shots\nclear,3000,40\n")
    hard = lrfcal.load_scene(models_dir / "kruapech2010_min_power.toml")
    with pytest.raises(PlanError, match="threshold_factor"):
        plan(ref_posterior, hard, f, **KW)


def test_cli_outputs(ref_posterior_path, data_dir, tmp_path, capsys):
    import pandas as pd

    out, fig = tmp_path / "plan.csv", tmp_path / "plan.png"
    argv = ["plan", str(ref_posterior_path), "--candidates", str(data_dir.parent / CANDIDATES),
            "--target", TARGET, "--top", "3", "--max-draws", "600", "--inner-draws", "300",
            "--outer-draws", "300", "--out", str(out), "--plot", str(fig)]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "trial_clear_3300m" in text and len(text.splitlines()) >= 5
    df = pd.read_csv(out, comment="#")
    assert list(df["rank"]) == list(range(1, 16)) and fig.stat().st_size > 0
    rc = main([*argv[:-4], "--target", "rmax:nonsense=1"])
    assert rc == 2 and "nonsense" in capsys.readouterr().err
    pool = int(
        np.prod(
            [
                v
                for k, v in lrfcal.read_posterior(ref_posterior_path)["posterior"].sizes.items()
                if k in ("chain", "draw")
            ]
        )
    )
    assert main([*argv[:4], "--inner-draws", str(pool + 1)]) == 2  # more than the pool holds
    assert f"inner_draws {pool + 1}: the posterior has only {pool} draws" in capsys.readouterr().err


def test_load_candidates_kinds(ref_posterior, data_dir):
    c = load_candidates(data_dir.parent / CANDIDATES, ref_posterior)
    assert c.n == 15 and list(c.obs.kind[:4]) == [0, 0, 0, 2]
    assert c.describe(3) == "trial 3000 m x 40 condition=clear"
    assert c.obs.groups["condition"][1] == ("clear", "haze", "mist")


# ------------------------------------------------------------------ new weather
VIS_NEW = 2.0  # km: R_max about 1.44 km there (5-95 %: 1.39-1.50 km)


def test_new_condition_by_visibility_matches_brute_force(ref_posterior, ref_scene, tmp_path):
    """A row with no condition and visibility_km = 2 is a trial at that known extinction
    (α = the stated value, as forecast --visibility-km sets it). Its information on
    C·ρ·cos φ is nonzero: a known α lets the outcome speak to the product alone.
    References, computed here from draws through lrfcal.with_params(visibility_km=2)
    (the forecast route; not plan's α injection): the trial's nested-MC targets by
    exact enumeration of its binomial support (as above, rel. 1e-8), and the point
    row's Bayes-linear scores by the Gaussian conditioning formulas."""
    from scipy.stats import binom

    from lrfcal.decisions.plan import parameter_draws
    from lrfcal.inference.observation_model import detection_probability_reported

    f = tmp_path / "new.csv"
    f.write_text(
        "name,condition,visibility_km,range_m,shots\n"
        f"trial_2km,,{VIS_NEW},1440,40\npoint_2km,,{VIS_NEW},,\n"
    )
    ds = plan(ref_posterior, ref_scene, f, target=TARGET, control=False, **KW)
    lin = plan(ref_posterior, ref_scene, f, target=TARGET, method="linear", **KW)
    assert list(ds.alpha.values) == ["stated", "stated"]
    theta, _ = parameter_draws(ref_posterior, max_draws=KW["max_draws"])
    x = np.exp(theta)
    kw = {"C": x[:, 0], "rho": x[:, 1], "cos_phi": x[:, 5]}
    g = np.log(np.asarray(lrfcal.max_range(lrfcal.with_params(
        ref_scene, **kw, visibility_km=10.0)).range_m))  # fmt: skip
    s2 = lrfcal.with_params(ref_scene, **kw, visibility_km=VIS_NEW)
    m, n = KW["inner_draws"], KW["outer_draws"]
    inner, outer = slice(0, m), slice(m, m + n)
    # the trial: enumeration of y = 0..40
    p = np.clip(np.asarray(detection_probability_reported(s2, 1440.0)), 1e-12, 1 - 1e-12)
    ys = np.arange(41)[:, None]
    lik_in, lik_out = binom.pmf(ys, 40, p[inner][None]), binom.pmf(ys, 40, p[outer][None])
    w = lik_in / lik_in.sum(axis=1, keepdims=True)
    var_y = w @ g[inner] ** 2 - (w @ g[inner]) ** 2
    want_var = np.sum(lik_out.mean(axis=1) * var_y)
    mix = lik_in.mean(axis=1)
    want_eig = np.mean(np.sum(lik_out * (np.log(lik_out + 1e-300) - np.log(mix)[:, None]), 0))
    assert float(ds.var_after[0]) == pytest.approx(want_var, rel=1e-8)
    assert float(ds.eig[0]) == pytest.approx(want_eig, rel=1e-8)
    assert want_eig > 0.1 and float(ds.eig[0]) > 5 * float(ds.eig_se[0])
    # the point row: (g, μ) jointly Gaussian, μ = log R_max at 2 km, y = μ + σ_obs·ε
    mu = np.log(np.asarray(lrfcal.max_range(s2).range_m))
    sig = x[:, -1]
    cov = np.mean((g - g.mean()) * (mu - mu.mean()))
    want_drop = cov**2 / (np.var(mu) + np.mean(sig**2))
    want_eig = 0.5 * np.log1p(np.var(mu) * np.mean(sig**-2.0))
    assert float(lin.score[1]) == pytest.approx(want_drop, rel=1e-6)
    assert float(lin.eig[1]) == pytest.approx(want_eig, rel=1e-6)
    # Kim et al. (2001): α = 3.912/V·(λ/550 nm)^(−q), q = 0.16·V + 0.34 for 1 < V < 6 km
    lam = float(ref_scene.params["wavelength_m"])
    kim = 3.912 / VIS_NEW * (lam / 550e-9) ** -(0.16 * VIS_NEW + 0.34)
    np.testing.assert_allclose(lin.alpha_per_km_stated, kim, rtol=1e-12)


def test_new_condition_in_the_cli_table(ref_posterior_path, tmp_path, capsys):
    """A new label with a stated extinction and a calibrated row side by side: the
    printed table and the CSV say which α each used."""
    import pandas as pd

    f, out = tmp_path / "c.csv", tmp_path / "p.csv"
    f.write_text("name,condition,extinction_per_km\nfog_day,fog,1.5\nclear_day,clear,\n")
    argv = ["plan", str(ref_posterior_path), "--candidates", str(f), "--target", "eig",
            "--max-draws", "600", "--inner-draws", "300", "--outer-draws", "300",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    row = next(ln for ln in text.splitlines() if "fog_day" in ln)
    assert "stated" in row and "condition=fog extinction_per_km=1.5" in row
    assert "calibrated" in next(ln for ln in text.splitlines() if "clear_day" in ln)
    df = pd.read_csv(out, comment="#").set_index("name")
    assert df.loc["fog_day", "alpha"] == "stated" and df.loc["clear_day", "alpha"] == "calibrated"
    assert df.loc["fog_day", "alpha_per_km_stated"] == pytest.approx(1.5, rel=1e-12)


@pytest.mark.slow
def test_new_condition_from_the_population(ref_scene, data_dir, tmp_path):
    """α partially pooled over conditions (lognormal α: log α_new = log centre + τ·z):
    a row naming a new condition without a visibility draws α from the population.
    References: per draw log α_new − log centre = τ·z with z ~ N(0, 1) independent of
    the draws, so over n draws its mean is 0 within 4·sd/√n and its variance E[τ²]
    within 4·√(2/n) relative (normal z; the Laplace draws' τ is nearly constant);
    two rows with the same new label share one α (equal scores), two new labels are
    independent (|corr| < 4/√n)."""
    from lrfcal.decisions.plan import parameter_draws, stated_alpha
    from lrfcal.inference.priors import parse_priors

    obs = lrfcal.load_observations(data_dir / "ref_a_kruapech_visibility.csv")
    priors = parse_priors({
        "C": {"dist": "uniform", "low": 0.01, "high": 1.0},
        "rho": {"dist": "truncnormal", "loc": 0.21, "scale": 0.03, "low": 0.01, "high": 1.0},
        "cos_phi": {"dist": "uniform", "low": 0.2, "high": 1.0},
        "alpha_per_km": {"dist": "lognormal", "loc": -1.5, "scale": 1.5, "per": "condition",
                         "pool": "partial"},
        "sigma_obs": {"dist": "halfnormal", "scale": 0.2},
    })  # fmt: skip
    with jax.numpy_dtype_promotion("standard"):
        post = lrfcal.calibrate(ref_scene, obs, priors, sampler="map", laplace_draws=2000,
                                seed=0, progress=False, prior_draws=1)  # fmt: skip
    f = tmp_path / "c.csv"
    f.write_text("name,condition,visibility_km\nclear,clear,\nnew_a,,\nfog,fog,\nfog2,fog,\n"
                 "vis2,,2\n")  # fmt: skip
    ds = plan(post, ref_scene, f, target="eig", method="linear", max_draws=None)
    assert list(ds.alpha.values) == ["calibrated", "population", "population", "population",
                                      "stated"]  # fmt: skip
    assert float(ds.eig[2]) == float(ds.eig[3])
    cands = load_candidates(f, post)
    theta, layout = parameter_draws(post, max_draws=None, new_alpha=stated_alpha(ref_scene, cands))
    i = [n for n, _, _ in layout].index("alpha_per_km")
    start = sum(size for _, _, size in layout[:i])
    new_a, fog = theta[:, start + 3], theta[:, start + 4]  # after clear, haze, mist
    flat = post["posterior"].to_dataset().stack(s=("chain", "draw"))
    # the same seeded order as parameter_draws (every draw kept)
    order = np.random.default_rng(0).choice(flat.sizes["s"], flat.sizes["s"], replace=False)
    centre = np.log(flat["alpha_per_km_pop"].values[order])
    tau2 = np.mean(flat["alpha_per_km_tau"].values ** 2)
    n = theta.shape[0]
    for col in (new_a, fog):
        d = col - centre
        assert abs(d.mean()) < 4 * d.std() / np.sqrt(n)
        assert np.var(d) == pytest.approx(tau2, rel=4 * np.sqrt(2 / n))
    assert abs(np.corrcoef(new_a - centre, fog - centre)[0, 1]) < 4 / np.sqrt(n)


# ------------------------------------------------------------ Monte Carlo error
def _reordered(post, order):
    """The posterior with its draws stored in another order (every variable alike)."""
    import xarray as xr

    ds = post["posterior"].to_dataset()
    c, d = ds.sizes["chain"], ds.sizes["draw"]
    new = {}
    for k, v in ds.data_vars.items():
        flat = v.values.reshape(c * d, *v.shape[2:])[order]
        new[k] = (v.dims, flat.reshape(v.shape))
    out = post.copy()
    out["posterior"] = xr.DataTree(xr.Dataset(new, coords=ds.coords, attrs=ds.attrs))
    return out


def test_draw_order_does_not_matter(ranked, ref_posterior, ref_scene, data_dir):
    """A posterior is a set of draws: stored sorted by C (the extreme of MCMC
    autocorrelation, one end of the ridge first), the plan must agree with the
    unsorted one within Monte Carlo error (4 s.e. of the difference, each plan's
    own s.e.), for every candidate."""
    c = ref_posterior["posterior"]["C"].values.ravel()
    post = _reordered(ref_posterior, np.argsort(c))
    ds = plan(post, ref_scene, data_dir.parent / CANDIDATES, target=TARGET, **KW)
    ref = ranked["nmc"]
    gap = np.abs(ds.score.values - ref.score.values)
    tol = 4 * np.hypot(ds.score_se.values, ref.score_se.values) + 1e-3 * float(ref.var_before[0])
    assert np.all(gap <= tol), ds.name.values[gap > tol]


@pytest.mark.slow
def test_se_covers_the_spread_between_seeds(ref_posterior, ref_scene, tmp_path):
    """8 seeds (each a new random split of the draws into inner and outer, and new
    outcome noise). Per candidate k the sample sd s_k of the 8 scores against the mean
    reported s.e. se_k: if se_k is the sd of one estimate, s_k²/se_k² ~ χ²₇/7, and the
    mean of that ratio over candidates is at worst (all candidates perfectly correlated)
    χ²₇/7 too; P(χ²₇/7 > 1.5²) = 0.028, so an RMS ratio above 1.5 says the s.e. misses
    spread. Below: one candidate's s_k/se_k under 0.1 (P(χ²₇/7 < 0.01) = 7e-7 for
    independent replications) says the seed does not resample what the s.e. describes
    (the draws' split or the outcome is fixed whatever the seed). Both
    scores: the variance reduction (control variate) and the EIG."""
    f = tmp_path / "c.csv"
    f.write_text(
        "condition,range_m,shots\nclear,,\nhaze,,\nclear,3300,40\nhaze,2550,40\nmist,1570,10\n"
    )
    kw = {"max_draws": 600, "inner_draws": 150, "outer_draws": 150}
    for target in (TARGET, "eig"):
        runs = [plan(ref_posterior, ref_scene, f, target=target, seed=s, **kw) for s in range(8)]
        score = np.array([r.score.values for r in runs])
        se = np.array([r.score_se.values for r in runs]).mean(axis=0)
        each = score.std(axis=0, ddof=1) / se
        assert np.sqrt(np.mean(each**2)) <= 1.5, (target, each)
        assert each.min() >= 0.1, (target, each)


def test_scores_within_mc_error_print_as_zero(ranked, tmp_path):
    """Variance reductions and information gains cannot be negative: an estimate within
    2 s.e. of 0 prints as '≈ 0' (table and plot), never as a negative number; the CSV
    keeps the raw estimate and its s.e."""
    import pandas as pd

    from lrfcal.decisions.plan import format_plan, plot_plan, write_plan

    for ds in ranked.values():
        zero = ds.score.values <= 2 * ds.score_se.values
        assert np.array_equal(ds.within_mc_error.values, zero)
        text = format_plan(ds)
        body = text.splitlines()[2 : 2 + ds.sizes["candidate"]]
        for ln in body:
            cells = ln.split()
            name = cells[1]
            i = list(ds.name.values).index(name)
            if zero[i]:
                assert "≈ 0" in ln
            numbers = [float(c.rstrip("%")) for c in cells[2:7] if c[:1] in "-0123456789"]
            assert min(numbers, default=0.0) >= 0, ln
        out = tmp_path / f"{ds.attrs['method']}.csv"
        write_plan(ds, out)
        df = pd.read_csv(out, comment="#")
        np.testing.assert_array_equal(np.sort(df.score), np.sort(ds.score.values))
        widths = [p.get_width() for p in plot_plan(ds).axes[0].patches]
        assert min(widths) >= 0
    # the nested-MC fixture has such rows (a saturated trial: no information)
    assert ranked["nmc"].within_mc_error.values.any()


# ----------------------------------------------------------------- the simulation study
SIM_TRUTH = {"C": 0.3, "rho": 0.21, "cos_phi": 0.5}
SIM_CONDITIONS = [("clear", 0.05), ("haze", 0.25), ("mist", 0.8)]
SIM_DATASETS = 20


def _forecast_width(post, scene) -> float:
    """Width of the central 95 % interval of the model R_max at visibility 10 km [m]
    (draws through lrfcal.max_range: not plan's code)."""
    from lrfcal.forecasting.request import posterior_draws

    d = posterior_draws(post, {"condition": "clear"})
    s = lrfcal.with_params(scene, C=d["C"], rho=d["rho"], cos_phi=d["cos_phi"], visibility_km=10.0)
    lo, hi = np.quantile(np.asarray(lrfcal.max_range(s).range_m), [0.025, 0.975])
    return float(hi - lo)


def _outcome_row(scene, cands, i, seed) -> dict:
    """The simulated result of candidate i under the truth (lrfcal.inference.simulate)."""
    from lrfcal.inference.simulate import simulate

    cond = cands.obs.groups["condition"][1][cands.obs.groups["condition"][0][i]]
    ext = dict(SIM_CONDITIONS)[cond]
    if cands.obs.kind[i] == 2:
        trial = {"trials": [float(cands.obs.range_m[i])], "shots": int(cands.obs.shots[i])}
        rows, _ = simulate(scene, 0, seed=seed, conditions=[(cond, ext)], truth=SIM_TRUTH, **trial)
    else:
        rows, _ = simulate(scene, 1, seed=seed, conditions=[(cond, ext)], truth=SIM_TRUTH)
    return rows[0]


@pytest.mark.slow
def test_top_candidate_shrinks_the_forecast_more_than_a_random_one(
    ref_scene, models_dir, data_dir, tmp_path, record_property
):
    """20 datasets of reference problem (a) (4 rows per condition, lrfcal.inference.simulate),
    each calibrated by MAP + Laplace (1000 draws, the same seed before and after, so the
    interval ratio is not Laplace noise), planned (nested MC, target R_max at 10 km),
    extended by the simulated outcome of the top-ranked or of a uniformly random
    candidate, and recalibrated. The shrink is 1 − width after / width before of the
    95 % interval of R_max at 10 km. One-sided paired t-test, level 0.05."""
    from scipy.stats import ttest_rel

    from lrfcal.inference.priors import load_priors
    from lrfcal.inference.simulate import simulate, write_csv_atomic

    priors = load_priors(models_dir / "kruapech2010_priors.toml")
    cand_path = data_dir.parent / CANDIDATES
    kw = {"sampler": "map", "laplace_draws": 1000, "seed": 0, "progress": False}
    kw["prior_draws"] = 1
    rng = np.random.default_rng(2026)

    def fit(rows, name):
        write_csv_atomic(rows, tmp_path / name)
        obs = lrfcal.load_observations(tmp_path / name)
        return lrfcal.calibrate(ref_scene, obs, priors, **kw)

    top, rand, picked = [], [], []
    for d in range(SIM_DATASETS):
        rows, _ = simulate(ref_scene, 4, seed=100 + d, sigma_obs=0.05,
                           conditions=SIM_CONDITIONS, truth=SIM_TRUTH)  # fmt: skip
        post = fit(rows, f"d{d}.csv")
        cands = load_candidates(cand_path, post)
        ds = plan(post, ref_scene, cands, target=TARGET, inner_draws=500, outer_draws=500)
        best = int(np.flatnonzero(ds["rank"].values == 1)[0])
        other = int(rng.integers(cands.n))
        w0 = _forecast_width(post, ref_scene)
        shrink = []
        for j, i in enumerate((best, other)):
            new = _outcome_row(ref_scene, cands, i, seed=10_000 + 2 * d + j)
            shrink.append(1 - _forecast_width(fit([*rows, new], f"d{d}_{j}.csv"), ref_scene) / w0)
        top.append(shrink[0])
        rand.append(shrink[1])
        picked.append(cands.names[best])
    top, rand = np.array(top), np.array(rand)
    p = ttest_rel(top, rand, alternative="greater").pvalue
    diff, diff_se = np.mean(top - rand), np.std(top - rand, ddof=1) / np.sqrt(top.size)
    figure = (
        f"plan simulation study ({SIM_DATASETS} datasets): mean shrink of the 95 % R_max "
        f"interval at 10 km, top-ranked {top.mean():.2%} vs random {rand.mean():.2%} "
        f"(paired difference {diff:.2%} ± {diff_se:.2%}, "
        f"one-sided p = {p:.2g}); top picks: {sorted(set(picked))}"
    )
    print(figure)
    record_property("plan_simulation", figure)
    assert p < 0.05
