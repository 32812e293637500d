"""lrfcal: Bayesian calibration and uncertainty for laser rangefinder range performance.

The physics (Kruapech & Widjaja 2010, Williams & Huntington 2018) is a differentiable
JAX forward model in log space; see PHYSICS.md in the project for the equations.
"""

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
from lrfcal.scene import Scene, SceneConfig, SceneError, load_scene, parse_scene, with_params
from lrfcal.special import lambertw, log1mexp
from lrfcal.version import __version__

__all__ = [
    "__version__",
    "Float32Warning",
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
