"""The identifiability report says what the data can and cannot separate.

Contraction 1 - var_post/var_prior is computed from draws built here with a known
variance ratio, so each verdict follows from the definition, not from a sampler run.
"""

import json

import arviz as az
import numpy as np
import pytest

from lrfcal.inference.diagnostics import format_report, identifiability

RNG = np.random.default_rng(0)


def _tree(post_sd: dict, n_obs: int, passed: bool = True, sampler: str = "nuts"):
    """Posterior draws N(0.5, sd) and prior draws U(0.2, 1) (sd 0.23) per parameter."""
    post = {k: 0.5 + sd * RNG.standard_normal((1, 400)) for k, sd in post_sd.items()}
    prior = {k: RNG.uniform(0.2, 1.0, (1, 1000)) for k in post_sd}
    dt = az.from_dict(
        {
            "posterior": post,
            "prior": prior,
            "constant_data": {"row_kind": np.zeros(n_obs, np.int32)},
        },
        dims={"row_kind": ["obs"]},
        check_conventions=False,
    )
    dt.attrs["sampler_settings"] = json.dumps({"sampler": sampler})
    gate = {"passed": passed, "failures": [] if passed else ["R-hat nan > 1.01"], "checks": {}}
    dt.attrs["gate"] = json.dumps(gate)
    return dt


def _verdicts(dt) -> dict:
    return {k: e["verdict"][0] for k, e in identifiability(dt)["parameters"].items()}


def test_one_row_does_not_claim_the_data_identify_c_rho_cos_phi():
    # a one-row NUTS run can freeze (sd ~ 1e-5) and printed "+1.00 (data)" for all
    dt = _tree({"C": 1e-5, "rho": 1e-5, "cos_phi": 1e-5, "sigma_obs": 1e-8}, n_obs=1)
    v = _verdicts(dt)
    for k in ("C", "rho", "cos_phi"):
        assert v[k].startswith("not separable"), v
    assert v["sigma_obs"].startswith("not identified"), v
    text = format_report(dt)
    assert "(data)" not in text and "1 observation" in text


def test_ridge_components_are_reported_as_product_only():
    # many rows, all three free: the data constrain only the product (PHYSICS.md §6)
    v = _verdicts(_tree({"C": 0.01, "rho": 0.01, "cos_phi": 0.05}, n_obs=24))
    assert all(v[k] == "not separable: the data constrain only C·ρ·cos φ" for k in v), v


def test_a_failed_gate_is_not_read_as_identification():
    v = _verdicts(_tree({"alpha_per_km": 1e-4}, n_obs=24, passed=False))
    assert v["alpha_per_km"] == "not assessed: the sampler gate failed"


def test_separable_parameter_keeps_the_contraction_verdict():
    # prior sd (0.8 / sqrt 12 = 0.231), post sd 0.05: contraction 1 - (0.05/0.231)² = 0.95
    ident = identifiability(_tree({"alpha_per_km": 0.05}, n_obs=24))
    e = ident["parameters"]["alpha_per_km"]
    assert 0.9 < e["contraction"][0] < 0.99 and e["verdict"] == ["data"]


def test_non_finite_spread_is_undetermined():
    dt = _tree({"alpha_per_km": 0.05}, n_obs=24, sampler="map")
    dt["posterior"]["alpha_per_km"] = dt["posterior"]["alpha_per_km"] * np.inf
    assert _verdicts(dt)["alpha_per_km"].startswith("undetermined")


def test_one_chain_gate_says_rhat_was_not_checked():
    # R-hat compares chains (Vehtari et al. 2021): with one it is undefined, not a pass;
    # numpy's all-NaN warning must not escape (pytest turns it into a crash)
    import warnings

    from lrfcal.inference.diagnostics import gate

    dt = _tree({"C": 0.1, "rho": 0.05}, n_obs=24)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = gate(dt)
    assert not g["passed"] and any("2 or more chains" in f for f in g["failures"]), g


def test_gate_numbers_are_arviz_numbers(ref_posterior):
    """The gate computes R-hat, bulk/tail ESS and E-BFMI on stacked arrays; the peer is
    arviz's own dataset interface (``arviz_stats.rhat``/``ess``/``bfmi`` on the tree),
    which must give the same extremes (R-hat and ESS bit for bit)."""
    import arviz_stats as az

    from lrfcal.inference.diagnostics import _vars, gate

    checks = gate(ref_posterior)["checks"]
    post = ref_posterior["posterior"].to_dataset()
    names = _vars(ref_posterior)
    assert "log_identified" in names and len(names) >= 4
    rhat = az.rhat(post[names])
    assert checks["rhat_max"] == max(float(rhat[v].max()) for v in names)  # bit for bit
    for method in ("bulk", "tail"):
        ess = az.ess(post[names], method=method)
        got = checks[f"ess_{method}_min"]
        assert got == min(float(ess[v].min()) for v in names)
    bf = np.asarray(az.bfmi(ref_posterior)["energy"])
    assert checks["ebfmi_min"] == pytest.approx(float(bf.min()), rel=1e-12)


def _ar1(rng, shape, phi):
    """AR(1) chains x_t = phi x_{t-1} + e_t, shape (chain, draw, entry), phi per entry."""
    x = np.empty(shape)
    x[:, 0] = rng.standard_normal((shape[0], shape[2]))
    for t in range(1, shape[1]):
        x[:, t] = phi * x[:, t - 1] + rng.standard_normal((shape[0], shape[2]))
    return x


def _draw_sets():
    rng = np.random.default_rng(20251224)
    # strong autocorrelation: Geyer's sequence truncates late (lag 50-80) or runs to
    # the last lags of the split chains (495 of 500)
    strong = _ar1(rng, (4, 1000, 5), np.array([0.9, 0.97, 0.99, 0.995, -0.7]))
    iid = rng.standard_normal((4, 1000, 4))
    rounded = np.round(rng.standard_normal((4, 1000, 3)), 2)  # many exact ties
    # NUTS rejections: a draw repeats the previous one (30 % of steps, runs of ties)
    stuck = _ar1(rng, (4, 1000, 3), np.array([0.5, 0.8, 0.95]))
    repeat = rng.random(stuck.shape) < 0.3
    for t in range(1, stuck.shape[1]):
        stuck[:, t] = np.where(repeat[:, t], stuck[:, t - 1], stuck[:, t])
    mixed = rng.standard_normal((4, 1000, 4))
    mixed[..., 1] = 2.5  # a constant entry
    mixed[2, 17, 2] = np.nan  # an entry with one NaN
    mixed[..., 3] = np.round(mixed[..., 3])  # a handful of distinct values
    return {
        "ar1_strong": strong,
        "independent": iid,
        "rounded_2_decimals": rounded,
        "repeated_draws": stuck,
        "constant_nan_and_coarse": mixed,
        "2_chains_7_draws": np.round(rng.standard_normal((2, 7, 3)), 1),
        "3_chains_101_draws": _ar1(rng, (3, 101, 3), np.array([0.3, 0.8, 0.95])),
        "1_chain": _ar1(rng, (1, 200, 2), np.array([0.6, 0.9])),
        "3_draws": rng.standard_normal((2, 3, 2)),  # too few draws: NaN
        # draws that alternate: rho_1 < -1 stops Geyer's sequence at once (tau floor)
        "alternating": np.arange(400.0).reshape(4, 100, 1) % 2
        + np.array([0.0, 1e-3]) * rng.standard_normal((4, 100, 2)),
    }


@pytest.mark.parametrize("case", list(_draw_sets()))
def test_vectorised_rhat_and_ess_are_arviz_stats_bit_for_bit(case):
    """The gate's own R-hat (rank), bulk and tail ESS, computed in one pass
    (``_sampling_statistics``), equal arviz_stats' per-entry array functions bit for
    bit (NaN where arviz gives NaN), on every kind of draws the gate meets: the peer is
    ``arviz_stats.base.array_stats``."""
    import warnings

    from arviz_stats.base import array_stats
    from arviz_stats.validate import validate_ci_prob

    from lrfcal.inference.diagnostics import _sampling_statistics

    x = _draw_sets()[case]
    prob = validate_ci_prob(None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # arviz's 0/0 on a constant entry
        want = {
            "rhat": array_stats.rhat(x, chain_axis=0, draw_axis=1),
            "bulk": array_stats.ess(x, chain_axis=0, draw_axis=1, method="bulk"),
            "tail": array_stats.ess(x, chain_axis=0, draw_axis=1, method="tail", prob=prob),
        }
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # ours warns of nothing
        got = dict(zip(want, _sampling_statistics(x, prob), strict=True))
    for k in want:
        assert got[k].shape == np.shape(want[k])
        np.testing.assert_array_equal(got[k], np.asarray(want[k]), err_msg=f"{case}: {k}")


def test_ess_batches_change_no_bit(monkeypatch):
    """The ESS runs its FFTs in batches of entries (memory); batches of 2 series give
    arviz_stats' numbers too."""
    from arviz_stats.base import array_stats

    from lrfcal.inference import diagnostics

    x = np.concatenate([_draw_sets()[k] for k in ("ar1_strong", "repeated_draws")], axis=2)
    monkeypatch.setattr(diagnostics, "_ESS_BATCH", 2)
    _, bulk, tail = diagnostics._sampling_statistics(x, 0.89)
    np.testing.assert_array_equal(bulk, array_stats.ess(x, chain_axis=0, draw_axis=1))
    want = array_stats.ess(x, chain_axis=0, draw_axis=1, method="tail", prob=0.89)
    np.testing.assert_array_equal(tail, want)
