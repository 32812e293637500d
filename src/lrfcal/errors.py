"""Error types shared by layers that must not import each other (imports nothing).

:class:`LrfcalError` is the base of every error lrfcal raises for a user to read (a bad
scene, data file, prior, option, request or output); each also keeps its standard base
(``SceneError`` is a ``ValueError`` too), so ``except ValueError`` keeps working. The
command line prints one ``error: ...`` line for any of them and exits with the class's
:attr:`~LrfcalError.exit_status` (2, a user's mistake; 1, the system failed). Warnings
derive from :class:`LrfcalWarning`.

:class:`ForecastError` is raised by the forecast request checks
(:mod:`lrfcal.forecast_plan`), the forecast writer (:mod:`lrfcal.forecast_io`) and the
decision tools; ``from lrfcal.forecast import ForecastError`` keeps working.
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
