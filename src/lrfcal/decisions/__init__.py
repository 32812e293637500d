"""From forecasts to decisions, one module each:

* :mod:`~lrfcal.decisions.design`: what it takes to meet a requirement (``lrfcal design``;
  the requirement syntax in :mod:`~lrfcal.decisions.requirement`);
* :mod:`~lrfcal.decisions.availability`: site availability over a weather climatology
  (``lrfcal forecast --climatology``; readers in :mod:`~lrfcal.decisions.climatology`);
* :mod:`~lrfcal.decisions.sitemap`: that availability at many sites (``lrfcal map``;
  in-process, or on dask.distributed workers with the ``lrfcal[distributed]`` extra);
* :mod:`~lrfcal.decisions.plan`: the next trial to run (``lrfcal plan``; targets and
  candidate files in :mod:`~lrfcal.decisions.target`);
* :mod:`~lrfcal.decisions.compare`: PSIS-LOO model comparison (``lrfcal compare``).

The names are imported explicitly: a function that shares its module's name (``design``,
``availability``, ``plan``, ``compare``) is bound after its module, so the package
attribute is always the function, however often it is called or imported.
"""

from __future__ import annotations

from lrfcal.decisions.availability import (
    availability,
    availability_table,
    format_availability,
    plot_availability,
    write_availability,
)
from lrfcal.decisions.climatology import Climatology, load_climatology, read_climatology
from lrfcal.decisions.compare import compare, plot_compare
from lrfcal.decisions.design import design, plot_design
from lrfcal.decisions.plan import format_plan, plan, plan_table, plot_plan, write_plan
from lrfcal.decisions.requirement import Requirement, parse_requirement
from lrfcal.decisions.sitemap import availability_map, read_sites, synthetic_sites
from lrfcal.decisions.target import Target, load_candidates, parse_target
from lrfcal.errors import (
    ClimatologyError,
    CompareError,
    DataPathWarning,
    DesignError,
    ParetoKWarning,
    PlanError,
    RequirementError,
)

__all__ = [
    "Climatology",
    "ClimatologyError",
    "CompareError",
    "DataPathWarning",
    "DesignError",
    "ParetoKWarning",
    "PlanError",
    "Requirement",
    "RequirementError",
    "Target",
    "availability",
    "availability_map",
    "availability_table",
    "compare",
    "design",
    "format_availability",
    "format_plan",
    "load_candidates",
    "load_climatology",
    "parse_requirement",
    "parse_target",
    "plan",
    "plan_table",
    "plot_availability",
    "plot_compare",
    "plot_design",
    "plot_plan",
    "read_climatology",
    "read_sites",
    "synthetic_sites",
    "write_availability",
    "write_plan",
]
