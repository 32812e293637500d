"""Error types shared by layers that must not import each other (imports nothing).

:class:`ForecastError` is raised by the forecast request checks
(:mod:`lrfcal.forecast_plan`), the forecast writer (:mod:`lrfcal.forecast_io`) and the
decision tools; ``from lrfcal.forecast import ForecastError`` keeps working.
"""

from __future__ import annotations

__all__ = ["ForecastError"]


class ForecastError(ValueError):
    """Bad forecast request (unknown field, bad override, unknown group, bad knob) or bad
    forecast output path; the CLI prints ``error: ...`` and exits 2."""
