"""Scenes: loading, validation, units, with_params, and the "only what it names" rule."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MODELS

import lrfcal
from lrfcal.errors import FlatTopOverlapWarning, SceneError
from lrfcal.physics.link import log_gain
from lrfcal.scene.fields import FIELDS
from lrfcal.scene.parse import load_scene, parse_scene
from lrfcal.scene.scene import (
    Scene,
    SceneConfig,
    resolve_field,
    validate_override,
    with_params,
)

BUNDLED = sorted(p for p in MODELS.glob("*.toml") if not p.name.endswith("_priors.toml"))

# A valid scene to start from: Gaussian beam, extended diffuse target at 30°, 0.05/km.
BASE = {
    "name": "base",
    "transmitter": {
        "pulse_energy_J": 1e-3,
        "beam": "gaussian",
        "divergence_half_angle_mrad": 0.5,
        "efficiency": 0.9,
        "wavelength_nm": 1064,
    },
    "receiver": {"aperture_diameter_mm": 25, "efficiency": 0.8, "min_detectable_energy_J": 1e-15},
    "target": {"shape": "extended", "reflectance": 0.3, "incidence_deg": 30},
    "atmosphere": {"extinction_per_km": 0.05},
}
DELETE = object()
SPECULAR = {"target.specular": {"reflectance": 0.1, "exponent": 10}}


# --------------------------------------------------------------------------------------
# Helpers: dict -> TOML text, mutation of the base scene.
# --------------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def to_toml(doc: dict, prefix: str = "") -> str:
    scalars = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    out = "\n".join(scalars) + ("\n" if scalars else "")
    for k, v in doc.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            out += f"\n[{name}]\n" + to_toml(v, name + ".")
    return out


def mutate(changes: dict, base: dict = BASE) -> dict:
    """Copy of ``base`` with dotted keys set (``DELETE`` removes the key)."""
    doc = copy.deepcopy(base)
    for dotted, val in changes.items():
        *parents, leaf = dotted.split(".")
        node = doc
        for p in parents:
            node = node.setdefault(p, {})
        if val is DELETE:
            node.pop(leaf, None)
        else:
            node[leaf] = copy.deepcopy(val)
    return doc


@pytest.fixture
def write(tmp_path):
    counter = iter(range(10_000))

    def _write(changes: dict | None = None, *, text: str | None = None, base: dict = BASE):
        path = tmp_path / f"scene_{next(counter)}.toml"
        path.write_text(to_toml(mutate(changes or {}, base)) if text is None else text)
        return path

    return _write


@pytest.fixture
def scene(write):
    return load_scene(write())


def assert_one_line_error(exc: SceneError, *parts: str) -> str:
    msg = str(exc)
    assert "\n" not in msg, f"multi-line error: {msg!r}"
    for part in parts:
        assert part in msg, f"{part!r} not in {msg!r}"
    return msg


def test_helper_writes_valid_base(scene):
    assert scene.name == "base"
    assert isinstance(scene, Scene) and isinstance(scene.config, SceneConfig)


# --------------------------------------------------------------------------------------
# 1. Bundled models; Scene is an immutable pytree.
# --------------------------------------------------------------------------------------
EXPECTED_EFFECTS = {
    "voxtel2018": {"beam:flat_top", "target:rectangle", "atmosphere:extinction", "threshold:nei"},
    "kruapech2010": {"beam:gaussian", "radiometry:hemispherical", "target:circle"},
    "vehicle_side": {
        "beam_waist",
        "pointing_jitter",
        "phong_highlight",
        "atmosphere:visibility(kim)",
        "refractive_index",
        "threshold:nep",
    },
    "composite_haze": {
        "composite_mean_cosine",
        "solid_fraction",
        "atmosphere:extinction(condition=haze)",
        "solar_background",
    },
}


def test_bundled_models_are_all_covered():
    assert len(BUNDLED) >= 4
    assert {p.stem for p in BUNDLED} >= set(EXPECTED_EFFECTS)


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_bundled_model_loads(path):
    s = load_scene(path)
    assert s.config.source_path == str(path)
    assert s.source == path.read_text(encoding="utf-8")
    effects = s.effects
    assert isinstance(effects, tuple) and all(isinstance(e, str) for e in effects)
    assert len(set(effects)) == len(effects)
    assert effects == s.config.effects
    assert EXPECTED_EFFECTS.get(path.stem, set()) <= set(effects), effects
    # Absent sections are absent from the effect list and from the parameters.
    text = s.source
    if "[atmosphere]" not in text:
        assert not any(e.startswith("atmosphere") for e in effects)
        assert "extinction_per_m" not in s.params and s.atmosphere is None
    if "[target.specular]" not in text:
        assert "phong_highlight" not in effects and "specular_exponent" not in s.params
    if "[background]" not in text:
        assert "solar_background" not in effects
    # Every parameter is a finite number in SI, and the gain is finite.
    for k, v in s.params.items():
        assert np.all(np.isfinite(np.asarray(v))), k
    g = log_gain(s, 1000.0)
    assert np.isfinite(float(g)), g


def test_scene_is_a_pytree_of_its_params(scene):
    leaves = jax.tree_util.tree_leaves(scene)
    assert len(leaves) == len(scene.params)
    assert [float(x) for x in leaves] == [float(scene.params[k]) for k in sorted(scene.params)]
    # The structure is static: unflattening with new leaves keeps the config.
    treedef = jax.tree_util.tree_structure(scene)
    doubled = jax.tree_util.tree_unflatten(treedef, [2 * x for x in leaves])
    assert isinstance(doubled, Scene) and doubled.config == scene.config
    assert float(doubled.params["reflectance"]) == pytest.approx(0.6)
    doubled2 = jax.tree_util.tree_map(lambda x: 2 * x, scene)
    assert doubled2.config is scene.config
    assert hash(scene.config) == hash(dataclasses.replace(scene.config))


def test_scene_is_immutable(scene):
    with pytest.raises(AttributeError, match="params"):
        scene.params = {}
    with pytest.raises(AttributeError, match="config"):
        scene.config = SceneConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.config.shape = "circle"


def test_scene_passes_through_jit(scene):
    eager = log_gain(scene, 1000.0)
    jitted = jax.jit(log_gain)(scene, 1000.0)
    np.testing.assert_allclose(jitted, eager, rtol=1e-12)
    # A Scene can also be returned from a jitted function (a pytree both ways).
    out = jax.jit(lambda s, rho: with_params(s, rho=rho))(scene, 0.2)
    assert isinstance(out, Scene) and out.config == scene.config
    assert float(out.params["reflectance"]) == pytest.approx(0.2)
    # And it vmaps: a batch of scenes as one pytree with leading axes.
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), scene)
    g = jax.vmap(log_gain, in_axes=(0, None))(batch, 1000.0)
    np.testing.assert_allclose(g, [eager, eager], rtol=1e-12)


# --------------------------------------------------------------------------------------
# 2. Validation: one-line SceneError naming the file and the key.
# --------------------------------------------------------------------------------------
BAD_SCENES = {
    # unknown keys
    "unknown-top": ({"colour": "red"}, ["colour", "unknown key"]),
    "unknown-transmitter": ({"transmitter.colour": 1}, ["transmitter.colour", "unknown key"]),
    "unknown-specular": (
        {"target.specular": {"reflectance": 0.1, "exponent": 10, "gloss": 1}},
        ["target.specular.gloss", "unknown key"],
    ),
    "unknown-fading": (
        {"receiver.fading": {"model": "lognormal", "scintillation_index": 0.1, "x": 1}},
        ["receiver.fading.x", "unknown key"],
    ),
    # missing required keys / sections
    "missing-aperture": (
        {"receiver.aperture_diameter_mm": DELETE},
        ["receiver.aperture_diameter_mm", "missing"],
    ),
    "missing-divergence": (
        {"transmitter.divergence_half_angle_mrad": DELETE},
        ["transmitter.divergence_half_angle_mrad", "missing"],
    ),
    "missing-reflectance": ({"target.reflectance": DELETE}, ["target.reflectance", "missing"]),
    "missing-transmitter": ({"transmitter": DELETE}, ["[transmitter]", "missing"]),
    "missing-target": ({"target": DELETE}, ["[target]", "missing"]),
    "missing-shape-field": ({"target.shape": "rectangle"}, ["target.width_m", "missing"]),
    "missing-specular-exponent": (
        {"target.specular": {"reflectance": 0.1}},
        ["target.specular.exponent", "missing"],
    ),
    # wrong types
    "string-for-number": ({"target.reflectance": "0.3"}, ["target.reflectance", "number"]),
    "string-for-aperture": (
        {"receiver.aperture_diameter_mm": "21"},
        ["receiver.aperture_diameter_mm", "number"],
    ),
    "number-for-string-beam": ({"transmitter.beam": 1}, ["transmitter.beam", "string"]),
    "number-for-string-radiometry": ({"radiometry": 2}, ["radiometry", "string"]),
    "number-for-string-name": ({"name": 3}, ["name", "string"]),
    "bool-for-number": (
        {"receiver.aperture_diameter_mm": True},
        ["receiver.aperture_diameter_mm", "number"],
    ),
    "bool-for-efficiency": ({"transmitter.efficiency": False}, ["transmitter.efficiency"]),
    "number-for-bool": ({"target.tilt_shrinks_target": 1}, ["target.tilt_shrinks_target"]),
    "number-for-table": ({"transmitter": 5}, ["transmitter", "table"]),
    "nan": ({"target.reflectance": float("nan")}, ["target.reflectance", "finite"]),
    "unknown-choice": ({"transmitter.beam": "bessel"}, ["transmitter.beam", "bessel"]),
    "unknown-condition": ({"atmosphere": {"condition": "smog"}}, ["atmosphere.condition"]),
    # out of range
    "reflectance-negative": ({"target.reflectance": -0.1}, ["target.reflectance", "-0.1"]),
    "reflectance-above-one": ({"target.reflectance": 1.1}, ["target.reflectance", "1.1"]),
    "specular-reflectance-above-one": (
        {"target.specular": {"reflectance": 1.5, "exponent": 10}},
        ["target.specular.reflectance", "1.5"],
    ),
    "efficiency-zero": ({"transmitter.efficiency": 0}, ["transmitter.efficiency", "0"]),
    "efficiency-above-one": ({"receiver.efficiency": 1.2}, ["receiver.efficiency", "1.2"]),
    "divergence-zero": (
        {"transmitter.divergence_half_angle_mrad": 0.0},
        ["transmitter.divergence_half_angle_mrad", "0"],
    ),
    "divergence-negative": (
        {"transmitter.divergence_half_angle_mrad": -0.5},
        ["transmitter.divergence_half_angle_mrad", "-0.5"],
    ),
    "incidence-negative": ({"target.incidence_deg": -1}, ["target.incidence_deg", "-1"]),
    "incidence-90": ({"target.incidence_deg": 90}, ["target.incidence_deg", "90"]),
    "extinction-negative": (
        {"atmosphere.extinction_per_km": -0.01},
        ["atmosphere.extinction_per_km", "-0.01"],
    ),
    "cos-incidence-zero": (
        {"target.incidence_deg": DELETE, "target.cos_incidence": 0.0},
        ["target.cos_incidence"],
    ),
    # exactly-one rules
    "two-thresholds": (
        {"receiver.nei_photons": 30, "receiver.threshold_factor": 8},
        ["receiver.nei_photons", "min_detectable_energy_J", "exactly one"],
    ),
    "no-threshold": (
        {"receiver.min_detectable_energy_J": DELETE},
        ["receiver", "threshold", "min_detectable_energy_J", "nei_photons"],
    ),
    "two-signals": (
        {"transmitter.peak_power_W": 1e5},
        ["transmitter.peak_power_W", "pulse_energy_J", "exactly one"],
    ),
    "no-signal": ({"transmitter.pulse_energy_J": DELETE}, ["transmitter", "pulse_energy_J"]),
    "threshold-unit-mismatch": (
        {"receiver.min_detectable_energy_J": DELETE, "receiver.min_detectable_power_W": 3e-8},
        ["receiver.min_detectable_power_W", "pulse_energy_J"],
    ),
    "two-incidences": ({"target.cos_incidence": 0.5}, ["target.cos_incidence", "incidence_deg"]),
    "shape-field-mismatch": ({"target.radius_m": 1.0}, ["target.radius_m", "extended"]),
    "two-extinctions": (
        {"atmosphere.visibility_km": 10},
        ["atmosphere.visibility_km", "extinction_per_km"],
    ),
    "nei-without-factor": (
        {"receiver.min_detectable_energy_J": DELETE, "receiver.nei_photons": 30},
        ["receiver.threshold_factor", "missing"],
    ),
    "visibility-without-wavelength": (
        {"transmitter.wavelength_nm": DELETE, "atmosphere": {"visibility_km": 10}},
        ["transmitter.wavelength_nm", "missing"],
    ),
}


@pytest.mark.parametrize("changes,parts", BAD_SCENES.values(), ids=BAD_SCENES.keys())
def test_invalid_scene_names_file_and_key(write, changes, parts):
    path = write(changes)
    with pytest.raises(SceneError) as ei:
        load_scene(path)
    assert_one_line_error(ei.value, str(path), *parts)


def test_invalid_toml_names_file(write):
    path = write(text='name = "x"\n[transmitter\npulse_energy_J = 1\n')
    with pytest.raises(SceneError) as ei:
        load_scene(path)
    assert_one_line_error(ei.value, str(path), "not valid TOML", "line")


def test_duplicate_key_is_invalid_toml(write):
    path = write(text=to_toml(BASE) + "\n[transmitter]\nbeam = 'flat_top'\n")
    with pytest.raises(SceneError) as ei:
        load_scene(path)
    assert_one_line_error(ei.value, str(path), "not valid TOML")


def test_non_utf8_file_is_a_scene_error(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(to_toml(BASE).replace('"base"', '"caf\xe9"').encode("latin-1"))
    with pytest.raises(SceneError) as ei:
        load_scene(path)
    assert_one_line_error(ei.value, str(path), "UTF-8")


def test_missing_file_names_file(tmp_path):
    path = tmp_path / "nowhere" / "scene.toml"
    with pytest.raises(SceneError) as ei:
        load_scene(path)
    assert_one_line_error(ei.value, str(path), "cannot read")
    with pytest.raises(SceneError) as ei:
        load_scene(tmp_path)  # a directory
    assert_one_line_error(ei.value, str(tmp_path), "cannot read")


def test_parse_scene_names_the_given_path():
    with pytest.raises(SceneError) as ei:
        parse_scene(mutate({"transmitter.colour": 1}), "my/scene.toml")
    assert_one_line_error(ei.value, "my/scene.toml", "transmitter.colour")


def test_scene_error_is_a_value_error():
    assert issubclass(SceneError, ValueError)


# --------------------------------------------------------------------------------------
# 3. Units are converted once, at load; the physics sees SI.
# --------------------------------------------------------------------------------------
def test_units_are_converted_at_load(scene):
    p = scene.params
    assert float(p["divergence_rad"]) == 5e-4
    assert float(p["extinction_per_m"]) == pytest.approx(5e-5, rel=1e-15)
    assert float(p["cos_phi"]) == pytest.approx(math.cos(math.radians(30)), rel=1e-15)
    assert float(p["aperture_m"]) == pytest.approx(0.025, rel=1e-15)
    assert float(p["wavelength_m"]) == pytest.approx(1064e-9, rel=1e-15)
    assert float(p["tx_signal"]) == 1e-3
    assert float(p["min_signal"]) == 1e-15
    assert float(p["C"]) == 1.0  # default
    for key in ("divergence_half_angle_mrad", "extinction_per_km", "aperture_diameter_mm"):
        assert key not in p


def test_other_unit_conversions(write):
    s = load_scene(
        write(
            {
                "target.incidence_deg": DELETE,
                "target.incidence": "composite",
                "receiver.min_detectable_energy_J": DELETE,
                "receiver.nep_W": 2e-8,
                "receiver.pulse_width_ns": 8,
                "receiver.threshold_factor": 6,
                "receiver.bandwidth_MHz": 60,
                "transmitter.waist_radius_mm": 5,
                "transmitter.pointing_jitter_mrad": 0.1,
                "atmosphere": {"visibility_km": 10, "model": "kruse"},
            }
        )
    )
    p = s.params
    assert float(p["cos_phi"]) == pytest.approx(2 / math.pi, rel=1e-15)
    assert s.config.incidence == "composite" and "composite_mean_cosine" in s.effects
    assert float(p["pulse_width_s"]) == pytest.approx(8e-9, rel=1e-15)
    assert float(p["bandwidth_Hz"]) == pytest.approx(60e6, rel=1e-15)
    assert float(p["waist_m"]) == pytest.approx(5e-3, rel=1e-15)
    assert float(p["jitter_rad"]) == pytest.approx(1e-4, rel=1e-15)
    kruse = visibility_extinction_per_m(10.0, 1064e-9, "kruse")
    assert float(p["extinction_per_m"]) == pytest.approx(float(kruse), rel=1e-14)
    assert "atmosphere:visibility(kruse)" in s.effects
    cond = load_scene(write({"atmosphere": {"condition": "Maritime Haze"}}))
    assert float(cond.params["extinction_per_m"]) == pytest.approx(0.074e-3, rel=1e-12)
    assert cond.config.condition == "maritime_haze"


def test_gain_is_the_si_range_equation(scene):
    """The extended-target Lambertian link budget with the SI numbers, by hand."""
    r = 1234.0
    d, sigma = 0.025, 0.05e-3
    expected = 0.9 * 0.8 * 0.3 * math.cos(math.radians(30)) * d**2 / (4 * r**2)
    expected *= math.exp(-2 * sigma * r)
    assert float(lrfcal.link_gain(scene, r)) == pytest.approx(expected, rel=1e-12)


def test_fields_table_is_consistent():
    for dotted, (internal, factor) in FIELDS.items():
        assert "." in dotted and isinstance(internal, str) and factor > 0
        assert resolve_field(dotted) == dotted
    assert resolve_field("rho") == "target.reflectance"
    assert resolve_field("alpha_per_km") == "atmosphere.extinction_per_km"
    assert resolve_field("extinction_per_km") == "atmosphere.extinction_per_km"
    assert resolve_field("incidence_deg") == "target.incidence_deg"
    for ambiguous in ("reflectance", "efficiency", "no_such_field"):
        with pytest.raises(SceneError) as ei:
            resolve_field(ambiguous)
        assert_one_line_error(ei.value, repr(ambiguous))


def test_validate_override_ranges():
    validate_override(None, "extinction_per_km", 0.0, "obs.csv: row 2")
    validate_override(None, "incidence_deg", 45.0, "obs.csv: row 2")
    bad = [
        ("extinction_per_km", -1.0),
        ("incidence_deg", 90.0),
        ("incidence_deg", -1.0),
        ("target.reflectance", 1.5),
        ("transmitter.efficiency", 1.2),
        ("visibility_km", 0.0),
        ("C", -1.0),
        ("visibility_km", float("nan")),
    ]
    for key, v in bad:
        with pytest.raises(SceneError) as ei:
            validate_override(None, key, v, "obs.csv: row 2")
        assert_one_line_error(ei.value, "obs.csv: row 2", key)


# --------------------------------------------------------------------------------------
# 4. with_params.
# --------------------------------------------------------------------------------------
def test_with_params_mission_names(scene):
    before = {k: float(v) for k, v in scene.params.items()}
    new = with_params(scene, C=0.5, rho=0.2, alpha_per_km=0.2, cos_phi=0.7)
    assert new is not scene and isinstance(new, Scene)
    assert float(new.params["C"]) == 0.5
    assert float(new.params["reflectance"]) == 0.2
    assert float(new.params["extinction_per_m"]) == pytest.approx(2e-4, rel=1e-15)
    assert float(new.params["cos_phi"]) == 0.7
    assert {k: float(v) for k, v in scene.params.items()} == before  # original unchanged
    assert new.config == scene.config


def test_with_params_dotted_names_convert_units(scene):
    new = with_params(
        scene,
        **{"transmitter.divergence_half_angle_mrad": 1.0, "target.incidence_deg": 60.0},
    )
    assert float(new.params["divergence_rad"]) == pytest.approx(1e-3, rel=1e-15)
    assert float(new.params["cos_phi"]) == pytest.approx(0.5, rel=1e-12)
    assert float(scene.params["divergence_rad"]) == 5e-4
    short = with_params(scene, extinction_per_km=0.3, incidence_deg=0.0)
    assert float(short.params["extinction_per_m"]) == pytest.approx(3e-4, rel=1e-15)
    assert float(short.params["cos_phi"]) == 1.0
    mm = with_params(scene, **{"receiver.aperture_diameter_mm": 50})
    assert float(mm.params["aperture_m"]) == pytest.approx(0.05, rel=1e-15)


def test_with_params_arrays_broadcast(scene):
    rho = jnp.linspace(0.1, 0.5, 5)
    g = lrfcal.link_gain(with_params(scene, rho=rho), 1000.0)
    assert g.shape == (5,)
    g0 = float(lrfcal.link_gain(scene, 1000.0))
    np.testing.assert_allclose(g, g0 * rho / 0.3, rtol=1e-12)
    # Parameters and ranges broadcast together.
    grid = log_gain(with_params(scene, rho=rho[:, None]), jnp.array([500.0, 1e3, 2e3]))
    assert grid.shape == (5, 3)
    # vmap over a with_params value agrees with broadcasting.
    vm = jax.vmap(lambda r: lrfcal.link_gain(with_params(scene, rho=r), 1000.0))(rho)
    np.testing.assert_allclose(vm, g, rtol=1e-12)
    angles = with_params(scene, **{"target.incidence_deg": jnp.array([0.0, 60.0])})
    np.testing.assert_allclose(angles.params["cos_phi"], [1.0, 0.5], rtol=1e-12)


def test_grad_log_gain_wrt_log_rho_is_one(scene):
    f = jax.grad(lambda lr: log_gain(with_params(scene, rho=jnp.exp(lr)), 1500.0))
    assert float(f(math.log(0.3))) == pytest.approx(1.0, rel=1e-12)
    g = jax.grad(lambda c: log_gain(with_params(scene, C=c), 1500.0))
    assert float(g(0.25)) == pytest.approx(4.0, rel=1e-12)


def test_grad_log_gain_wrt_rho_with_highlight(write):
    """With a Phong highlight, d log G/d log ρ is the diffuse share of ρ_eff (< 1)."""
    s = load_scene(write({**SPECULAR, "target.incidence_deg": 20}))
    f = jax.grad(lambda lr: log_gain(with_params(s, rho=jnp.exp(lr)), 1500.0))
    c = math.cos(math.radians(20))
    diffuse = 0.3 * c
    highlight = 0.1 * (2 * c * c - 1) ** 10
    assert float(f(math.log(0.3))) == pytest.approx(diffuse / (diffuse + highlight), rel=1e-10)


@pytest.mark.parametrize("r_m", [1000.0, 2500.0])
def test_grad_log_gain_wrt_alpha_per_km(scene, r_m):
    f = jax.grad(lambda a: log_gain(with_params(scene, alpha_per_km=a), r_m))
    assert float(f(0.05)) == pytest.approx(-2.0 * r_m / 1000.0, rel=1e-12)
    # The same through jit, and with a batch of alphas.
    fj = jax.jit(jax.vmap(f, in_axes=0))
    np.testing.assert_allclose(fj(jnp.array([0.0, 0.1, 1.0])), -2.0 * r_m / 1000.0, rtol=1e-12)


def test_grad_wrt_incidence_deg(scene):
    f = jax.grad(lambda d: log_gain(with_params(scene, incidence_deg=d), 1000.0))
    # log G contains log cos φ: d/dφ[deg] = -tan φ · π/180.
    assert float(f(30.0)) == pytest.approx(-math.tan(math.radians(30)) * math.pi / 180, rel=1e-10)


def test_with_params_unknown_names(scene):
    for key in ("rhoo", "target.colour", "reflectance"):
        with pytest.raises(SceneError) as ei:
            with_params(scene, **{key: 0.1})
        assert_one_line_error(ei.value, repr(key))
    # Known fields this scene lacks: the error names the scene's file and the field.
    for key in ("target.width_m", "target.specular.exponent", "receiver.nei_photons"):
        with pytest.raises(SceneError) as ei:
            with_params(scene, **{key: 1.0})
        assert_one_line_error(ei.value, scene.config.source_path, key, "no such field")


def test_with_params_signal_unit_must_match(scene):
    with pytest.raises(SceneError) as ei:
        with_params(scene, **{"transmitter.peak_power_W": 1e5})
    assert_one_line_error(ei.value, "transmitter.peak_power_W", "pulse_energy_J")
    with pytest.raises(SceneError) as ei:
        with_params(scene, **{"receiver.min_detectable_power_W": 1e-8})
    assert_one_line_error(ei.value, "receiver.min_detectable_power_W")
    ok = with_params(scene, **{"transmitter.pulse_energy_J": 2e-3})
    assert float(ok.params["tx_signal"]) == 2e-3


def visibility_extinction_per_m(v_km, wavelength_m, model):
    """σ [1/m] of PHYSICS.md §"Visibility models", σ = (3.912/V)(λ/550 nm)^(-q) with
    Kim's or Kruse's q(V), in numpy (independent of lrfcal.physics.atmosphere)."""
    v = np.asarray(v_km, float)
    if model == "kim":
        q = np.select([v > 50, v > 6, v > 1, v > 0.5], [1.6, 1.3, 0.16 * v + 0.34, v - 0.5], 0.0)
    else:
        q = np.select([v > 50, v > 6], [1.6, 1.3], 0.585 * np.cbrt(v))
    return (3.912 / v) * (wavelength_m / 550e-9) ** (-q) / 1000.0


def test_with_params_refuses_an_atmosphere_on_a_vacuum_scene(write):
    vacuum = load_scene(write({"atmosphere": DELETE}))
    assert not any(e.startswith("atmosphere") for e in vacuum.effects)
    assert "extinction_per_m" not in vacuum.params and vacuum.atmosphere is None
    for key in ("alpha_per_km", "extinction_per_km", "atmosphere.visibility_km"):
        with pytest.raises(SceneError) as ei:
            with_params(vacuum, **{key: 0.1})
        assert_one_line_error(
            ei.value, vacuum.config.source_path, "[atmosphere]", "extinction_per_km = 0"
        )


VISIBILITIES_KM = (0.3, 0.7, 3.0, 10.0, 60.0)  # every branch of Kim's and Kruse's q


@pytest.mark.parametrize("model", ["kim", "kruse"])
def test_visibility_on_an_extinction_scene_is_the_visibility_scenes_value(write, model):
    """A visibility set on an extinction scene gives the σ the same visibility gives when
    the file states it; the PHYSICS.md formula (numpy) is the reference for both."""
    wl = 1064e-9  # BASE's wavelength
    ext_scene = load_scene(write())
    want = visibility_extinction_per_m(VISIBILITIES_KM, wl, model)
    for v, sigma in zip(VISIBILITIES_KM, want, strict=True):
        vis_scene = load_scene(write({"atmosphere": {"visibility_km": v, "model": model}}))
        assert "atmosphere:visibility" in "".join(vis_scene.effects)
        np.testing.assert_allclose(vis_scene.params["extinction_per_m"], sigma, rtol=1e-14)
        again = with_params(vis_scene, visibility_km=v)
        assert float(again.params["extinction_per_m"]) == float(
            vis_scene.params["extinction_per_m"]
        )
        if model == "kim":  # an extinction scene converts with the default model, Kim's
            set_ = with_params(ext_scene, visibility_km=v)
            assert set_.config == ext_scene.config
            assert float(set_.params["extinction_per_m"]) == float(
                vis_scene.params["extinction_per_m"]
            )
    # arrays broadcast and stay differentiable
    arr = with_params(ext_scene, visibility_km=jnp.asarray(VISIBILITIES_KM))
    if model == "kim":
        np.testing.assert_allclose(arr.params["extinction_per_m"], want, rtol=1e-14)
    g = jax.grad(lambda v: log_gain(with_params(ext_scene, visibility_km=v), 2000.0))(10.0)
    # d log G/dV = -2R dσ/dV, dσ/dV = -σ/V at q = 1.3 (constant on 6-50 km)
    sigma10 = visibility_extinction_per_m(10.0, wl, "kim")
    assert float(g) == pytest.approx(-2 * 2000.0 * (-sigma10 / 10.0), rel=1e-12)


def test_with_params_keeps_the_atmosphere_form(write):
    """An extinction on a visibility scene, and a visibility on an extinction scene,
    change σ only: the configuration (and its effects) stay those of the file."""
    s = load_scene(write({"atmosphere": {"visibility_km": 10}}))
    new = with_params(s, alpha_per_km=0.2)
    assert new.config == s.config and set(new.params) == set(s.params)
    assert float(new.params["extinction_per_m"]) == pytest.approx(2e-4, rel=1e-15)
    back = with_params(new, visibility_km=10.0)
    assert float(back.params["extinction_per_m"]) == float(s.params["extinction_per_m"])
    # σ of a visibility scene was derived at the file's wavelength: a new wavelength
    # needs the visibility with it (applied after it, at the new wavelength)
    with pytest.raises(SceneError) as ei:
        with_params(s, **{"transmitter.wavelength_nm": 1550.0})
    assert_one_line_error(ei.value, "transmitter.wavelength_nm", "visibility_km")
    both = with_params(s, visibility_km=10.0, **{"transmitter.wavelength_nm": 1550.0})
    assert float(both.params["extinction_per_m"]) == pytest.approx(
        float(visibility_extinction_per_m(10.0, 1550e-9, "kim")), rel=1e-14
    )
    no_wl = load_scene(write({"transmitter.wavelength_nm": DELETE}))
    with pytest.raises(SceneError) as ei:
        with_params(no_wl, visibility_km=5.0)
    assert_one_line_error(ei.value, "transmitter.wavelength_nm")


def _overridable_values():
    """(dotted field, a value inside its bounds) for every field with_params sets."""
    from lrfcal.scene import fields as schema

    out = []
    for key in schema.OVERRIDABLE:
        b = schema.field(key).bounds
        lo, hi = b.lo, b.hi
        v = (lo + hi) / 2 if math.isfinite(hi) else (lo + 1.0 if math.isfinite(lo) else 1.0)
        out.append((key, v))
    return out


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_with_params_never_changes_the_config(path):
    """with_params changes values only: for every bundled scene and every field it can
    set, the configuration and the set of parameter keys are those of the file."""
    s = load_scene(path)
    for key, v in _overridable_values():
        try:
            new = with_params(s, **{key: v})
        except SceneError:  # a field this scene does not have (or a unit it does not use)
            continue
        assert new.config is s.config, key
        assert set(new.params) == set(s.params), key
        assert new.effects == s.effects, key


# --------------------------------------------------------------------------------------
# 5. A scene simulates only what it names: absent effects are not traced.
# --------------------------------------------------------------------------------------
def _iter_eqns(jaxpr):
    for eqn in jaxpr.eqns:
        yield eqn
        for v in eqn.params.values():
            for sub in v if isinstance(v, list | tuple) else (v,):
                inner = getattr(sub, "jaxpr", sub)  # ClosedJaxpr -> Jaxpr
                if hasattr(inner, "eqns"):
                    yield from _iter_eqns(inner)


def traced(scene):
    closed = jax.make_jaxpr(lambda s, r: log_gain(s, r))(scene, 1000.0)
    prims = Counter(e.primitive.name for e in _iter_eqns(closed.jaxpr))
    return closed, prims


def _invar_of(scene, closed, key):
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(scene)[0]]
    (idx,) = [i for i, p in enumerate(paths) if p.endswith(f"[{key!r}]")]
    return closed.jaxpr.invars[idx]


def _mul_consumers(closed, var):
    return [e for e in closed.jaxpr.eqns if e.primitive.name == "mul" and var in e.invars]


def test_no_atmosphere_means_no_attenuation_traced(write):
    hazy = load_scene(write())
    vacuum = load_scene(write({"atmosphere": DELETE}))
    assert "atmosphere:extinction" in hazy.effects
    assert not any("atmosphere" in e for e in vacuum.effects)
    jh, ph = traced(hazy)
    jv, pv = traced(vacuum)
    assert sum(pv.values()) < sum(ph.values()), (pv, ph)
    # log T² = -2σR is added in log space from R itself: no exp anywhere.
    assert ph["exp"] == 0 and pv["exp"] == 0, (ph, pv)
    assert ph["mul"] > pv["mul"]
    # One input leaf fewer (no extinction parameter at all) ...
    assert len(jv.jaxpr.invars) == len(jh.jaxpr.invars) - 1
    assert len(jax.tree_util.tree_leaves(vacuum)) == len(jax.tree_util.tree_leaves(hazy)) - 1
    # ... while in the hazy program the extinction leaf feeds a multiplication.
    sigma = _invar_of(hazy, jh, "extinction_per_m")
    assert _mul_consumers(jh, sigma)
    with pytest.raises(ValueError):
        _invar_of(vacuum, jv, "extinction_per_m")
    # The vacuum program is the hazy one minus exactly the attenuation term.
    assert ph - pv == Counter({"mul": 2, "sub": 1}) or ph - pv == Counter({"mul": 2, "add": 1}), (
        ph - pv
    )
    assert float(log_gain(vacuum, 1000.0)) > float(log_gain(hazy, 1000.0))


def test_zero_extinction_is_still_traced_but_absence_is_not(write):
    """ "Not multiplied by one": σ = 0 keeps the term, only absence removes it."""
    zero = load_scene(write({"atmosphere.extinction_per_km": 0.0}))
    vacuum = load_scene(write({"atmosphere": DELETE}))
    (_, pz), (_, pv), (_, ph) = traced(zero), traced(vacuum), traced(load_scene(write()))
    assert pz == ph and sum(pv.values()) < sum(pz.values())
    np.testing.assert_allclose(log_gain(zero, 1e3), log_gain(vacuum, 1e3))


def test_no_specular_means_no_highlight_traced(write):
    matte = load_scene(write())
    glossy = load_scene(write(SPECULAR))
    assert "phong_highlight" in glossy.effects and "phong_highlight" not in matte.effects
    jm, pm = traced(matte)
    jg, pg = traced(glossy)
    assert sum(pm.values()) < sum(pg.values()), (pm, pg)
    assert len(jg.jaxpr.invars) == len(jm.jaxpr.invars) + 2
    assert "specular_exponent" not in matte.params
    for prim in ("select_n", "gt"):  # the clamp of cos 2φ at zero
        assert pg[prim] >= 1 and pm[prim] == 0, (prim, pg, pm)
    assert pg["exp"] == pm["exp"] + 1  # cos^γ(2φ) = exp(γ log cos 2φ)


def test_absent_effects_in_a_shaped_scene(write):
    """The same holds with a beam/target model present (a flat-top rectangle)."""
    shaped = {"transmitter.beam": "flat_top", "target.shape": "rectangle"}
    shaped |= {"target.width_m": 2.3, "target.height_m": 2.3}
    shaped |= {"transmitter.flat_top_overlap": "exact"}
    full = load_scene(write({**shaped, **SPECULAR}))
    bare = load_scene(write({**shaped, "atmosphere": DELETE}))
    (jf, pf), (jb, pb) = traced(full), traced(bare)
    assert sum(pb.values()) < sum(pf.values())
    assert len(jb.jaxpr.invars) == len(jf.jaxpr.invars) - 3
    assert pb["exp"] < pf["exp"]
    for absent in ("phong_highlight", "atmosphere:extinction"):
        assert absent in full.effects and absent not in bare.effects
    assert not {"beam_waist", "pointing_jitter", "solar_background"} & set(full.effects)


# --------------------------------------------------------------------------------------
# random_offset jitter on an untilted circle; the flat-top overlap notice.
# --------------------------------------------------------------------------------------
RANDOM_OFFSET_CIRCLE = {
    "transmitter.pointing_jitter_mrad": 0.1,
    "transmitter.pointing_jitter_mode": "random_offset",
    "receiver.threshold_factor": 8,
    "target.shape": "circle",
    "target.radius_m": 1.0,
    "target.incidence_deg": DELETE,
}


@pytest.mark.parametrize(
    "incidence", [{}, {"target.incidence_deg": 0}, {"target.cos_incidence": 1.0}]
)
def test_random_offset_accepts_an_untilted_circle(incidence):
    """At normal incidence the tilt cannot shrink the circle, so random_offset needs no
    tilt_shrinks_target = false: the scene is the one written with it."""
    s = parse_scene(mutate({**RANDOM_OFFSET_CIRCLE, **incidence}))
    told = parse_scene(
        mutate({**RANDOM_OFFSET_CIRCLE, **incidence, "target.tilt_shrinks_target": False})
    )
    assert "pointing_jitter:random_offset(16 nodes)" in s.effects
    assert "tilt_foreshortening" not in s.effects
    assert s.config == told.config and type(s.target) is type(told.target)
    assert {k: float(v) for k, v in s.params.items()} == {
        k: float(v) for k, v in told.params.items()
    }


@pytest.mark.parametrize(
    "tilt", [{"target.incidence_deg": 10}, {"target.tilt_shrinks_target": True}]
)
def test_random_offset_still_refuses_a_tilted_circle(tilt):
    """A tilted circle is an ellipse (not supported by random_offset); an explicit
    tilt_shrinks_target = true asks for foreshortening a later cos φ would need."""
    with pytest.raises(SceneError, match="pointing_jitter_mode") as ei:
        parse_scene(mutate({**RANDOM_OFFSET_CIRCLE, **tilt}))
    assert "untilted circle" in str(ei.value)


FLAT_TOP_RECT = {
    "transmitter.beam": "flat_top",
    "target.shape": "rectangle",
    "target.width_m": 2.3,
    "target.height_m": 2.3,
}


def test_flat_top_default_overlap_is_announced_once(write):
    """A flat-top scene whose overlap form matters (rectangle, ellipse, tilted circle)
    and that does not name flat_top_overlap says which form it uses and how to choose
    the other: one notice per load, and under Python's default filter (what a script
    or the CLI gets) once per scene file however often it is loaded."""
    import warnings

    path = write(FLAT_TOP_RECT)
    with pytest.warns(FlatTopOverlapWarning) as rec:
        s = load_scene(path)
    assert s.config.flat_top_overlap == "exact" and len(rec) == 1
    msg = str(rec[0].message)
    assert str(path) in msg and '"exact"' in msg and 'flat_top_overlap = "capped"' in msg
    assert "\n" not in msg
    other = write(FLAT_TOP_RECT)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("default", FlatTopOverlapWarning)
        for p in (path, path, other, other, path):
            load_scene(p)
    assert [str(w.message).split(":")[0] for w in seen] == [str(path), str(other)]


@pytest.mark.parametrize(
    "changes",
    [
        {"transmitter.flat_top_overlap": "exact"},
        {"transmitter.flat_top_overlap": "capped"},
        {"transmitter.flat_top_cap": False},  # K(12): the capped form, as before
        {"target.shape": "extended", "target.width_m": DELETE, "target.height_m": DELETE},
        {"target.shape": "circle", "target.radius_m": 1.0, "target.tilt_shrinks_target": False}
        | {"target.width_m": DELETE, "target.height_m": DELETE},  # both forms agree
    ],
)
def test_flat_top_overlap_named_or_immaterial_is_quiet(changes):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", FlatTopOverlapWarning)
        parse_scene(mutate({**FLAT_TOP_RECT, **changes}))


def test_bundled_scenes_load_quietly():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", FlatTopOverlapWarning)
        for path in BUNDLED:
            load_scene(path)
