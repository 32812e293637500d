"""The calibrated parameters, by their mission names (the lowest layer: imports nothing).

Every module that lists parameters (priors, the calibration model, diagnostics, the
report, the uncertainty budget, SBC, forecasts) takes its list from here.

==================  ======  ================================================================
name                unit    meaning
==================  ======  ================================================================
``C``               [-]     operational coefficient: the system's loss factor against the
                            ideal range equation (scene ``calibration.operational_coefficient``)
``rho``             [-]     target reflectance ρ (scene ``target.reflectance``)
``alpha_per_km``    [1/km]  atmospheric extinction coefficient α (scene
                            ``atmosphere.extinction_per_km``)
``cos_phi``         [-]     cosine of the incidence angle φ on the target (scene
                            ``target.cos_incidence``)
``sigma_obs``       [-]     observation noise: standard deviation of ln(reported max range)
                            about the model's ln R_max (not a scene field)
==================  ======  ================================================================

Derived, in posteriors: ``log_identified`` [-] = ln(C·ρ·cos φ), the one combination of
C, ρ and cos φ that the range equation sees (PHYSICS.md §6).
"""

from __future__ import annotations

__all__ = [
    "PARAMETERS",
    "PHYSICAL_PARAMETERS",
    "RIDGE_PARAMETERS",
    "REPORTED_VARIABLES",
    "TEXT_NAMES",
]

#: Every parameter that can carry a prior, in reporting order.
PARAMETERS: tuple[str, ...] = ("C", "rho", "alpha_per_km", "cos_phi", "sigma_obs")
#: The parameters of the range equation (all of :data:`PARAMETERS` but ``sigma_obs``):
#: those a scene holds and a forecast or an uncertainty budget can vary.
PHYSICAL_PARAMETERS: tuple[str, ...] = PARAMETERS[:4]
#: C, ρ and cos φ enter the range equation only as the product C·ρ·cos φ (PHYSICS.md §6).
RIDGE_PARAMETERS: tuple[str, ...] = ("C", "rho", "cos_phi")
#: Posterior variables summarised by the diagnostics and the report.
REPORTED_VARIABLES: tuple[str, ...] = PARAMETERS + ("log_identified",)
#: Names in text output that are not a parameter's own: the uncertainty budget's index of
#: ln(C·ρ·cos φ) is that of the product C·ρ·cos φ (a one-to-one function of it), so it is
#: shown as the product, in the mission names' spelling.
TEXT_NAMES: dict[str, str] = {"log_identified": "C*rho*cos_phi"}
