"""Effects as components: each effect variant is a small equinox
Module built from the scene's params and config; an absent effect is None.

The expected values are definitions (which component a config names, which leaves it
holds) or identities of the geometry (a tilted circle is the ellipse of semi-axes r and
r·cos φ); the physics itself is checked against mpmath elsewhere (test_link.py,
test_rmax.py), unchanged by this split.
"""

from __future__ import annotations

import math
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MODELS
from reference import kind_spec

import lrfcal
from lrfcal.errors import SceneError
from lrfcal.physics.atmosphere import Atmosphere
from lrfcal.physics.beam import FlatTopBeam, GaussianBeam
from lrfcal.physics.fading import GammaFading, LognormalFading
from lrfcal.physics.link import log_gain
from lrfcal.physics.receiver import (
    MinSignalThreshold,
    NEIThreshold,
    NEPThreshold,
    Radiometry,
    SolarBackground,
    background_flux_W,
    threshold,
)
from lrfcal.physics.target import (
    CircleTarget,
    EllipseTarget,
    ExtendedTarget,
    RectangleTarget,
    SolidFraction,
)
from lrfcal.physics.units import HC_J_M

TARGETS = {
    "extended": ExtendedTarget,
    "circle": CircleTarget,
    "tilted_circle": EllipseTarget,
    "ellipse": EllipseTarget,
    "rectangle": RectangleTarget,
}


@pytest.mark.parametrize("kind", TARGETS)
@pytest.mark.parametrize("beam", ["gaussian", "flat_top"])
def test_components_follow_the_config(kind, beam):
    s = kind_spec(kind, beam).scene()
    assert type(s.target) is TARGETS[kind]
    assert type(s.beam) is (GaussianBeam if beam == "gaussian" else FlatTopBeam)
    assert isinstance(s.atmosphere, Atmosphere)
    assert s.atmosphere.extinction_per_m is s.params["extinction_per_m"]
    assert s.specular is None and s.refraction is None and s.fading is None
    # the components are views of params: the Scene's leaves are the params' leaves
    assert len(jax.tree_util.tree_leaves(s)) == len(s.params)


def test_absent_options_are_none_fields():
    plain = kind_spec("circle").scene()
    assert plain.beam.waist_m is None and plain.beam.jitter_rad is None
    rich = kind_spec("circle", waist_mm=2.0, jitter_mrad=0.1, alpha_per_km=None).scene()
    assert rich.beam.waist_m == rich.params["waist_m"]
    assert rich.beam.jitter_rad == rich.params["jitter_rad"]
    assert rich.atmosphere is None
    ln = kind_spec("circle", fading="lognormal", fading_param=0.2).scene()
    gm = kind_spec("circle", fading="gamma", fading_param=3).scene()
    assert isinstance(ln.fading, LognormalFading) and isinstance(gm.fading, GammaFading)
    assert gm.fading.modes == 3


def test_tilted_circle_is_the_ellipse_of_its_projection():
    """A circle of radius r tilted by φ projects to the ellipse (r, r cos φ)."""
    tilted = kind_spec("tilted_circle").scene()
    r, c = tilted.params["radius_m"], tilted.params["cos_phi"]
    t = tilted.target
    assert float(t.a) == float(r) and float(t.b) == float(r * c)
    ellipse = kind_spec("ellipse", cos_phi=float(c)).replace(size=(float(r), float(r))).scene()
    ranges = np.geomspace(10.0, 1e5, 9)
    np.testing.assert_array_equal(log_gain(tilted, ranges), log_gain(ellipse, ranges))


def test_with_params_broadcasts_through_the_components_and_keeps_the_structure():
    s = kind_spec("rectangle").scene()
    heights = jnp.array([0.5, 1.0, 2.0])
    batch = lrfcal.with_params(s, **{"target.height_m": heights})
    assert batch.target.b.shape == (3,)
    assert jax.tree_util.tree_structure(batch) == jax.tree_util.tree_structure(
        lrfcal.with_params(s, **{"target.height_m": jnp.array([3.0, 4.0, 5.0])})
    )
    g = log_gain(batch, 1000.0)
    one = [
        float(log_gain(lrfcal.with_params(s, **{"target.height_m": h}), 1000.0)) for h in heights
    ]
    np.testing.assert_allclose(g, one, rtol=1e-15)


def test_jit_caches_by_structure():
    """Two scenes with the same structure and other numbers share one compiled program."""
    s = kind_spec("ellipse").scene()
    f = jax.jit(lambda sc: lrfcal.max_range(sc).range_m)
    f(s)
    f(lrfcal.with_params(s, rho=0.5, C=0.7))
    assert f._cache_size() == 1


# ------------------------------------------------------------------ receiver components
def _bundled(name: str, **sections):
    """A bundled scene file with some sections updated or added (a None value drops
    that key)."""
    doc = tomllib.loads((MODELS / f"{name}.toml").read_text())
    for key, value in sections.items():
        if isinstance(value, dict):
            merged = {**doc.get(key, {}), **value}
            value = {k: v for k, v in merged.items() if v is not None}
        doc[key] = value
    return lrfcal.parse_scene(doc, path="test")


BACKGROUND = {
    "spectral_irradiance_W_m2_nm": 0.26,
    "filter_bandwidth_nm": 10,
    "field_of_view_mrad": 2,
    "reflectance": 0.3,
}


def test_receiver_components_follow_the_config():
    """The threshold, radiometry, background, detector and solid fraction a scene file
    names: Kruapech's 30 nW power threshold with the hemispherical D²/8R² (K(3)-(6)),
    Voxtel's NEI with the Lambertian D²/4R² (V(9)-(12)), the NEP of vehicle_side, the
    background and solid fraction of composite_haze."""
    kr = lrfcal.load_scene(MODELS / "kruapech2010.toml")
    assert type(kr.threshold) is MinSignalThreshold and kr.threshold.signal == "power"
    assert kr.threshold.file_key == "receiver.min_detectable_power_W"
    assert type(kr.radiometry) is Radiometry and kr.radiometry.denominator == 8.0
    assert kr.background is None and kr.photodetector is None and kr.solid_fraction is None
    vx = lrfcal.load_scene(MODELS / "voxtel2018.toml")
    assert type(vx.threshold) is NEIThreshold and vx.threshold.background is None
    assert vx.radiometry.denominator == 4.0
    vs = lrfcal.load_scene(MODELS / "vehicle_side.toml")
    assert type(vs.threshold) is NEPThreshold and vs.threshold.signal == "energy"
    assert vs.threshold.pulse_width_s is vs.params["pulse_width_s"]
    haze = lrfcal.load_scene(MODELS / "composite_haze.toml")
    assert isinstance(haze.background, SolarBackground)
    assert isinstance(haze.threshold.background, SolarBackground)
    assert isinstance(haze.solid_fraction, SolidFraction)
    assert haze.solid_fraction.value is haze.params["solid_fraction"]
    for s in (kr, vx, vs, haze):  # views of params: the leaves are the params' leaves
        assert len(jax.tree_util.tree_leaves(s)) == len(s.params)


def test_threshold_components_are_their_equations():
    """S_th = N_f·NEI·E_ph (V(15)), N_f·NEP·T_p (energy) and N_f·NEP (power), the
    minimum signal itself; E_ph = hc/λ (V(16)). The same products of the same params."""
    p = lrfcal.load_scene(MODELS / "voxtel2018.toml").params
    vx = lrfcal.load_scene(MODELS / "voxtel2018.toml")
    assert threshold(vx) == p["threshold_factor"] * p["nei_photons"] * (HC_J_M / p["wavelength_m"])
    vs = lrfcal.load_scene(MODELS / "vehicle_side.toml")
    q = vs.params
    assert threshold(vs) == q["threshold_factor"] * q["nep_W"] * q["pulse_width_s"]
    kr = lrfcal.load_scene(MODELS / "kruapech2010.toml")
    assert threshold(kr) == kr.params["min_signal"]
    power_nep = _bundled("kruapech2010", receiver={"nep_W": 10e-9, "min_detectable_power_W": None})
    assert type(power_nep.threshold) is NEPThreshold and power_nep.threshold.signal == "power"
    assert threshold(power_nep) == power_nep.params["threshold_factor"] * power_nep.params["nep_W"]


def test_background_raises_the_threshold_through_the_threshold_component():
    """With a background, the NEI becomes sqrt(NEI² + F·N_bg) (the README's modelling
    choice) and the NEP is raised the same way in photons over T_p: both thresholds
    rise, and the background's photons are Φ_e·T_int/E_ph."""
    plain = _bundled("vehicle_side")
    lit = _bundled("vehicle_side", background=BACKGROUND)
    bg = lit.background
    assert isinstance(lit.threshold.background, SolarBackground)
    assert float(threshold(lit)) > float(threshold(plain))
    assert bg.photons() == bg.flux_W() * bg.integration_s / (HC_J_M / bg.wavelength_m)
    nei = _bundled("voxtel2018", receiver={"pulse_width_ns": 10}, background=BACKGROUND)
    f_excess = nei.params["bg_excess_noise"]
    want = jnp.sqrt(jnp.square(33.0) + f_excess * nei.background.photons())
    assert nei.threshold.background.noise_equivalent_photons(33.0) == want
    with pytest.raises(SceneError, match="background"):
        background_flux_W(plain)


def test_radiometry_and_solid_fraction_in_the_gain():
    """Hemispherical against Lambertian: log G lower by log 2 (D²/8R² against D²/4R²) at
    every range; a solid fraction f lowers it by -log f."""
    kr = lrfcal.load_scene(MODELS / "kruapech2010.toml")
    lamb = _bundled("kruapech2010", radiometry="lambertian")
    holed = _bundled("kruapech2010", target={"solid_fraction": 0.5})
    r = np.geomspace(10.0, 1e5, 7)
    np.testing.assert_allclose(log_gain(lamb, r) - log_gain(kr, r), math.log(2.0), rtol=1e-14)
    np.testing.assert_allclose(log_gain(kr, r) - log_gain(holed, r), math.log(2.0), rtol=1e-14)
    assert "solid_fraction" in holed.effects and holed.solid_fraction is not None
