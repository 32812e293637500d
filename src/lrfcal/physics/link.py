r"""The link budget: log G(R), the sum of the log factors of the effects a scene names.

.. math::

    S_{rx}(R) = S_{tx}\,G(R), \qquad
    G(R) = C\,\eta_{tx}\eta_{rx}\,T(R)^2\,F(R)\,\rho_{eff}\,\Omega(R)\,[f_{solid}]

(PHYSICS.md §1; K(21)/K(24) with the hemispherical Ω, V(13)/V(14) with the Lambertian
one). Each bracketed or optional factor is added only when the scene has the effect,
so an absent effect costs nothing and is not in the traced program.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from lrfcal.physics.atmosphere import extinction_per_m
from lrfcal.physics.orientation import log_effective_reflectance

if TYPE_CHECKING:
    from lrfcal.scene.scene import Scene

__all__ = [
    "log_gain",
    "link_gain",
    "received_signal",
    "log_received_signal",
    "log_range_independent_gain",
    "log_required_gain",
    "log_gain_at_log_range",
    "signal_to_noise",
]


def log_range_independent_gain(scene: Scene):
    """log of C·η_tx·η_rx·ρ_eff·D²/c·[f_solid], every factor that does not depend on R
    (D²/c from ``scene.radiometry``, f_solid from ``scene.solid_fraction``)."""
    p = scene.params
    out = (
        jnp.log(p["C"])
        + jnp.log(p["eta_tx"])
        + jnp.log(p["eta_rx"])
        + log_effective_reflectance(scene)
        + scene.radiometry.log_collection()
    )
    solid = scene.solid_fraction
    if solid is not None:
        out = out + solid.log_factor()
    return out


def _log_gain(scene: Scene, r, log_r):
    target, beam = scene.target, scene.beam
    f = target.fraction(beam, r)
    if f is not None:  # one log for F(R)·Ω(R)R²/R²: the hot path
        out = log_range_independent_gain(scene) + jnp.log(f / jnp.square(r))
    else:
        out = log_range_independent_gain(scene) - 2.0 * log_r
        log_f = target.log_fraction(beam, log_r)
        if log_f is not None:
            out = out + log_f
    sigma = extinction_per_m(scene)
    if sigma is not None:
        out = out - 2.0 * sigma * r  # T² = exp(-2σR), K(11)
    return out


def log_gain_at_log_range(scene: Scene, log_r):
    """log G at log R [log m]; the solver's working form."""
    return _log_gain(scene, jnp.exp(log_r), log_r)


def log_gain(scene: Scene, range_m):
    """log G(R), the dimensionless link gain, for range R [m] (any shape; broadcasts)."""
    r = jnp.asarray(range_m)
    if not jnp.issubdtype(r.dtype, jnp.floating):
        r = r.astype(jnp.result_type(float))
    return _log_gain(scene, r, jnp.log(r))


def link_gain(scene: Scene, range_m):
    """G(R) = S_rx/S_tx [dimensionless]. Computed as exp(log G)."""
    return jnp.exp(log_gain(scene, range_m))


def log_received_signal(scene: Scene, range_m):
    """log S_rx(R) with S_rx in the transmitter's unit."""
    return jnp.log(scene.params["tx_signal"]) + log_gain(scene, range_m)


def received_signal(scene: Scene, range_m):
    """Received signal S_rx(R) = S_tx·G(R) [J for pulse_energy_J, W for peak_power_W]."""
    return jnp.exp(log_received_signal(scene, range_m))


def log_required_gain(scene: Scene):
    """log(S_th/S_tx): the gain at which the return just reaches the threshold
    (``scene.threshold``, :mod:`lrfcal.physics.receiver`)."""
    return scene.threshold.log_value() - jnp.log(scene.params["tx_signal"])


def signal_to_noise(scene: Scene, range_m):
    """SNR(R) = N_f·S_rx/S_th: the return over the detection model's noise σ_n = S_th/N_f
    (background included where the scene has one), so that P_d = Φ(SNR - N_f) without
    fading; 50 % at SNR = N_f. Needs receiver.threshold_factor."""
    if "threshold_factor" not in scene.params:
        from lrfcal.errors import SceneError

        raise SceneError(
            f"{scene.config.source_path}: receiver.threshold_factor: needed for the SNR "
            "(the noise is S_th/N_f)"
        )
    return scene.params["threshold_factor"] * jnp.exp(
        log_gain(scene, range_m) - log_required_gain(scene)
    )
