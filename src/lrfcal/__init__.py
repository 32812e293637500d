"""lrfcal: Bayesian calibration and uncertainty for laser rangefinder range performance.

The physics (Kruapech & Widjaja 2010, Williams & Huntington 2018) is a differentiable
JAX forward model in log space; see PHYSICS.md in the project for the equations.
"""

import importlib
import sys
import types

from lrfcal.version import __version__

# The public names load on first use (PEP 562), so that ``import lrfcal.cli`` (the console
# script) starts in milliseconds and installs its Ctrl-C handling before JAX loads.
TYPE_CHECKING = False  # (not typing's: importing typing alone costs more than the rest)
if TYPE_CHECKING:
    from lrfcal.data import ObservationError, Observations, load_observations
    from lrfcal.detection import (
        detection_probability,
        false_alarm_rate,
        range_at_probability,
        signal_ratio_at_probability,
    )
    from lrfcal.effects.receiver import background_flux_W, photon_energy, threshold
    from lrfcal.forecast import ForecastError, forecast
    from lrfcal.inference.calibrate import calibrate, read_posterior, write_posterior
    from lrfcal.inference.priors import PriorError, load_priors
    from lrfcal.link import link_gain, log_gain, log_received_signal, received_signal
    from lrfcal.precision import Float32Warning
    from lrfcal.provenance import SceneMismatchWarning, check_posterior_scene, scene_sha256
    from lrfcal.rmax import (
        ClosedForm,
        MaxRange,
        Status,
        crossover_range,
        max_range,
        max_range_closed_form,
        operational_coefficient,
        overfill_range,
        regime,
    )
    from lrfcal.scene import (
        FlatTopOverlapWarning,
        Scene,
        SceneConfig,
        SceneError,
        load_scene,
        parse_scene,
        with_params,
    )
    from lrfcal.special import lambertw, log1mexp

#: module -> the public names it provides
_EXPORTS: dict[str, tuple[str, ...]] = {
    "lrfcal.data": ("ObservationError", "Observations", "load_observations"),
    "lrfcal.detection": (
        "detection_probability",
        "false_alarm_rate",
        "range_at_probability",
        "signal_ratio_at_probability",
    ),
    "lrfcal.effects.receiver": ("background_flux_W", "photon_energy", "threshold"),
    "lrfcal.forecast": ("ForecastError", "forecast"),
    "lrfcal.inference.calibrate": ("calibrate", "read_posterior", "write_posterior"),
    "lrfcal.inference.priors": ("PriorError", "load_priors"),
    "lrfcal.link": ("link_gain", "log_gain", "log_received_signal", "received_signal"),
    "lrfcal.precision": ("Float32Warning",),
    "lrfcal.provenance": ("SceneMismatchWarning", "check_posterior_scene", "scene_sha256"),
    "lrfcal.rmax": (
        "ClosedForm",
        "MaxRange",
        "Status",
        "crossover_range",
        "max_range",
        "max_range_closed_form",
        "operational_coefficient",
        "overfill_range",
        "regime",
    ),
    "lrfcal.scene": (
        "FlatTopOverlapWarning",
        "Scene",
        "SceneConfig",
        "SceneError",
        "load_scene",
        "parse_scene",
        "with_params",
    ),
    "lrfcal.special": ("lambertw", "log1mexp"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}


def __getattr__(name: str):
    mod = _WHERE.get(name)
    if mod is None and not name.startswith("_"):
        try:  # a submodule not imported yet (``lrfcal.scene`` after ``import lrfcal``)
            return importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


class _Package(types.ModuleType):
    """A public name that is also a submodule's name (``lrfcal.forecast``, the function,
    in ``lrfcal/forecast.py``) stays the public object when the submodule is imported,
    as it would with eager imports."""

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, types.ModuleType) and _WHERE.get(name) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

__all__ = [
    "__version__",
    "Float32Warning",
    "FlatTopOverlapWarning",
    "SceneMismatchWarning",
    "check_posterior_scene",
    "scene_sha256",
    "ForecastError",
    "forecast",
    "ObservationError",
    "Observations",
    "PriorError",
    "calibrate",
    "load_observations",
    "load_priors",
    "read_posterior",
    "write_posterior",
    "ClosedForm",
    "MaxRange",
    "Scene",
    "SceneConfig",
    "SceneError",
    "Status",
    "background_flux_W",
    "crossover_range",
    "detection_probability",
    "false_alarm_rate",
    "lambertw",
    "link_gain",
    "load_scene",
    "log1mexp",
    "log_gain",
    "log_received_signal",
    "max_range",
    "max_range_closed_form",
    "operational_coefficient",
    "overfill_range",
    "parse_scene",
    "photon_energy",
    "range_at_probability",
    "received_signal",
    "regime",
    "signal_ratio_at_probability",
    "threshold",
    "with_params",
]
