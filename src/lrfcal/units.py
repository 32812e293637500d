"""Unit conversions, applied once at the edge (file and CLI input), never inside the physics.

Every user-facing field name ends in its unit (``divergence_half_angle_mrad``,
``extinction_per_km``); :data:`SUFFIX_TO_SI` maps the suffix to the factor that turns
the value into SI.
"""

from __future__ import annotations

#: Planck constant times speed of light [J m] (CODATA 2018, exact).
HC_J_M = 6.62607015e-34 * 299792458.0
#: hc in the units V(16) prints [J nm].
HC_J_NM = HC_J_M * 1e9
SPEED_OF_LIGHT_M_S = 299792458.0
#: Refractive index of air at 20 °C, sea level, 50 % RH, 450 ppm CO2 (V, "Refractive Index").
STANDARD_AIR_REFRACTIVE_INDEX = 1.000268148

#: Factor from the unit named by a field-name suffix to SI.
SUFFIX_TO_SI: dict[str, float] = {
    "m": 1.0,
    "km": 1e3,
    "mm": 1e-3,
    "nm": 1e-9,
    "mrad": 1e-3,
    "urad": 1e-6,
    "rad": 1.0,
    "ns": 1e-9,
    "s": 1.0,
    "J": 1.0,
    "uJ": 1e-6,
    "mJ": 1e-3,
    "W": 1.0,
    "nW": 1e-9,
    "MHz": 1e6,
    "Hz": 1.0,
    "per_km": 1e-3,
    "per_m": 1.0,
}


def photon_energy_J(wavelength_m):
    """Photon energy ``E_ph = hc/λ`` [J] for a wavelength [m], V(16)."""
    return HC_J_M / wavelength_m


def km_to_m(x):
    return x * 1e3


def per_km_to_per_m(x):
    return x * 1e-3
