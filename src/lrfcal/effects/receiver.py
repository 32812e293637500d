"""Receiver: collection solid angle, threshold, and the solar background.

* Collection factor Ω(R): Lambertian ``D²/(4R²)`` (V(9)-(12), the default) or
  Kruapech's hemispherical ``D²/(8R²)`` (K(3)-(6)).
* Threshold S_th: a minimum detectable power/energy (K: 30 nW), ``N_f·NEI·E_ph``
  (V(15)), or ``N_f·NEP·T_p`` for a square pulse (V(17) without its spurious E_ph).
* Solar background V(25), ``Φ_e = (π/16) E_λ Δλ ρ ω² D²``. Its photons in the
  integration window add shot-noise variance: ``NEI_eff = sqrt(NEI² + F·N_bg)``. This
  is a modelling choice of lrfcal (V only says the threshold must rise), stated in the
  README.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from lrfcal.units import HC_J_M


def log_collection_constant(scene):
    """log(D²/4) (Lambertian) or log(D²/8) (hemispherical): Ω(R)·R²."""
    denom = 4.0 if scene.config.radiometry == "lambertian" else 8.0
    return 2.0 * jnp.log(scene.params["aperture_m"]) - math.log(denom)


def photon_energy(scene):
    """E_ph = hc/λ [J] (V(16))."""
    return HC_J_M / scene.params["wavelength_m"]


def background_flux_W(scene):
    """Solar background power on the detector Φ_e [W], V(25)."""
    p = scene.params
    return (
        (math.pi / 16.0)
        * p["bg_irradiance_W_m2_nm"]
        * p["bg_bandwidth_nm"]
        * p["bg_reflectance"]
        * jnp.square(p["bg_fov_rad"])
        * jnp.square(p["aperture_m"])
    )


def background_photons(scene):
    """Background photons in the integration window, N_bg."""
    return background_flux_W(scene) * scene.params["bg_integration_s"] / photon_energy(scene)


def _nei_effective(scene, nei):
    if not scene.config.background:
        return nei
    return jnp.sqrt(jnp.square(nei) + scene.params["bg_excess_noise"] * background_photons(scene))


def threshold(scene):
    """Detection threshold S_th in the transmitter's unit (J or W)."""
    cfg, p = scene.config, scene.params
    if cfg.threshold == "min_signal":
        return p["min_signal"]
    nf = p["threshold_factor"]
    if cfg.threshold == "nei":
        return nf * _nei_effective(scene, p["nei_photons"]) * photon_energy(scene)
    # NEP [W]: energy threshold N_f·NEP·T_p (square pulse), power threshold N_f·NEP.
    nep = p["nep_W"]
    if cfg.background:
        tp, eph = p["pulse_width_s"], photon_energy(scene)
        nep = _nei_effective(scene, nep * tp / eph) * eph / tp
    return nf * nep * p["pulse_width_s"] if cfg.signal == "energy" else nf * nep


def log_threshold(scene):
    return jnp.log(threshold(scene))
