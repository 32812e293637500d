"""Property fuzzing over the whole scene space (hypothesis), float64.

Every example is a scene *document* (the dict a TOML file parses to) run through
:func:`lrfcal.parse_scene`, so the loader's validation is fuzzed too. The structure
(beam, shape, tilt, incidence, specular, solid fraction, waist/jitter, atmosphere,
threshold, background, radiometry, fading) comes from a fixed set of configurations
that covers every option value (``test_config_set_covers_every_option``); the numbers are
drawn freely. Each configuration compiles one program (a jit keyed by the static
``SceneConfig``), which every later example of that configuration reuses.

Properties, per example:

* log G at fixed ranges and around R_max, R_max, P_d, and their gradients with respect
  to every parameter are finite (P_d in [0, 1], decreasing in range);
* R_max's status is SUCCESS or BELOW_MIN_RANGE (never NOT_CONVERGED or NO_RETURN: ρ,
  cos φ, C > 0 here); with SUCCESS, ``|log G(R_max) - log(S_th/S_tx)| <= 1e-8``, and
  without fading P_d(R_max) = 1/2;
* R_max is monotone in each parameter in the physical direction: up with C, ρ, cos φ,
  η, aperture, transmitter signal, target size, solid fraction, highlight
  reflectance and (for λ > 550 nm, where q(V) only steepens σ's fall) visibility; down
  with extinction, divergence, waist, jitter, threshold (minimum signal, NEI, NEP,
  N_f) and background irradiance. Checked by the sign of the implicit gradient
  (elasticity ``d log R/d log p >= -1e-10``) and by a finite relative step of 1e-4
  (``sign·Δ log R >= -1e-10``; the solver's own error is ~1e-12).

Example counts come from the active hypothesis profile (tests/conftest.py: ``ci`` 200,
``fuzz`` 2000, ``dev`` 20000); ``test_fuzz_ci_profile_2000`` runs the main property with
2000 derandomised examples in CI whatever the profile.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import lrfcal
from lrfcal.physics.link import log_gain, log_required_gain
from lrfcal.physics.rmax import Status
from lrfcal.scene.scene import Scene

#: Cheaper LLVM pipeline (same IEEE semantics; see tests/physics/test_link.py).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}

RESIDUAL_TOL = 1e-8  # |log G(R_max) - log(S_th/S_tx)| in float64 at SUCCESS
MONO_TOL = 1e-10  # on elasticities and on sign·Δ log R
STEP = 1e-4  # relative finite step
FIXED_RANGES_M = (1.0, 1e2, 1e4, 1e6)
PD_FACTORS = (0.5, 1.0, 2.0)  # P_d at these multiples of R_max
AT_RMAX = len(FIXED_RANGES_M) + PD_FACTORS.index(1.0)  # index of R_max in the ranges

# ------------------------------------------------------------------ configurations
OPTIONS = {
    "beam": ("gaussian", "flat_top"),
    "shape": ("extended", "circle", "ellipse", "rectangle"),
    "tilt": (True, False),
    "incidence": ("angle", "cosine", "composite"),
    "specular": (False, True),
    "solid_fraction": (False, True),
    "waist": (False, True),
    "jitter": (False, True),
    "flat_top_cap": (True, False),
    "atmosphere": ("none", "extinction", "kim", "kruse"),
    "threshold": ("min_signal", "nei", "nep"),
    "background": (False, True),
    "radiometry": ("lambertian", "hemispherical"),
    "signal": ("energy", "power"),
    "ellipse_method": ("quadrature", "equal_area"),
    "fading": (None, "lognormal", "gamma"),
}
N_CONFIGS = 14


def _valid(cfg: dict) -> dict:
    """Repair a combination into a valid one (what parse_scene would reject)."""
    cfg = dict(cfg)
    if cfg["beam"] != "gaussian":
        cfg["waist"] = cfg["jitter"] = False
    else:
        cfg["flat_top_cap"] = True
    if cfg["threshold"] == "nei":
        cfg["signal"] = "energy"  # an NEI threshold is an energy
    if cfg["threshold"] == "min_signal":
        cfg["background"] = False  # the background needs a noise-defined threshold
    if cfg["shape"] == "extended":
        cfg["tilt"] = True  # no target to foreshorten: the flag is moot
    if cfg["shape"] not in ("circle", "ellipse"):
        cfg["ellipse_method"] = "quadrature"
    return cfg


def _config_set(n: int = N_CONFIGS, seed: int = 20260601) -> list[dict]:
    """n valid configurations: option values cycled (so each appears), then shuffled
    pairings from a fixed seed; duplicates removed."""
    rng = np.random.default_rng(seed)
    columns = {}
    for k, vals in OPTIONS.items():
        col = [vals[i % len(vals)] for i in range(n)]
        rng.shuffle(col)
        columns[k] = col
    out = []
    for i in range(n):
        cfg = _valid({k: columns[k][i] for k in OPTIONS})
        if cfg not in out:
            out.append(cfg)
    # Options that repairs can erase (flat-top cap off, waist, jitter, background):
    # make sure each still appears at least once.
    needs = [
        {"beam": "flat_top", "flat_top_cap": False},
        {"beam": "gaussian", "waist": True, "jitter": True},
        {"threshold": "nei", "background": True},
        {"threshold": "nep", "background": True, "signal": "power"},
        {"shape": "circle", "tilt": True, "ellipse_method": "equal_area"},
    ]
    for j, need in enumerate(needs):
        if not any(all(c[k] == v for k, v in need.items()) for c in out):
            cfg = _valid(out[j % len(out)] | need)
            assert all(cfg[k] == v for k, v in need.items()), need
            out.append(cfg)
    return out


CONFIGS = _config_set()


def test_config_set_covers_every_option():
    """Every value of every option appears in some valid configuration, and the
    dependent ones where they apply."""
    for k, vals in OPTIONS.items():
        seen = {c[k] for c in CONFIGS}
        assert set(vals) <= seen, (k, set(vals) - seen)
    gauss = [c for c in CONFIGS if c["beam"] == "gaussian"]
    assert any(c["waist"] for c in gauss) and any(c["jitter"] for c in gauss)
    assert any(c["background"] and c["threshold"] == t for c in CONFIGS for t in ("nei", "nep"))
    assert any(not c["flat_top_cap"] for c in CONFIGS if c["beam"] == "flat_top")
    for shape in ("circle", "ellipse", "rectangle"):
        tilts = {c["tilt"] for c in CONFIGS if c["shape"] == shape}
        assert tilts == {True, False} or shape != "circle", (shape, tilts)
    for atm in OPTIONS["atmosphere"]:
        assert any(c["atmosphere"] == atm for c in CONFIGS)


# ------------------------------------------------------------------------ documents
def log_uniform(lo: float, hi: float):
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda x: 10.0**x)


@st.composite
def scene_docs(draw, configs=CONFIGS):
    """(config, scene document) with numbers drawn freely in physical ranges."""
    cfg = draw(st.sampled_from(configs))
    tx: dict = {"beam": cfg["beam"]}
    if cfg["signal"] == "energy":
        tx["pulse_energy_J"] = draw(log_uniform(1e-6, 1.0))
    else:
        tx["peak_power_W"] = draw(log_uniform(1e2, 1e7))
    tx["divergence_half_angle_mrad"] = draw(log_uniform(0.05, 10.0))
    tx["efficiency"] = draw(st.floats(0.1, 1.0))
    tx["wavelength_nm"] = draw(st.floats(600.0, 2000.0))  # > 550 nm: see module doc
    if cfg["waist"]:
        tx["waist_radius_mm"] = draw(st.one_of(st.just(0.0), st.floats(0.0, 50.0)))
    if cfg["jitter"]:
        tx["pointing_jitter_mrad"] = draw(st.one_of(st.just(0.0), st.floats(0.0, 2.0)))
    if cfg["beam"] == "flat_top" and not cfg["flat_top_cap"]:
        tx["flat_top_cap"] = False
    if cfg["beam"] == "flat_top":
        # the exact disc ∩ target overlap (the default) with the cap, K(12)'s uncapped
        # form without it; the overlap itself is fuzzed in tests/physics/test_overlap.py
        tx["flat_top_overlap"] = "exact" if cfg["flat_top_cap"] else "capped"

    rx: dict = {
        "aperture_diameter_mm": draw(st.floats(5.0, 300.0)),
        "efficiency": draw(st.floats(0.1, 1.0)),
        "threshold_factor": draw(st.floats(1.0, 20.0)),
        "pulse_width_ns": draw(st.floats(1.0, 100.0)),
    }
    if cfg["threshold"] == "min_signal":
        if cfg["signal"] == "energy":
            rx["min_detectable_energy_J"] = draw(log_uniform(1e-16, 1e-9))
        else:
            rx["min_detectable_power_W"] = draw(log_uniform(1e-10, 1e-5))
    elif cfg["threshold"] == "nei":
        rx["nei_photons"] = draw(log_uniform(1.0, 1e4))
    else:
        rx["nep_W"] = draw(log_uniform(1e-12, 1e-7))
    if cfg["fading"] == "lognormal":
        rx["fading"] = {"model": "lognormal", "scintillation_index": draw(st.floats(0.01, 2.0))}
    elif cfg["fading"] == "gamma":
        rx["fading"] = {"model": "gamma", "speckle_modes": 4}

    tg: dict = {"shape": cfg["shape"], "reflectance": draw(log_uniform(1e-3, 1.0))}
    size = log_uniform(1e-3, 1e3)
    if cfg["shape"] == "circle":
        tg["radius_m"] = draw(size)
    elif cfg["shape"] == "ellipse":
        tg["semi_axes_m"] = [draw(size), draw(size)]
    elif cfg["shape"] == "rectangle":
        tg["width_m"], tg["height_m"] = draw(size), draw(size)
    if cfg["shape"] in ("circle", "ellipse"):
        tg["ellipse_method"] = cfg["ellipse_method"]
    if cfg["shape"] != "extended":
        tg["tilt_shrinks_target"] = cfg["tilt"]
    if cfg["incidence"] == "angle":
        tg["incidence_deg"] = draw(st.floats(0.0, 89.9))
    elif cfg["incidence"] == "cosine":
        tg["cos_incidence"] = draw(log_uniform(1e-3, 1.0))
    else:
        tg["incidence"] = "composite"
    if cfg["solid_fraction"]:
        tg["solid_fraction"] = draw(st.floats(0.05, 1.0))
    if cfg["specular"]:
        tg["specular"] = {
            "reflectance": draw(st.floats(0.0, 1.0)),
            "exponent": draw(log_uniform(0.5, 100.0)),
        }

    doc: dict = {
        "name": "fuzz",
        "radiometry": cfg["radiometry"],
        "transmitter": tx,
        "receiver": rx,
        "target": tg,
        "calibration": {"operational_coefficient": draw(log_uniform(1e-3, 1.0))},
    }
    if cfg["atmosphere"] == "extinction":
        doc["atmosphere"] = {
            "extinction_per_km": draw(st.one_of(st.just(0.0), st.floats(0.0, 62.6))),
            # n from the weather (RH at both ends included); no effect on R_max
            "temperature_C": draw(st.floats(-40.0, 50.0)),
            "pressure_kPa": draw(st.floats(60.0, 120.0)),
            "relative_humidity": draw(st.sampled_from([0.0, 0.375, 1.0])),
        }
    elif cfg["atmosphere"] in ("kim", "kruse"):
        doc["atmosphere"] = {
            "visibility_km": draw(log_uniform(0.2, 200.0)),
            "model": cfg["atmosphere"],
        }
    if cfg["background"]:  # photocurrents (reporting only)
        rx["responsivity_A_W"] = draw(log_uniform(0.1, 100.0))
        rx["dark_current_nA"] = draw(st.floats(0.0, 100.0))
        doc["background"] = {
            "spectral_irradiance_W_m2_nm": draw(st.floats(0.0, 2.0)),
            "filter_bandwidth_nm": draw(st.floats(1.0, 100.0)),
            "field_of_view_mrad": draw(st.floats(0.1, 50.0)),
            "reflectance": draw(st.floats(0.0, 1.0)),
            "integration_time_ns": draw(st.floats(1.0, 1000.0)),
            "excess_noise_factor": draw(st.floats(1.0, 10.0)),
        }
    return cfg, doc


# ---------------------------------------------------------------- the one program
#: (parameter, direction, additive step scale for parameters that may be 0).
MONOTONE = (
    ("C", +1, 0.0),
    ("reflectance", +1, 0.0),
    ("cos_phi", +1, 0.0),
    ("eta_tx", +1, 0.0),
    ("eta_rx", +1, 0.0),
    ("aperture_m", +1, 0.0),
    ("tx_signal", +1, 0.0),
    ("radius_m", +1, 0.0),
    ("width_m", +1, 0.0),
    ("height_m", +1, 0.0),
    ("semi_a_m", +1, 0.0),
    ("semi_b_m", +1, 0.0),
    ("solid_fraction", +1, 0.0),
    ("specular_reflectance", +1, 0.01),
    ("extinction_per_m", -1, 1e-5),
    ("divergence_rad", -1, 0.0),
    ("waist_m", -1, 1e-4),
    ("jitter_rad", -1, 1e-5),
    ("min_signal", -1, 0.0),
    ("nei_photons", -1, 0.0),
    ("nep_W", -1, 0.0),
    ("bg_irradiance_W_m2_nm", -1, 0.01),
)


def monotone_params(scene: Scene) -> tuple[tuple[str, int, float], ...]:
    out = [m for m in MONOTONE if m[0] in scene.params]
    if scene.config.threshold != "min_signal":
        out.append(("threshold_factor", -1, 0.0))  # N_f scales the threshold
    return tuple(out)


def _properties(scene: Scene, mono: tuple):
    """Everything one example checks, in one program per configuration.

    One batched solve serves R_max, its gradient and the finite steps: row 0 is the
    scene, row 1 + i steps parameter ``mono[i]`` by STEP (rows are independent, so the
    gradient of the summed log R holds every row's own gradient)."""
    n = len(mono) + 1
    p = {k: jnp.broadcast_to(v, (n,)) for k, v in scene.params.items()}
    for i, (k, _, add) in enumerate(mono):
        p[k] = p[k].at[i + 1].add(STEP * (jnp.abs(scene.params[k]) + add))
    batch = Scene(p, scene.config, scene.source)

    def total_log_range(s):
        r = lrfcal.max_range(s)
        return jnp.sum(jnp.log(r.range_m)), r

    (_, r), g_batch = jax.value_and_grad(total_log_range, has_aux=True)(batch)
    log_r = jnp.log(r.range_m)
    r0 = jax.lax.stop_gradient(r.range_m[0])
    ranges = jnp.concatenate([jnp.asarray(FIXED_RANGES_M), r0 * jnp.asarray(PD_FACTORS)])

    def observables(s):
        log_g = log_gain(s, ranges)
        pd = lrfcal.detection_probability(s, ranges[len(FIXED_RANGES_M) :])
        # Sum of every gradient: a nan or inf in any one makes the sum non-finite.
        return jnp.sum(log_g) + jnp.sum(pd), (log_g, pd)

    (_, (log_g, pd)), g_obs = jax.value_and_grad(observables, has_aux=True)(scene)
    return {
        "log_r": log_r[0],
        "status": r.status[0],
        "residual": log_g[AT_RMAX] - log_required_gain(scene),
        "log_g": log_g,
        "pd": pd,
        "grad_obs": g_obs.params,
        "grad_log_r": {k: v[0] for k, v in g_batch.params.items()},
        "elasticity": {k: g_batch.params[k][0] * scene.params[k] for k in scene.params},
        "stepped_log_r": log_r[1:],
        "stepped_status": r.status[1:],
    }


properties_jit = jax.jit(_properties, static_argnums=1, compiler_options=FAST_COMPILE)


def check_scene(cfg: dict, doc: dict) -> str:
    """Run the properties on one document; returns R_max's status name."""
    scene = lrfcal.parse_scene(doc, path="fuzz")
    mono = monotone_params(scene)
    out = jax.tree.map(np.asarray, properties_jit(scene, mono))
    status = int(out["status"])
    assert status in (Status.SUCCESS, Status.BELOW_MIN_RANGE), Status(status).message
    assert np.isfinite(out["log_r"])
    assert np.all(np.isfinite(out["log_g"])), out["log_g"]
    pd = out["pd"]
    assert np.all(np.isfinite(pd)) and np.all((pd >= 0) & (pd <= 1)), pd
    assert np.all(np.diff(pd) <= 1e-12), pd  # P_d falls with range
    for name in ("grad_obs", "grad_log_r"):
        bad = {k: v for k, v in out[name].items() if not np.all(np.isfinite(v))}
        assert not bad, (name, bad)
    if status != Status.SUCCESS:
        return Status(status).name
    assert abs(float(out["residual"])) <= RESIDUAL_TOL, out["residual"]
    if cfg["fading"] is None:
        assert abs(pd[PD_FACTORS.index(1.0)] - 0.5) <= 1e-8, pd
    ok = out["stepped_status"] == Status.SUCCESS
    for i, (k, sign, _) in enumerate(mono):
        e = float(out["elasticity"][k])
        assert sign * e >= -MONO_TOL, f"d log R/d log {k} = {e:g}, expected sign {sign:+d}"
        if ok[i]:
            d = float(out["stepped_log_r"][i] - out["log_r"])
            assert sign * d >= -MONO_TOL, f"step in {k}: Δ log R = {d:g}, sign {sign:+d}"
    return Status(status).name


# ---------------------------------------------------------------------------- tests
@given(scene_docs())
def test_fuzz_scene_properties(case):
    """The module docstring's properties, over the active profile's example count."""
    event(f"config {CONFIGS.index(case[0])}")
    event(f"status={check_scene(*case)}")


@pytest.mark.slow
@settings(max_examples=2000, derandomize=True, deadline=None)
@given(scene_docs())
def test_fuzz_ci_profile_2000(case):
    """The same property with 2000 derandomised examples: CI's fuzz run, whatever the
    active profile (the programs compiled by the test above are reused)."""
    event(f"config {CONFIGS.index(case[0])}")
    event(f"status={check_scene(*case)}")


def test_waist_zero_gradient():
    """A zero waist (allowed by the loader) gives finite gradients. Found by this fuzz:
    logaddexp(2·log w0, ·) had the derivative 0·inf = nan at w0 = 0."""
    cfg = next(c for c in CONFIGS if c["waist"])
    doc = _mid_doc(cfg)
    doc["transmitter"]["waist_radius_mm"] = 0.0
    check_scene(cfg, doc)


def test_every_configuration_once():
    """Each configuration at mid-range numbers (deterministic coverage of all of them,
    independent of what the example generator picks)."""
    for cfg in CONFIGS:
        assert check_scene(cfg, _mid_doc(cfg)) == "SUCCESS", cfg


def _mid_doc(cfg: dict) -> dict:
    """A document for ``cfg`` with fixed, mid-range numbers."""
    tx = {
        "beam": cfg["beam"],
        "divergence_half_angle_mrad": 0.5,
        "efficiency": 0.85,
        "wavelength_nm": 1535.0,
    }
    tx["pulse_energy_J" if cfg["signal"] == "energy" else "peak_power_W"] = (
        3e-3 if cfg["signal"] == "energy" else 3e5
    )
    if cfg["waist"]:
        tx["waist_radius_mm"] = 10.0
    if cfg["jitter"]:
        tx["pointing_jitter_mrad"] = 0.1
    if cfg["beam"] == "flat_top" and not cfg["flat_top_cap"]:
        tx["flat_top_cap"] = False
    if cfg["beam"] == "flat_top":
        tx["flat_top_overlap"] = "exact" if cfg["flat_top_cap"] else "capped"
    rx = {"aperture_diameter_mm": 45.0, "efficiency": 0.45, "threshold_factor": 8.0}
    rx["pulse_width_ns"] = 10.0
    rx |= {
        "min_signal": {"energy": {"min_detectable_energy_J": 3e-13}}.get(
            cfg["signal"], {"min_detectable_power_W": 3e-8}
        ),
        "nei": {"nei_photons": 33.0},
        "nep": {"nep_W": 1e-9},
    }[cfg["threshold"]]
    if cfg["fading"] == "lognormal":
        rx["fading"] = {"model": "lognormal", "scintillation_index": 0.3}
    elif cfg["fading"] == "gamma":
        rx["fading"] = {"model": "gamma", "speckle_modes": 4}
    tg: dict = {"shape": cfg["shape"], "reflectance": 0.21}
    tg |= {
        "extended": {},
        "circle": {"radius_m": 1.15},
        "ellipse": {"semi_axes_m": [2.0, 1.0]},
        "rectangle": {"width_m": 2.3, "height_m": 2.3},
    }[cfg["shape"]]
    if cfg["shape"] in ("circle", "ellipse"):
        tg["ellipse_method"] = cfg["ellipse_method"]
    if cfg["shape"] != "extended":
        tg["tilt_shrinks_target"] = cfg["tilt"]
    tg |= {
        "angle": {"incidence_deg": 30.0},
        "cosine": {"cos_incidence": 0.5},
        "composite": {"incidence": "composite"},
    }[cfg["incidence"]]
    if cfg["solid_fraction"]:
        tg["solid_fraction"] = 0.6
    if cfg["specular"]:
        tg["specular"] = {"reflectance": 0.1, "exponent": 10.0}
    doc = {
        "name": "fuzz",
        "radiometry": cfg["radiometry"],
        "transmitter": tx,
        "receiver": rx,
        "target": tg,
        "calibration": {"operational_coefficient": 0.5},
    }
    if cfg["atmosphere"] == "extinction":
        doc["atmosphere"] = {"extinction_per_km": 0.1}
    elif cfg["atmosphere"] in ("kim", "kruse"):
        doc["atmosphere"] = {"visibility_km": 23.0, "model": cfg["atmosphere"]}
    if cfg["background"]:
        doc["background"] = {
            "spectral_irradiance_W_m2_nm": 0.26,
            "filter_bandwidth_nm": 10.0,
            "field_of_view_mrad": 10.0,
            "reflectance": 0.3,
            "integration_time_ns": 100.0,
        }
    return doc
