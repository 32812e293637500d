"""Atmospheric extinction: T(R) = exp(-σR) one way (K(11), V(4)).

σ comes from a value, a named condition of Voxtel's Table 2 (1534 nm), or a
visibility model σ(λ) = (3.912/V)(λ/550 nm)^(-q) with Kim's or Kruse's q. Refraction
(V(26)) biases the *reported* range by the ratio of true to assumed refractive index.
"""

from __future__ import annotations

import jax.numpy as jnp

#: Voxtel (2018) Table 2, attenuation coefficients at 1534 nm [km^-1]. The same numbers,
#: with their source, are in data/voxtel2018_attenuation.csv (a test keeps them equal).
VOXTEL_TABLE2_PER_KM: dict[str, float] = {
    "heavy_fog": 62.6,
    "rain": 10.0,
    "light_fog": 1.00,
    "moderate_fog": 9.71,
    "hogg_fog": 2.07,
    "4km_visibility": 0.461,
    "maritime_haze": 0.0740,
    "haze": 0.0150,
    "10km_visibility": 0.0921,
    "23km_visibility": 0.0461,
    "pure_air": 0.0100,
}

VISIBILITY_MODELS = ("kim", "kruse")


def _normalise(name: str) -> str:
    return name.strip().lower().replace("-", "_").replace(" ", "_")


def condition_extinction_per_km(name: str) -> tuple[str, float]:
    """Look up a Voxtel Table 2 condition by name (case and spacing ignored)."""
    key = _normalise(name)
    if key not in VOXTEL_TABLE2_PER_KM:
        raise KeyError(f"unknown condition {name!r} (known: {', '.join(VOXTEL_TABLE2_PER_KM)})")
    return key, VOXTEL_TABLE2_PER_KM[key]


def visibility_exponent(visibility_km, model: str):
    """Size-distribution exponent q(V) of the Kim or Kruse visibility model."""
    v = jnp.asarray(visibility_km)
    if model == "kim":
        return jnp.where(
            v > 50.0,
            1.6,
            jnp.where(
                v > 6.0, 1.3, jnp.where(v > 1.0, 0.16 * v + 0.34, jnp.where(v > 0.5, v - 0.5, 0.0))
            ),
        )
    if model == "kruse":
        return jnp.where(v > 50.0, 1.6, jnp.where(v > 6.0, 1.3, 0.585 * jnp.cbrt(v)))
    raise ValueError(f"unknown visibility model {model!r}")


def extinction_from_visibility(visibility_m, wavelength_m, model: str):
    """σ [m^-1] from meteorological visibility [m] at wavelength [m] (Kim/Kruse)."""
    v_km = visibility_m * 1e-3
    q = visibility_exponent(v_km, model)
    sigma_per_km = (3.912 / v_km) * (wavelength_m / 550e-9) ** (-q)
    return sigma_per_km * 1e-3


def extinction_per_m(scene):
    """The scene's one-way extinction coefficient σ [m^-1] (0 if no atmosphere)."""
    cfg, p = scene.config, scene.params
    if cfg.atmosphere == "extinction":
        return p["extinction_per_m"]
    if cfg.atmosphere == "visibility":
        return extinction_from_visibility(
            p["visibility_m"], p["wavelength_m"], cfg.visibility_model
        )
    return None


def reported_range_factor(scene):
    """Reported/true range, n/n_assumed, from V(1) with c/(2n) (≈ 1 + Δn, V(26))."""
    p = scene.params
    return p["refractive_index"] / p["assumed_refractive_index"]
