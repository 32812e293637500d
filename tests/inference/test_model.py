"""The inference core: spec + data, no recompilation on new data of the same
structure, one observation model, nothing silently dropped, priors open at 0,
``newton_steps`` reachable, options checked before anything compiles.

Compilations are counted with JAX's own monitoring events (one
``/jax/core/compile/backend_compile_duration`` event per XLA compilation), so "no
recompile" means no XLA program was built at all, not just that a Python cache hit.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DATA, MODELS

import lrfcal
from lrfcal.errors import CalibrationError, OptionError
from lrfcal.inference.calibrate import calibrate
from lrfcal.inference.model import build_problem, predict_rows
from lrfcal.inference.observations import load_observations
from lrfcal.inference.priors import parse_priors
from lrfcal.inference.samplers import core as samplers
from lrfcal.physics.rmax import max_range
from lrfcal.scene.scene import with_params

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

SCENE = MODELS / "kruapech2010.toml"
PRIORS = MODELS / "kruapech2010_priors.toml"
REF_A = DATA / "ref_a_kruapech_visibility.csv"
TINY = {"chains": 2, "warmup": 60, "draws": 60, "progress": False}


@pytest.fixture(scope="module")
def ref():
    return lrfcal.load_scene(SCENE), load_observations(REF_A), lrfcal.load_priors(PRIORS)


def _perturbed_copy(src, dst, factor: float, seed: int):
    """The same CSV (same kinds, groups and columns) with new range values."""
    rng = np.random.default_rng(seed)
    lines = [ln for ln in src.read_text().splitlines() if not ln.startswith("#")]
    header = lines[0].split(",")
    col = header.index("max_range_m")
    out = [lines[0]]
    for ln in lines[1:]:
        cells = ln.split(",")
        cells[col] = f"{float(cells[col]) * factor * np.exp(0.02 * rng.standard_normal()):.2f}"
        out.append(",".join(cells))
    dst.write_text("\n".join(out) + "\n")


# ------------------------------------------------------------------ (1) no recompilation
def test_new_data_of_the_same_structure_does_not_recompile(ref, tmp_path, compiles):
    scene, obs, priors = ref
    first = calibrate(scene, obs, priors, seed=0, **TINY)
    _perturbed_copy(REF_A, tmp_path / "other.csv", 0.9, seed=1)
    other = load_observations(tmp_path / "other.csv")
    assert not np.allclose(other.max_range_m, obs.max_range_m)
    before = dict(samplers.trace_counts)
    with compiles as c:
        second = calibrate(scene, other, priors, seed=1, **TINY)
    assert samplers.trace_counts == before
    assert c.n == 0, f"{c.n} XLA compilations on new data of the same structure"
    # and the new data were used: the posterior moved with the ranges (0.9x shorter)
    k1 = float(first["posterior"]["log_identified"].mean())
    k2 = float(second["posterior"]["log_identified"].mean())
    assert k2 < k1
    assert second.attrs["data_sha256"] != first.attrs["data_sha256"]
    # the forecast chunk, too: a second posterior of the same structure compiles nothing
    ranges = np.linspace(500.0, 6000.0, 12)
    f1 = lrfcal.forecast(first, scene, ranges_m=ranges, visibility_km=[5.0, 10.0])
    with compiles as c:
        f2 = lrfcal.forecast(second, scene, ranges_m=ranges, visibility_km=[5.0, 10.0])
    assert c.n == 0, f"{c.n} XLA compilations in a second forecast"
    assert not np.allclose(f1["p_detect"].values, f2["p_detect"].values)


# ------------------------------------------------------------------ (3) nothing dropped
def _csv(tmp_path, text):
    p = tmp_path / "obs.csv"
    p.write_text(text)
    return load_observations(p)


def test_a_column_that_fixes_a_parameter_with_a_prior_is_an_error(ref, tmp_path):
    scene, _, _ = ref
    obs = _csv(tmp_path, "max_range_m,target.reflectance\n3000,0.05\n4000,0.9\n")
    priors = parse_priors({"rho": {"dist": "uniform", "low": 0.01, "high": 1.0}})
    with pytest.raises(CalibrationError, match=r"obs.csv: column 'target.reflectance': rho"):
        build_problem(scene, obs, priors)
    obs = _csv(tmp_path, "max_range_m,cos_incidence\n3000,0.5\n4000,0.9\n")
    priors = parse_priors({"cos_phi": {"dist": "uniform", "low": 0.2, "high": 1.0}})
    with pytest.raises(CalibrationError, match=r"column 'cos_incidence': cos_phi"):
        build_problem(scene, obs, priors)


def test_default_priors_leave_a_parameter_the_rows_fix_to_the_rows(ref, tmp_path):
    """ρ = 0.05 and ρ = 0.9 rows must predict different ranges (R_max grows with ρ)."""
    scene, _, _ = ref
    obs = _csv(tmp_path, "max_range_m,target.reflectance\n3000,0.05\n4000,0.9\n")
    problem = build_problem(scene, obs, None)
    assert "rho" not in problem.priors
    draws = {
        "C": jnp.asarray(0.3),
        "cos_phi": jnp.asarray(0.5),
        "alpha_per_km": jnp.asarray(0.1),
        "sigma_obs": jnp.asarray(0.1),
    }
    u = predict_rows(problem.spec, problem.data, draws)["point"]
    s = with_params(scene, C=0.3, cos_phi=0.5, alpha_per_km=0.1)
    for i, rho in enumerate((0.05, 0.9)):
        r = float(max_range(with_params(s, rho=rho)).range_m)
        np.testing.assert_allclose(np.exp(u[i]), r, rtol=1e-12)
    assert float(u[1]) > float(u[0])


def test_a_map_start_that_fails_is_recorded_and_printed(ref, monkeypatch, capsys):
    scene, obs, priors = ref
    monkeypatch.setattr(samplers, "MAP_MAX_STEPS", 1)
    dt = calibrate(scene, obs, priors, seed=0, **TINY)
    info = json.loads(dt.attrs["map_start"])
    assert info == {"converged": False, "steps": 1}
    assert "MAP start did not converge" in capsys.readouterr().err


# ------------------------------------------------------------------ (5) priors open at 0
def test_priors_open_at_zero_are_accepted_and_never_draw_zero(ref):
    scene, obs, _ = ref
    priors = parse_priors(
        {
            "C": {"dist": "uniform", "low": 0.0, "high": 1.0},
            "rho": {"dist": "truncnormal", "loc": 0.21, "scale": 0.03, "low": 0.0, "high": 1.0},
            "cos_phi": {"dist": "uniform", "low": 0.0, "high": 1.0},
            "alpha_per_km": {
                "dist": "lognormal",
                "loc": {"clear": -2.81, "haze": -1.51, "mist": -0.105},
                "scale": 0.3,
                "per": "condition",
            },
        }
    )
    dt = calibrate(scene, obs, priors, seed=0, **TINY)
    for v in ("C", "rho", "cos_phi"):
        x = dt["posterior"][v].values
        assert np.all(x > 0) and np.all(x <= 1), v
        assert np.all(dt["prior"][v].values > 0), v
    assert np.all(np.isfinite(dt["log_likelihood"]["max_range_m"].values))


def test_ridge_density_is_exact_with_an_open_support():
    """The ridge map with uniform(0, 1) priors: the pushforward of the flat density times
    the Jacobian integrates to the prior mass. Checked through the prior model: the
    ridge-coordinate MAP of the prior alone is not needed; instead compare the log
    density at a point with the analytic one (uniform(0,1)² × uniform(0,1): log p = 0)."""
    from numpyro import handlers

    from lrfcal.inference.model import Spec, sample_ridge

    priors = parse_priors(
        {
            "C": {"dist": "uniform", "low": 0.0, "high": 1.0},
            "rho": {"dist": "uniform", "low": 0.0, "high": 0.5},
        }
    )
    spec = Spec(tuple(sorted(priors.items())), (), (1, 0, 0), (), ridge=("rho", "C"))
    t = {"ridge_t_log_product": 0.3, "ridge_t_rho": -0.2}
    tr = handlers.trace(handlers.substitute(lambda: sample_ridge(spec), t)).get_trace()
    c, rho = float(tr["C"]["value"]), float(tr["rho"]["value"])
    assert 0 < c < 1 and 0 < rho < 0.5

    # numerical Jacobian of t -> (C, rho), against the factor the model adds
    def comps(x):
        tt = {"ridge_t_log_product": x[0], "ridge_t_rho": x[1]}
        tr = handlers.trace(handlers.substitute(lambda: sample_ridge(spec), tt)).get_trace()
        return jnp.stack([tr["C"]["value"], tr["rho"]["value"]])

    jac = jax.jacfwd(comps)(jnp.asarray([0.3, -0.2]))
    log_det = float(jnp.log(jnp.abs(jnp.linalg.det(jac))))
    log_prior = np.log(1.0) + np.log(2.0)  # uniform(0,1) density 1, uniform(0,0.5) density 2
    assert float(tr["ridge_prior"]["fn"].log_factor) == pytest.approx(log_det + log_prior, 1e-9)


# ------------------------------------------------------------------ (6) newton_steps
def test_newton_steps_is_reachable_and_recorded(ref):
    scene, obs, priors = ref
    dt = calibrate(scene, obs, priors, sampler="map", laplace_draws=0, newton_steps=3)
    assert int(dt.attrs["newton_steps"]) == 3
    with pytest.raises(CalibrationError, match="newton_steps"):
        calibrate(scene, obs, priors, sampler="map", newton_steps=0)


# ------------------------------------------------------------------ (7) options
@pytest.mark.parametrize(
    "kw, match",
    [
        ({"sampler": "emcee", "chains": 4}, "emcee sampler has no chains"),
        ({"draws": 0}, "draws must be an integer >= 1"),
        ({"likelihood": "bogus"}, "likelihood must be one of range, signal"),
        ({"sampler": "gibbs"}, "sampler must be one of"),
        ({"sampler": "nuts", "walkers": 8}, "walkers: not an option of the nuts sampler"),
        ({"chains": 0}, "chains must be an integer >= 1"),
    ],
)
def test_bad_options_fail_in_one_line_before_compiling(ref, compiles, kw, match):
    scene, obs, priors = ref
    with compiles as c, pytest.raises(OptionError, match=match) as e:
        calibrate(scene, obs, priors, progress=False, **kw)
    assert "\n" not in str(e.value)
    assert c.n == 0


# ------------------------------------------------------------------ identified product
def test_log_identified_follows_the_groups_and_the_row_columns(ref, tmp_path):
    from lrfcal.inference.model import identified_dim, log_identified

    scene, _, _ = ref
    obs = _csv(tmp_path, "max_range_m,unit\n3000,a\n3100,b\n3200,a\n")
    priors = parse_priors({"C": {"dist": "uniform", "low": 0.01, "high": 1.0, "per": "unit"}})
    pb = build_problem(scene, obs, priors)
    assert identified_dim(pb.spec) == "unit"
    c = jnp.asarray([0.2, 0.4])
    got = log_identified(pb.spec, pb.data, {"C": c})
    base = np.log(0.21 * 0.5)  # the scene's ρ and cos φ (models/kruapech2010.toml)
    np.testing.assert_allclose(got, np.log([0.2, 0.4]) + base, rtol=1e-12)
    # a reflectance column (default priors: ρ comes from the rows) makes it per row
    obs = _csv(tmp_path, "max_range_m,target.reflectance\n3000,0.1\n4000,\n")
    pb = build_problem(scene, obs, None)
    assert identified_dim(pb.spec) == "obs"
    got = log_identified(pb.spec, pb.data, {"C": jnp.asarray(0.3), "cos_phi": jnp.asarray(0.5)})
    np.testing.assert_allclose(got, np.log(0.3 * 0.5 * np.array([0.1, 0.21])), rtol=1e-12)


# ------------------------------------------------------------------ bounded per-row groups
def test_the_pointwise_budget_rule():
    from lrfcal.inference.pointwise import POINTWISE_BUDGET, pointwise_draw_index

    assert list(pointwise_draw_index(1000, 24, 4, None)) == list(range(1000))  # 96k ≤ 4e6
    idx = pointwise_draw_index(1000, 100_000, 4, None)  # 4e8 values: keep 4e6 / 4e5 = 10
    assert len(idx) == POINTWISE_BUDGET // (100_000 * 4) == 10
    assert idx[0] == 0 and idx[-1] == 999 and np.all(np.diff(idx) > 0)
    assert len(pointwise_draw_index(1000, 24, 4, 7)) == 7  # the flag overrides the rule


def test_thinned_groups_carry_the_kept_draws(ref):
    scene, obs, priors = ref
    dt = calibrate(scene, obs, priors, sampler="map", laplace_draws=50, pointwise_draws=5)
    pp = dt["posterior_predictive"]
    assert pp.sizes["draw"] == 5 and dt["posterior"].sizes["draw"] == 50
    np.testing.assert_array_equal(pp["draw"].values, [0, 12, 24, 37, 49])
    assert dt["log_likelihood"].sizes["draw"] == 5
    assert int(dt.attrs["pointwise_draws"]) == 5
