"""Atmospheric extinction: T(R) = exp(-σR) one way (K(11), V(4)).

σ comes from a value, a named condition of Voxtel's Table 2 (1534 nm), or a
visibility model σ(λ) = (3.912/V)(λ/550 nm)^(-q) with Kim's or Kruse's q. Refraction
(V(26)) biases the *reported* range by the ratio of true to assumed refractive index.

The atmosphere a scene names is one component, :class:`Atmosphere` (an
:class:`equinox.Module` whose one leaf is σ [m^-1], however the file stated it);
``scene.atmosphere`` is None without one, so nothing of it is traced.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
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


def extinction_from_visibility(visibility_km, wavelength_m, model: str):
    """σ [1/km] from meteorological visibility [km] at wavelength [m]: Kim's or Kruse's
    σ = (3.912/V)(λ/550 nm)^(-q(V)), in the units the models are written in (V and σ
    in km; q's breakpoints are in km). ``jnp`` throughout: it broadcasts and
    differentiates through ``visibility_km``. A scene converts the result to SI once,
    through its field table (:func:`lrfcal.scene.fields.visibility_to_si`)."""
    v_km = jnp.asarray(visibility_km)
    q = visibility_exponent(v_km, model)
    return (3.912 / v_km) * (wavelength_m / 550e-9) ** (-q)


class Atmosphere(eqx.Module):
    """One-way extinction σ [m^-1] of the air between LRF and target.

    One form whatever the scene file gave: an extinction, a Voxtel Table 2 condition or
    a visibility, each turned into σ when it is set (at load, and by
    :func:`lrfcal.scene.scene.with_params`), so the component has one leaf and a
    scene's structure does not depend on how its σ was stated.
    """

    extinction_per_m: Any


def atmosphere_component(params, config) -> Atmosphere | None:
    """The scene's atmosphere from its params (SI units); None if it has none."""
    if config.atmosphere is None:
        return None
    return Atmosphere(params["extinction_per_m"])


def extinction_per_m(scene):
    """The scene's one-way extinction coefficient σ [m^-1]; None if no atmosphere."""
    atm = scene.atmosphere
    return None if atm is None else atm.extinction_per_m


class Refraction(eqx.Module):
    """The air's refractive index n against the one the LRF assumes (V(1), V(26))."""

    refractive_index: Any
    assumed_refractive_index: Any

    def reported_range_factor(self):
        """Reported/true range, n/n_assumed [1] (≈ 1 + Δn)."""
        return self.refractive_index / self.assumed_refractive_index


def refraction_component(params, config) -> Refraction | None:
    """The scene's refraction effect from its params, or None without one."""
    if not config.refraction:
        return None
    return Refraction(params["refractive_index"], params["assumed_refractive_index"])


def reported_range_factor(scene):
    """Reported/true range, n/n_assumed, from V(1) with c/(2n) (≈ 1 + Δn, V(26))."""
    p = scene.params
    return Refraction(p["refractive_index"], p["assumed_refractive_index"]).reported_range_factor()
