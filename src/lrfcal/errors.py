"""Error types shared by layers that must not import each other (imports nothing).

:class:`LrfcalError` is the base of every error lrfcal raises for a user to read (a bad
scene, data file, prior, option, request or output); each also keeps its standard base
(``SceneError`` is a ``ValueError`` too), so ``except ValueError`` keeps working. The
command line prints one ``error: ...`` line for any of them and exits with the class's
:attr:`~LrfcalError.exit_status` (2, a user's mistake; 1, the system failed). Warnings
derive from :class:`LrfcalWarning`.

:class:`ForecastError` is raised by the forecast request checks
(:mod:`lrfcal.forecasting.request`), the forecast writer (:mod:`lrfcal.forecasting.output`) and the
decision tools; ``from lrfcal.forecasting.core import ForecastError`` keeps working.
"""

from __future__ import annotations

__all__ = ["ForecastError", "LrfcalError", "LrfcalWarning", "OutputWriteError"]


class LrfcalError(Exception):
    """Base of lrfcal's errors: a message meant for the user, one line on the CLI."""

    #: the command line's exit status for this error (2: the user's input is wrong)
    exit_status: int = 2


class LrfcalWarning(UserWarning):
    """Base of lrfcal's warnings."""


class OutputWriteError(LrfcalError, OSError):
    """An output could not be written for a system reason (no space left, a file-size
    limit, permissions, a read-only file system, an I/O error). The target is left as
    before and no temporary file remains; the CLI exits 1."""

    exit_status = 1

    def __init__(self, errno_: int, message: str, filename: str) -> None:
        OSError.__init__(self, errno_, message, filename)
        self.message = message

    def __str__(self) -> str:
        return self.message


class ForecastError(LrfcalError, ValueError):
    """Bad forecast request (unknown field, bad override, unknown group, bad knob) or bad
    forecast output path; the CLI prints ``error: ...`` and exits 2."""


class ObservationError(LrfcalError, ValueError):
    """Bad observation input; the message names the file, row and column."""


class SimulationError(ObservationError):
    """A simulation request that is out of bounds (one line naming the argument)."""


class SceneError(LrfcalError, ValueError):
    """A scene file or override is invalid. The message names the file and the key."""


class CalibrationError(LrfcalError, ValueError):
    """Priors, data and scene do not fit together; the message says which."""


class OptionError(CalibrationError):
    """A bad combination of calibration options (one line, before any compilation)."""


class PriorError(LrfcalError, ValueError):
    """A bad prior specification; names the file and the parameter.

    ``normal`` priors are truncated to the parameter's support (all are positive).
    """


class SamplerError(LrfcalError, ValueError):
    """Bad sampler settings (one line)."""


class ClimatologyError(LrfcalError, ValueError):
    """A bad climatology file or spec (names the file, row and column)."""


class ClusterError(LrfcalError, ValueError):
    """A dask cluster that cannot be used as asked (bad ``workers``, an address that does
    not answer); one line."""


class CompareError(LrfcalError, ValueError):
    """Posteriors that cannot be compared (one line naming the file)."""


class DataPathWarning(LrfcalWarning):
    """Two posteriors of the same observations read from different data files."""


class DesignError(LrfcalError, ValueError):
    """A design request that cannot be answered as posed (bad variable, bounds, field)."""


class ExampleError(LrfcalError, LookupError):
    """An unknown or ambiguous bundled example name (:mod:`lrfcal.examples`); the message
    says which names there are."""


class FlatTopOverlapWarning(LrfcalWarning):
    """A flat-top scene that does not name ``flat_top_overlap`` gets the exact overlap,
    whose F is up to 9.8 % below the capped V(14) form on V's tilted square (49 % on a
    2.3 m × 0.5 m target), so its R_max is shorter; the notice says so on load. Name the
    key to choose and silence it."""


class Float32Warning(LrfcalWarning):
    """lrfcal is computing in float32 because JAX's x64 mode is off."""


class MissingExtraError(LrfcalError, ImportError):
    """A part of lrfcal used without the packages of its optional extra (the notebooks
    and the HTML report need ``lrfcal[report]``): one line naming the missing packages
    and the ``pip install`` command; the CLI exits 2."""

    def __init__(self, extra: str, missing, needed_by: str) -> None:
        self.extra = extra
        self.missing = tuple(missing)
        super().__init__(
            f"{needed_by} need the {extra} extra (not installed: "
            f"{', '.join(self.missing)}): pip install 'lrfcal[{extra}]'",
            name=self.missing[0] if self.missing else None,
        )

    def __str__(self) -> str:
        return self.msg


class ParetoKWarning(LrfcalWarning):
    """PSIS-LOO is unreliable for some rows (Pareto k above the threshold)."""


class PlanError(LrfcalError, ValueError):
    """Bad plan input (target, candidate file, knob); the message names the culprit."""


class ReportError(LrfcalError, RuntimeError):
    """A report could not be produced; the message names the failing cell."""


class RequirementError(LrfcalError, ValueError):
    """A requirement string that does not parse (the message names the bad part)."""


class SceneMismatchError(LrfcalError, ValueError):
    """As :class:`SceneMismatchWarning`, raised under ``strict``."""


class SceneMismatchWarning(LrfcalWarning):
    """A forecast scene differs from the scene the posterior was calibrated on."""


class UserError(LrfcalError):
    """A user's mistake: main() prints it as one line and exits 2."""
