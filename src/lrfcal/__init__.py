"""lrfcal: Bayesian calibration and uncertainty for laser rangefinder range performance.

The physics (Kruapech & Widjaja 2010, Williams & Huntington 2018) is a differentiable
JAX forward model in log space. This module is the workflow surface: read a scene and
observations, calibrate, forecast. Everything else lives in its subpackage:

* :mod:`lrfcal.scene`: the field schema, :class:`~lrfcal.scene.scene.Scene` and the parser;
* :mod:`lrfcal.physics`: beam, target, atmosphere, receiver, link gain, detection, R_max;
* :mod:`lrfcal.inference`: observations, priors, the model, samplers, posterior files;
* :mod:`lrfcal.forecasting`: the kernels behind :func:`forecast`;
* :mod:`lrfcal.decisions`: design, availability, plan, compare;
* :mod:`lrfcal.report`: figures, the HTML report and the notebooks;
* :mod:`lrfcal.errors`: :class:`~lrfcal.errors.LrfcalError` and every error and warning;
* :mod:`lrfcal.examples`: the bundled scenes, data and notebooks.
"""

import importlib

from lrfcal.version import __version__

# The names load on first use (PEP 562), so that ``import lrfcal.cli`` (the console
# script) starts in milliseconds and installs its Ctrl-C handling before JAX loads.
TYPE_CHECKING = False  # (not typing's: importing typing alone costs more than the rest)
if TYPE_CHECKING:
    from lrfcal.errors import LrfcalError, LrfcalWarning
    from lrfcal.forecasting.core import forecast
    from lrfcal.inference.calibrate import calibrate
    from lrfcal.inference.fleet import calibrate_many
    from lrfcal.inference.observations import Observations, load_observations
    from lrfcal.inference.posterior import read_posterior, write_posterior
    from lrfcal.inference.priors import load_priors
    from lrfcal.inference.simulate import simulate
    from lrfcal.physics.detection import detection_probability, range_at_probability
    from lrfcal.physics.link import link_gain, received_signal
    from lrfcal.physics.rmax import (
        crossover_range,
        max_range,
        max_range_closed_form,
        operational_coefficient,
        overfill_range,
        regime,
    )
    from lrfcal.physics.special import lambertw
    from lrfcal.scene.parse import load_scene, parse_scene
    from lrfcal.scene.provenance import check_posterior_scene
    from lrfcal.scene.scene import Scene, with_params

#: module -> the public names it provides
_EXPORTS: dict[str, tuple[str, ...]] = {
    "lrfcal.errors": ("LrfcalError", "LrfcalWarning"),
    "lrfcal.forecasting.core": ("forecast",),
    "lrfcal.inference.calibrate": ("calibrate",),
    "lrfcal.inference.fleet": ("calibrate_many",),
    "lrfcal.inference.observations": ("Observations", "load_observations"),
    "lrfcal.inference.posterior": ("read_posterior", "write_posterior"),
    "lrfcal.inference.priors": ("load_priors",),
    "lrfcal.inference.simulate": ("simulate",),
    "lrfcal.physics.detection": ("detection_probability", "range_at_probability"),
    "lrfcal.physics.link": ("link_gain", "received_signal"),
    "lrfcal.physics.rmax": (
        "crossover_range",
        "max_range",
        "max_range_closed_form",
        "operational_coefficient",
        "overfill_range",
        "regime",
    ),
    "lrfcal.physics.special": ("lambertw",),
    "lrfcal.scene.parse": ("load_scene", "parse_scene"),
    "lrfcal.scene.provenance": ("check_posterior_scene",),
    "lrfcal.scene.scene": ("Scene", "with_params"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}


#: the subpackages, imported on first attribute access (``lrfcal.decisions.plan``)
_SUBPACKAGES = (
    "decisions",
    "errors",
    "examples",
    "forecasting",
    "inference",
    "physics",
    "report",
    "scene",
)


def __getattr__(name: str):
    mod = _WHERE.get(name)
    if mod is None and name in _SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


__all__ = [
    "__version__",
    "LrfcalError",
    "LrfcalWarning",
    "Observations",
    "Scene",
    "calibrate",
    "calibrate_many",
    "check_posterior_scene",
    "crossover_range",
    "detection_probability",
    "forecast",
    "lambertw",
    "link_gain",
    "load_observations",
    "load_priors",
    "load_scene",
    "max_range",
    "max_range_closed_form",
    "operational_coefficient",
    "overfill_range",
    "parse_scene",
    "range_at_probability",
    "read_posterior",
    "received_signal",
    "regime",
    "simulate",
    "with_params",
    "write_posterior",
]
