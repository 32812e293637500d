"""The numpyro + optimistix peer of reference problem (a) (benchmarks/reference.py,
``NumpyroPeer``, the sampler knob's NUTS baseline) is the same posterior as the NumPy
reference: its per-row log-likelihood equals ``NumpyPosterior.log_lik_rows`` (one scipy
``brentq`` per row), its log density differs from ``NumpyPosterior``'s by a constant
(normalisers only), and its ``custom_jvp`` gradient is the central finite difference.
The same on the knob's trials set (a per-row plate radius), whose NumPy roots are also
lrfcal's R_max, and for reference problem (c)'s trial-row peer (``NumpyroTrialsPeer``)."""

from __future__ import annotations

import sys

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import DATA, MODELS, ROOT

#: numpyro's TruncatedNormal log density mixes int and float (tests/conftest.py).
DTYPE_PROMOTION = "standard"

sys.path.insert(0, str(ROOT))  # benchmarks/ is not installed with the package

from benchmarks.reference import NumpyPosterior, NumpyroPeer  # noqa: E402

FILES = (
    MODELS / "kruapech2010.toml",
    DATA / "ref_a_kruapech_visibility.csv",
    MODELS / "kruapech2010_priors.toml",
)

#: (C, ρ, cos φ, α per condition [1/km] (clear, haze, mist), sigma_obs): the posterior
#: region, a high-C low-extinction point and a low-C foggy one (all inside the priors).
POINTS = (
    (0.4, 0.21, 0.6, (0.06, 0.22, 0.9), 0.05),
    (0.9, 0.30, 0.3, (0.10, 0.30, 0.5), 0.10),
    (0.05, 0.15, 0.9, (0.03, 0.10, 1.5), 0.20),
)

#: |Δ log-lik| allowed against the NumPy reference: brentq's default xtol 2e-12 in log R
#: times |d loglik/du| = |y - u|/sigma² (≤ ~40 at these points) is 1e-10; the peer's Newton
#: stops at |Δu| < 1e-8, which quadratic convergence leaves at round-off.
LOG_LIK_ATOL = 1e-10


@pytest.fixture(scope="module")
def peer():
    return NumpyroPeer(*FILES)


@pytest.fixture(scope="module")
def numpy_posterior():
    return NumpyPosterior(*FILES)


@pytest.mark.parametrize("point", POINTS)
def test_log_likelihood_equals_the_numpy_brentq_reference(peer, numpy_posterior, point):
    c, rho, cphi, alpha, sig = point
    got = peer.log_lik_rows(c, rho, cphi, np.array(alpha), sig)
    want = numpy_posterior.log_lik_rows(c, rho, cphi, np.array(alpha), sig)
    assert got.shape == want.shape == (numpy_posterior.y.size,)
    np.testing.assert_allclose(got, want, rtol=0, atol=LOG_LIK_ATOL)


def test_log_density_is_the_numpy_one_up_to_a_constant(peer, numpy_posterior):
    """Same unconstrained coordinates (logit on the bounded supports, log on the positive
    ones), same priors and Jacobians: the two log densities differ by the normalising
    constants numpyro keeps, the same at every point."""
    diffs = []
    for c, rho, cphi, alpha, sig in POINTS:
        alpha = np.array(alpha)
        x_np = numpy_posterior.unconstrain(c, rho, cphi, alpha, sig)
        x_peer = np.asarray(peer.unconstrained(c, rho, cphi, alpha, sig))
        diffs.append(float(peer.log_density(x_peer)) - numpy_posterior(x_np))
    np.testing.assert_allclose(diffs, diffs[0], rtol=0, atol=1e-9)


def test_custom_jvp_gradient_matches_central_differences(peer):
    """jax.grad of the log density (through the implicit-function custom_jvp of the
    root) against central differences, step 1e-5: truncation ~h²·f''' and round-off
    ~eps·|f|/h are both below 1e-8 relative here."""
    f = jax.jit(peer.log_density)
    g = jax.jit(jax.grad(peer.log_density))
    for c, rho, cphi, alpha, sig in POINTS[:2]:
        x = np.asarray(peer.unconstrained(c, rho, cphi, np.array(alpha), sig))
        h = 1e-5
        fd = np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])
        np.testing.assert_allclose(np.asarray(g(x)), fd, rtol=1e-6, atol=1e-6)


# ------------------------------------------------------------------ a trials set
@pytest.fixture(scope="module")
def trials_files(tmp_path_factory):
    """The sampler knob's trials set (27 point rows, a ``target.radius_m`` column of
    three plate radii) as a CSV, with problem (a)'s scene and priors."""
    from benchmarks._problem import trials_rows
    from lrfcal.inference.simulate import write_csv_atomic

    path = tmp_path_factory.mktemp("trials") / "trials.csv"
    write_csv_atomic(trials_rows(), path)
    return (FILES[0], path, FILES[2])


def test_the_trials_sets_peer_is_the_numpy_reference_row_by_row(trials_files):
    """Per-row plate radii: the peer's log-likelihood equals the NumPy reference's (one
    brentq per row with that row's 2r²/θ²), and so does its gradient by central
    differences (the custom_jvp with a per-row radius)."""
    peer, npost = NumpyroPeer(*trials_files), NumpyPosterior(*trials_files)
    assert len(set(npost.x0_rows)) == 3 and npost.y.size == 27
    for c, rho, cphi, alpha, sig in POINTS:
        got = peer.log_lik_rows(c, rho, cphi, np.array(alpha), sig)
        want = npost.log_lik_rows(c, rho, cphi, np.array(alpha), sig)
        np.testing.assert_allclose(got, want, rtol=0, atol=LOG_LIK_ATOL)
    f, g = jax.jit(peer.log_density), jax.jit(jax.grad(peer.log_density))
    c, rho, cphi, alpha, sig = POINTS[0]
    x = np.asarray(peer.unconstrained(c, rho, cphi, np.array(alpha), sig))
    h = 1e-5
    fd = np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])
    np.testing.assert_allclose(np.asarray(g(x)), fd, rtol=1e-6, atol=1e-6)


def test_the_trials_sets_numpy_roots_are_lrfcals_at_each_rows_radius(trials_files):
    """The NumPy reference's root of each row (brentq, the row's radius) is lrfcal's
    R_max of the scene with that radius and the point's parameters: the per-row radius
    means the same in both (rtol 1e-11: brentq's xtol 2e-12 in log R)."""
    import lrfcal
    from benchmarks.reference import brentq_log_range
    from lrfcal.scene.scene import with_params

    npost = NumpyPosterior(*trials_files)
    scene = lrfcal.load_scene(trials_files[0])
    c, rho, cphi, alpha, _ = POINTS[0]
    a = npost.root.a(c, rho, cphi)
    radii = pd.read_csv(trials_files[1])["target.radius_m"].to_numpy()
    for g, x0, r in zip(npost.codes, npost.x0_rows, radii, strict=True):
        u = brentq_log_range(npost.root, a, 1e-3 * alpha[g], float(x0))
        s = with_params(
            scene,
            **{"target.radius_m": float(r)},
            C=c,
            rho=rho,
            cos_phi=cphi,
            alpha_per_km=alpha[g],
        )
        want = float(lrfcal.max_range(s).range_m)
        assert np.exp(u) == pytest.approx(want, rel=1e-11)


# ------------------------------------------------------------------ reference problem (c)
FILES_C = (
    MODELS / "kruapech2010.toml",
    DATA / "ref_c_kruapech_trials.csv",
    MODELS / "kruapech2010_trials_priors.toml",
)
#: (C, ρ, cos φ) points of (c): the posterior region, one where P_d rounds to 1 at most
#: ranges (the log-likelihood is hundreds of nats down) and a low-gain one.
POINTS_C = ((0.4, 0.21, 0.6), (0.9, 0.25, 0.3), (0.2, 0.18, 0.9))


def test_the_trial_rows_peer_is_the_numpy_reference_and_lrfcals_pd():
    """Reference problem (c)'s peer: its per-row log-likelihood (numpyro's Binomial with
    logits log Φ(z) − log Φ(−z)) equals the NumPy/SciPy one (``log_ndtr``, both tails
    kept) to 1e-12 relative, its P_d equals lrfcal's ``detection_probability`` at the
    rows' ranges (rtol 1e-12: two float64 evaluations of K(21) and Φ), and its gradient
    is the central difference."""
    import lrfcal
    from benchmarks.reference import NumpyroTrialsPeer, TrialRows, trials_pd
    from lrfcal.scene.scene import with_params

    peer, rows = NumpyroTrialsPeer(*FILES_C), TrialRows(*FILES_C)
    scene = lrfcal.load_scene(FILES_C[0])
    for c, rho, cphi in POINTS_C:
        want = rows.log_lik_rows(c, rho, cphi)
        assert np.all(np.isfinite(want))
        np.testing.assert_allclose(peer.log_lik_rows(c, rho, cphi), want, rtol=1e-12, atol=1e-12)
        s = with_params(scene, C=c, rho=rho, cos_phi=cphi)
        np.testing.assert_allclose(
            trials_pd(rows.scene_toml, rows.range_m, c, rho, cphi),
            np.asarray(lrfcal.detection_probability(s, rows.range_m)),
            rtol=1e-12,
        )
    f, g = jax.jit(peer.log_density), jax.jit(jax.grad(peer.log_density))
    x = np.asarray(peer.unconstrained(*POINTS_C[0]))
    h = 1e-5
    fd = np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])
    np.testing.assert_allclose(np.asarray(g(x)), fd, rtol=1e-6, atol=1e-6)
