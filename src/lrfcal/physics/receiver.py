"""Receiver: collection solid angle, threshold, the solar background and the detector's
currents, each a component built from a scene's params and config.

* Collection factor Ω(R) (:class:`Radiometry`): Lambertian ``D²/(4R²)`` (V(9)-(12),
  the default) or Kruapech's hemispherical ``D²/(8R²)`` (K(3)-(6)).
* Threshold S_th (:class:`MinSignalThreshold`, :class:`NEIThreshold`,
  :class:`NEPThreshold`): a minimum detectable power/energy (K: 30 nW), ``N_f·NEI·E_ph``
  (V(15)), or ``N_f·NEP·T_p`` for a square pulse (V(17) without its spurious E_ph).
* Solar background V(25) (:class:`SolarBackground`), ``Φ_e = (π/16) E_λ Δλ ρ ω² D²``.
  Its photons in the integration window add shot-noise variance:
  ``NEI_eff = sqrt(NEI² + F·N_bg)``. This is a modelling choice of lrfcal (V only says
  the threshold must rise), stated in the README. The NEI and NEP thresholds hold the
  background, so the threshold alone knows its noise.
* Photocurrents (:class:`Photodetector`, ``receiver.responsivity_A_W``): reporting
  only, nothing of it enters the link gain or the threshold.

``scene.radiometry``, ``scene.threshold``, ``scene.background`` and
``scene.photodetector`` are these components (the last two None where the scene has no
such part); the functions of a scene below call their methods, so no configuration
string is compared while tracing.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp

from lrfcal.physics.units import HC_J_M

__all__ = [
    "Radiometry",
    "SolarBackground",
    "MinSignalThreshold",
    "NEIThreshold",
    "NEPThreshold",
    "Threshold",
    "Photodetector",
    "COLLECTION_DENOMINATOR",
    "radiometry_component",
    "background_component",
    "threshold_component",
    "photodetector_component",
    "photon_energy_of",
    "log_collection_constant",
    "photon_energy",
    "background_flux_W",
    "background_photons",
    "threshold",
    "log_threshold",
    "background_photocurrent_A",
    "dark_current_A",
    "received_peak_power_W",
    "signal_photocurrent_A",
    "shot_noise_snr",
    "ELEMENTARY_CHARGE_C",
]

#: c in Ω(R) = D²/(c R²): Lambertian 4 (V(9)-(12)), hemispherical 8 (K(3)-(6)).
COLLECTION_DENOMINATOR = {"lambertian": 4.0, "hemispherical": 8.0}


def photon_energy_of(wavelength_m):
    """E_ph = hc/λ [J] (V(16)) for the wavelength λ [m]."""
    return HC_J_M / wavelength_m


class Radiometry(eqx.Module):
    """The collection factor Ω(R) = D²/(c R²) of an aperture of diameter
    ``aperture_m`` D [m]; ``denominator`` c (:data:`COLLECTION_DENOMINATOR`)."""

    aperture_m: Any
    denominator: float = eqx.field(static=True, default=4.0)

    def log_collection(self):
        """log(D²/c) = log(Ω(R)·R²)."""
        return 2.0 * jnp.log(self.aperture_m) - math.log(self.denominator)


class SolarBackground(eqx.Module):
    """Solar background on the detector, V(25): spectral irradiance E_λ
    [W m⁻² nm⁻¹], filter bandwidth Δλ [nm], scene reflectance ρ [1], full-angle field of
    view ω [rad], aperture D [m]; its photons count over ``integration_s`` [s] at
    ``wavelength_m`` [m] with the detector's ``excess_noise`` factor F [1]."""

    irradiance_W_m2_nm: Any
    bandwidth_nm: Any
    reflectance: Any
    fov_rad: Any
    aperture_m: Any
    integration_s: Any
    excess_noise: Any
    wavelength_m: Any

    def flux_W(self):
        """Φ_e = (π/16) E_λ Δλ ρ ω² D² [W], V(25)."""
        return (
            (math.pi / 16.0)
            * self.irradiance_W_m2_nm
            * self.bandwidth_nm
            * self.reflectance
            * jnp.square(self.fov_rad)
            * jnp.square(self.aperture_m)
        )

    def photons(self):
        """Background photons in the integration window, N_bg."""
        return self.flux_W() * self.integration_s / photon_energy_of(self.wavelength_m)

    def noise_equivalent_photons(self, nei):
        """NEI_eff = sqrt(NEI² + F·N_bg) [photons]: the background's shot noise added."""
        return jnp.sqrt(jnp.square(nei) + self.excess_noise * self.photons())


class MinSignalThreshold(eqx.Module):
    """A minimum detectable signal ``min_signal`` [W or J, the transmitter's unit] (K:
    30 nW); ``signal`` names that unit (``"power"`` or ``"energy"``)."""

    min_signal: Any
    signal: str = eqx.field(static=True, default="power")

    @property
    def file_key(self) -> str:
        """The scene-file key that sets this threshold (for messages)."""
        unit = "power_W" if self.signal == "power" else "energy_J"
        return f"receiver.min_detectable_{unit}"

    def value(self):
        """S_th in the transmitter's unit."""
        return self.min_signal

    def log_value(self):
        """log S_th."""
        return jnp.log(self.value())


class NEIThreshold(eqx.Module):
    """S_th = N_f·NEI·E_ph [J] (V(15)): ``factor`` N_f [1], ``nei_photons`` NEI,
    ``wavelength_m`` λ [m]; the NEI grows by the ``background``'s shot noise where
    there is one."""

    factor: Any
    nei_photons: Any
    wavelength_m: Any
    background: SolarBackground | None = None

    file_key: ClassVar[str] = "receiver.nei_photons"

    def value(self):
        """S_th [J]."""
        nei = self.nei_photons
        if self.background is not None:
            nei = self.background.noise_equivalent_photons(nei)
        return self.factor * nei * photon_energy_of(self.wavelength_m)

    def log_value(self):
        """log S_th."""
        return jnp.log(self.value())


class NEPThreshold(eqx.Module):
    """S_th from a noise-equivalent power ``nep_W`` [W]: ``N_f·NEP·T_p`` [J] for an
    energy threshold (a square pulse of width ``pulse_width_s`` T_p; V(17) without its
    spurious E_ph) or ``N_f·NEP`` [W] for a power one (``signal``). With a
    ``background``, the NEP is turned into photons over T_p, raised as the NEI is, and
    turned back."""

    factor: Any
    nep_W: Any
    pulse_width_s: Any = None
    background: SolarBackground | None = None
    signal: str = eqx.field(static=True, default="energy")

    file_key: ClassVar[str] = "receiver.nep_W"

    def value(self):
        """S_th in the transmitter's unit."""
        nep = self.nep_W
        bg = self.background
        if bg is not None:
            tp, eph = self.pulse_width_s, photon_energy_of(bg.wavelength_m)
            nep = bg.noise_equivalent_photons(nep * tp / eph) * eph / tp
        if self.signal == "energy":
            return self.factor * nep * self.pulse_width_s
        return self.factor * nep

    def log_value(self):
        """log S_th."""
        return jnp.log(self.value())


Threshold = MinSignalThreshold | NEIThreshold | NEPThreshold


class Photodetector(eqx.Module):
    """The detector's currents: ``responsivity_A_W`` ℜ [A/W] and ``dark_current_A`` I_d
    [A] (None where the scene gives none)."""

    responsivity_A_W: Any
    dark_current_A: Any = None

    def photocurrent_A(self, power_W):
        """I = ℜ·P [A] for an optical power P [W]."""
        return self.responsivity_A_W * power_W


def radiometry_component(params, config) -> Radiometry:
    """The scene's collection factor (``radiometry`` at the top of the file)."""
    return Radiometry(params["aperture_m"], COLLECTION_DENOMINATOR[config.radiometry])


def background_component(params, config) -> SolarBackground | None:
    """The scene's ``[background]``, or None without one."""
    if not config.background:
        return None
    return SolarBackground(
        params["bg_irradiance_W_m2_nm"],
        params["bg_bandwidth_nm"],
        params["bg_reflectance"],
        params["bg_fov_rad"],
        params["aperture_m"],
        params["bg_integration_s"],
        params["bg_excess_noise"],
        params["wavelength_m"],
    )


def threshold_component(params, config) -> Threshold:
    """The threshold the scene's receiver names, with its background."""
    if config.threshold == "min_signal":
        return MinSignalThreshold(params["min_signal"], config.signal)
    background = background_component(params, config)
    if config.threshold == "nei":
        return NEIThreshold(
            params["threshold_factor"], params["nei_photons"], params["wavelength_m"], background
        )
    return NEPThreshold(
        params["threshold_factor"],
        params["nep_W"],
        params.get("pulse_width_s"),
        background,
        config.signal,
    )


def photodetector_component(params, config) -> Photodetector | None:
    """The detector's currents (``receiver.responsivity_A_W``), or None without them."""
    if not config.receiver_currents:
        return None
    return Photodetector(
        params["responsivity_A_W"], params["dark_current_A"] if config.dark_current else None
    )


# --------------------------------------------------------------------------------------
# The same quantities for a scene
# --------------------------------------------------------------------------------------
def log_collection_constant(scene):
    """log(D²/4) (Lambertian) or log(D²/8) (hemispherical): Ω(R)·R²."""
    return scene.radiometry.log_collection()


def photon_energy(scene):
    """E_ph = hc/λ [J] (V(16))."""
    return photon_energy_of(scene.params["wavelength_m"])


def _background(scene) -> SolarBackground:
    bg = scene.background
    if bg is None:
        from lrfcal.errors import SceneError

        raise SceneError(f"{scene.config.source_path}: background: the scene has none")
    return bg


def background_flux_W(scene):
    """Solar background power on the detector Φ_e [W], V(25)."""
    return _background(scene).flux_W()


def background_photons(scene):
    """Background photons in the integration window, N_bg."""
    return _background(scene).photons()


def threshold(scene):
    """Detection threshold S_th in the transmitter's unit (J or W)."""
    return scene.threshold.value()


def log_threshold(scene):
    """log S_th."""
    return scene.threshold.log_value()


# --------------------------------------------------------------------------------------
# Receiver currents and SNR (needs ``receiver.responsivity_A_W``; reporting only: nothing
# here enters the link gain or the threshold).
# --------------------------------------------------------------------------------------
ELEMENTARY_CHARGE_C = 1.602176634e-19  # [C], exact (SI 2019)


def _photodetector(scene) -> Photodetector:
    detector = scene.photodetector
    if detector is None:
        from lrfcal.errors import SceneError

        raise SceneError(
            f"{scene.config.source_path}: receiver.responsivity_A_W: needed for photocurrents"
        )
    return detector


def background_photocurrent_A(scene):
    """I_bg = ℜ·Φ_e [A]: the solar background's photocurrent (V, after V(25): about
    38 nA at ℜ = 1 A/W for V's example; M times more for an APD of gain M)."""
    return _photodetector(scene).photocurrent_A(background_flux_W(scene))


def dark_current_A(scene):
    """I_d [A] (``receiver.dark_current_nA``; 0 when not given)."""
    detector = scene.photodetector
    if detector is None or detector.dark_current_A is None:
        return 0.0
    return detector.dark_current_A


def received_peak_power_W(scene, received_signal):
    """Peak optical power of a return [W]: the signal itself for a power scene, E_rx/τ
    (square pulse, ``receiver.pulse_width_ns``) for an energy scene."""
    if scene.config.signal == "power":
        return received_signal
    p = scene.params
    if "pulse_width_s" in p:
        return received_signal / p["pulse_width_s"]
    if scene.config.pulse_width_ns is not None:
        return received_signal / (scene.config.pulse_width_ns * 1e-9)
    from lrfcal.errors import SceneError

    raise SceneError(
        f"{scene.config.source_path}: receiver.pulse_width_ns: needed to turn a received "
        "pulse energy into a peak power and a photocurrent"
    )


def signal_photocurrent_A(scene, received_signal):
    """I_s = ℜ·P_rx,peak [A] for a received signal in the transmitter's unit."""
    return _photodetector(scene).photocurrent_A(received_peak_power_W(scene, received_signal))


def shot_noise_snr(scene, received_signal):
    """I_s/sqrt(2qB(I_s + I_bg + I_d)): the SNR from the shot noise of the signal,
    background and dark currents alone, B = ``receiver.bandwidth_MHz`` (background only
    where the scene has [background]). A separate, current-domain estimate: it does not
    enter P_d, and need not agree with :func:`lrfcal.physics.link.signal_to_noise`, whose noise
    is the threshold's NEI/NEP (integrated over the pulse, not over 1/2B)."""
    p = scene.params
    if "bandwidth_Hz" not in p:
        from lrfcal.errors import SceneError

        raise SceneError(
            f"{scene.config.source_path}: receiver.bandwidth_MHz: needed for shot noise"
        )
    i_s = signal_photocurrent_A(scene, received_signal)
    total = i_s + dark_current_A(scene)
    if scene.background is not None:
        total = total + background_photocurrent_A(scene)
    return i_s / jnp.sqrt(2.0 * ELEMENTARY_CHARGE_C * p["bandwidth_Hz"] * total)
