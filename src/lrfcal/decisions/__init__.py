"""From forecasts to decisions, one module each:

* :mod:`~lrfcal.decisions.design`: what it takes to meet a requirement (``lrfcal design``;
  the requirement syntax in :mod:`~lrfcal.decisions.requirement`);
* :mod:`~lrfcal.decisions.availability`: site availability over a weather climatology
  (``lrfcal forecast --climatology``; readers in :mod:`~lrfcal.decisions.climatology`);
* :mod:`~lrfcal.decisions.plan`: the next trial to run (``lrfcal plan``; targets and
  candidate files in :mod:`~lrfcal.decisions.target`);
* :mod:`~lrfcal.decisions.compare`: PSIS-LOO model comparison (``lrfcal compare``).

The names below are loaded on first use, so importing one tool does not import the rest.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "design": ("design", "DesignError", "plot_design"),
    "requirement": ("Requirement", "RequirementError", "parse_requirement"),
    "availability": ("availability",),
    "availability_io": (
        "availability_table",
        "format_availability",
        "plot_availability",
        "write_availability",
    ),
    "climatology": ("Climatology", "ClimatologyError", "load_climatology", "read_climatology"),
    "plan": ("plan", "PlanError"),
    "plan_io": ("format_plan", "plan_table", "plot_plan", "write_plan"),
    "target": ("Target", "parse_target", "load_candidates"),
    "compare": ("compare", "plot_compare", "CompareError", "ParetoKWarning", "DataPathWarning"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
