"""Refractive index of air from the weather (lrfcal.effects.refractive_index).

References:

* NIST Engineering Metrology Toolbox, "Refractive Index of Air Calculator"
  (J. A. Stone and J. H. Zimmerman), https://emtoolbox.nist.gov/Wavelength/Documentation.asp:
  Table 1 (Ciddor and modified Edlén, 450 ppm CO₂; its first row, 633 nm, dry air,
  20 °C, 101.325 kPa: n = 1.000271800, is Ciddor's check value quoted in the issue)
  and Table 2 (saturation vapour pressure). Both are printed to 1e-9 in n, 1 Pa in p_sv.
* Voxtel (V, "Refractive Index Variations"): n = 1.000268148 at 20 °C, sea level,
  50 % RH, 450 ppm; 1 °C or 0.4 kPa changes n by up to about 1 ppm.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MODELS

import lrfcal
from lrfcal.effects.atmosphere import reported_range_factor
from lrfcal.effects.refractive_index import (
    air_group_index,
    air_refractive_index,
    air_refractivity,
    saturation_vapour_pressure,
)
from lrfcal.scene import SceneError

jax.config.update("jax_enable_x64", True)

#: NIST EMT Table 1: t [°C], RH [%], p [kPa], λ [nm], n (Ciddor), n (modified Edlén).
NIST_TABLE1 = [
    (20, 0, 101.325, 633, 1.000271800, 1.000271799),
    (20, 0, 60, 633, 1.000160924, 1.000160920),
    (20, 0, 120, 633, 1.000321916, 1.000321918),
    (50, 0, 100, 633, 1.000243285, 1.000243270),
    (5, 0, 100, 633, 1.000282756, 1.000282750),
    (-40, 0, 100, 633, 1.000337580, 1.000337471),
    (50, 100, 120, 633, 1.000287924, 1.000287864),
    (40, 75, 120, 633, 1.000299418, 1.000299406),
    (20, 100, 100, 633, 1.000267394, 1.000267394),
    (40, 100, 110, 1700, 1.000270247, 1.000270237),
    (20, 0, 101.325, 1700, 1.000268479, 1.000268483),
    (40, 100, 110, 300, 1.000289000, 1.000288922),
    (20, 0, 101.325, 300, 1.000286581, 1.000286579),
    (-40, 0, 120, 300, 1.000427233, 1.000427072),
]
#: NIST EMT Table 2: t [°C], p_sv [Pa] (IAPWS; ice below 0 °C).
NIST_TABLE2 = [(100, 101418), (50, 12351), (40, 7384), (20, 2339), (-10, 260)]

#: 1e-9 is the table's last digit; measured worst case 0.61e-9 (the 40 °C, 1700 nm row).
NIST_TOL = 1e-9
V_N = 1.000268148  # V's reference value


def n_at(lam_nm, t, p_kpa, rh_pct, model="ciddor", co2=450.0):
    return air_refractive_index(
        lam_nm * 1e-9, float(t), p_kpa * 1e3, rh_pct / 100.0, co2, model=model
    )


@pytest.mark.parametrize("row", NIST_TABLE1, ids=lambda r: f"{r[0]}C-{r[1]}%-{r[2]}kPa-{r[3]}nm")
def test_nist_table1_ciddor_and_edlen(row):
    t, rh, p, lam, n_c, n_e = row
    assert abs(n_at(lam, t, p, rh) - n_c) <= NIST_TOL
    assert abs(n_at(lam, t, p, rh, "edlen") - n_e) <= NIST_TOL


def test_ciddor_check_value_633nm_dry_20C():
    """The issue's check value: 633 nm, dry air, 20 °C, 101.325 kPa, 450 ppm CO₂."""
    assert n_at(633, 20, 101.325, 0) == pytest.approx(1.00027180, abs=5e-9)


@pytest.mark.parametrize("t, p_sv", NIST_TABLE2)
def test_saturation_vapour_pressure_nist_table2(t, p_sv):
    assert float(saturation_vapour_pressure(np.float64(t), xp=np)) == pytest.approx(p_sv, abs=0.6)


def test_voxtel_one_ppm_per_degree_or_0p4_kPa():
    """V: 1 °C or 0.4 kPa moves n by "as much as one part per million". At V's
    conditions and 1534 nm Ciddor gives -0.94 ppm per +1 °C and +1.06 ppm per
    +0.4 kPa; the jax derivatives agree with central differences."""
    base = (1534, 20.0, 101.325, 50.0)
    d_t = n_at(1534, 21.0, 101.325, 50.0) - n_at(*base)
    d_p = n_at(1534, 20.0, 101.725, 50.0) - n_at(*base)
    assert -1.2e-6 < d_t < -0.8e-6 and 0.8e-6 < d_p < 1.2e-6
    assert d_t == pytest.approx(-0.942e-6, abs=2e-9) and d_p == pytest.approx(1.061e-6, abs=2e-9)
    dn_dt, dn_dp = jax.grad(air_refractivity, argnums=(1, 2))(1534e-9, 20.0, 101325.0, 0.5)
    fd_t = (n_at(1534, 20.001, 101.325, 50.0) - n_at(1534, 19.999, 101.325, 50.0)) / 2e-3
    fd_p = (n_at(1534, 20.0, 101.326, 50.0) - n_at(1534, 20.0, 101.324, 50.0)) / 2.0
    assert float(dn_dt) == pytest.approx(fd_t, rel=1e-6)
    assert float(dn_dp) == pytest.approx(fd_p, rel=1e-6)


def test_bundled_value_is_1550nm_not_1534nm():
    """V's 1.000268148 is Ciddor's n at 1550 nm (to 3e-10), not at V's 1534 nm, where
    n = 1.000268161 (1.3e-8 higher: 13 mm in 1000 km, below any LRF's resolution)."""
    assert abs(n_at(1550, 20, 101.325, 50) - V_N) <= 5e-10  # V prints 9 decimals
    assert n_at(1534, 20, 101.325, 50) == pytest.approx(1.000268161, abs=1e-9)
    assert n_at(1534, 20, 101.325, 50) - V_N == pytest.approx(1.3e-8, abs=0.1e-8)


@pytest.mark.parametrize("model", ["ciddor", "edlen"])
def test_humidity_0_and_100_percent(model):
    """RH 0 and 100 % are valid and finite. Water vapour has a lower refractivity per
    pascal than the air it displaces (Ciddor's r_vs at 1333 Pa, 3.0e-6, is 2.27e-9/Pa;
    dry air 2.64e-9/Pa at 20 °C), so saturating the air (p_sv = 2339 Pa, NIST Table 2)
    lowers n by ≈ 2339·0.37e-9 ≈ 0.87 ppm."""
    dry, wet = n_at(1534, 20, 101.325, 0, model), n_at(1534, 20, 101.325, 100, model)
    assert np.isfinite(dry) and np.isfinite(wet) and wet < dry
    assert 0.75e-6 < dry - wet < 1.0e-6
    g = jax.grad(air_refractivity, argnums=3)(1534e-9, 20.0, 101325.0, 1.0, model=model)
    assert np.isfinite(float(g)) and float(g) < 0


def test_float32_refractivity():
    """In float32, n - 1 keeps ~1e-6 relative precision (n itself would round to 1e-7)."""
    args32 = [jnp.float32(v) for v in (1534e-9, 20.0, 101325.0, 0.5, 450.0)]
    got = float(air_refractivity(*args32))
    assert got == pytest.approx(n_at(1534, 20, 101.325, 50) - 1, rel=5e-6)


def test_group_index():
    """n_g = n - λ dn/dλ (jvp) equals the central difference; at 1534 nm it exceeds n
    by 1.29 ppm (the phase index V quotes understates the time-of-flight index)."""
    lam = 1534e-9
    ng = float(air_group_index(lam, 20.0, 101325.0, 0.5))
    h = 1e-10  # central difference of n - 1 (not n: 1 + tiny loses 4 digits)

    def nm1(x):
        return air_refractivity(np.float64(x), 20.0, 101325.0, 0.5, xp=np)

    dn = (nm1(lam + h) - nm1(lam - h)) / (2 * h)
    assert ng == pytest.approx(n_at(1534, 20, 101.325, 50) - lam * dn, abs=1e-12)
    assert ng - n_at(1534, 20, 101.325, 50) == pytest.approx(1.29e-6, abs=0.01e-6)


# ---------------------------------------------------------------------- scene keys
def _doc(atm):
    return {
        "transmitter": {
            "pulse_energy_J": 3e-4,
            "divergence_half_angle_mrad": 0.5,
            "wavelength_nm": 1534,
        },
        "receiver": {"aperture_diameter_mm": 21, "min_detectable_energy_J": 1e-15},
        "target": {"reflectance": 0.3},
        "atmosphere": {"extinction_per_km": 0.05, **atm},
    }


WEATHER = {"temperature_C": 20.0, "pressure_kPa": 101.325, "relative_humidity": 0.5}


@pytest.mark.parametrize("model", ["ciddor", "edlen"])
def test_scene_weather_sets_the_refractive_index(model):
    """The weather keys set params["refractive_index"] at load, so V(26)'s reported
    range factor (inference/observation.py) works unchanged."""
    s = lrfcal.parse_scene(_doc({**WEATHER, "co2_ppm": 450, "refractive_index_model": model}))
    assert s.config.refraction and f"refractive_index({model})" in s.effects
    want = n_at(1534, 20, 101.325, 50, model)
    assert float(s.params["refractive_index"]) == pytest.approx(want, abs=1e-15)
    assert float(reported_range_factor(s)) == pytest.approx(want, abs=1e-15)


def test_scene_constant_still_works_and_weather_absent_is_pruned():
    const = lrfcal.parse_scene(_doc({"refractive_index": V_N}))
    assert "refractive_index" in const.effects and const.config.refractive_index_model is None
    bare = lrfcal.parse_scene(_doc({}))
    assert not any(e.startswith("refractive_index") for e in bare.effects)
    assert "refractive_index" not in bare.params
    vehicle = lrfcal.load_scene(MODELS / "vehicle_side.toml")
    assert "refractive_index" in vehicle.effects


@pytest.mark.parametrize(
    "atm, key",
    [
        ({**WEATHER, "refractive_index": V_N}, "temperature_C"),
        ({"temperature_C": 20.0, "pressure_kPa": 101.3}, "relative_humidity"),
        ({**WEATHER, "relative_humidity": 50.0}, "relative_humidity"),  # percent typed
        ({**WEATHER, "refractive_index_model": "magic"}, "refractive_index_model"),
        ({"refractive_index_model": "ciddor"}, "temperature_C"),
    ],
)
def test_scene_weather_errors(atm, key):
    with pytest.raises(SceneError, match=key):
        lrfcal.parse_scene(_doc(atm))


def test_scene_weather_needs_wavelength():
    doc = _doc(WEATHER)
    del doc["transmitter"]["wavelength_nm"]
    with pytest.raises(SceneError, match="wavelength_nm"):
        lrfcal.parse_scene(doc)
