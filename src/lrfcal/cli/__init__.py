"""The ``lrfcal`` command line.

A user's mistake gives one line naming the file, field or row, and exit status 2; no
traceback.

One module per command (``lrfcal/cli/<command>.py``), each with ``PATHS`` (its output-path
rules, lrfcal.cli.paths), ``add_parser(sub)`` and ``run(args)``; build_parser finds them.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from lrfcal.cli.common import EXIT_USER, UserError, one_line
from lrfcal.cli.paths import PATH_RULES, check_paths, output_files
from lrfcal.range_report import range_report

__all__ = ["main", "build_parser", "check_paths", "one_line", "range_report", "UserError"]

#: The commands in the order ``lrfcal -h`` lists them; any other command module found in
#: the package follows, alphabetically.
COMMANDS = ("range", "calibrate", "simulate", "forecast", "report", "sbc", "bench", "demo")
_NOT_COMMANDS = {"common", "paths", "__main__"}


def command_modules() -> list:
    """Every command module of the package, in ``lrfcal -h`` order."""
    found = {m.name for m in pkgutil.iter_modules(__path__)} - _NOT_COMMANDS
    order = [c for c in COMMANDS if c in found] + sorted(found - set(COMMANDS))
    mods = [importlib.import_module(f"{__name__}.{name}") for name in order]
    return [m for m in mods if hasattr(m, "add_parser")]


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one line on stderr (exit 2), like every other
    user error; ``lrfcal CMD -h`` still shows the full usage."""

    def error(self, message):
        self.exit(EXIT_USER, f"error: {self.prog}: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="lrfcal", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for mod in command_modules():
        name = mod.__name__.rsplit(".", 1)[1]
        PATH_RULES[name] = mod.PATHS
        mod.add_parser(sub)
    return ap


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that atomic writers remove their temp file."""


def _on_sigterm(signum, frame):
    raise _Terminated()


EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading

    args = build_parser().parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _run(args)
    except KeyboardInterrupt:
        print(_stopped("interrupted (Ctrl-C)", args), file=sys.stderr)
        return EXIT_INTERRUPTED
    except _Terminated:
        print(_stopped("terminated (SIGTERM)", args), file=sys.stderr)
        return EXIT_TERMINATED
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _stopped(what: str, args) -> str:
    outs = [str(p) for _f, p in output_files(args)]
    kept = f"; {', '.join(outs)} left as before" if outs else ""
    return f"error: lrfcal {args.cmd}: {what}{kept}"


def _run(args) -> int:
    from lrfcal.data import ObservationError
    from lrfcal.errors import ForecastError
    from lrfcal.inference.model import CalibrationError
    from lrfcal.inference.priors import PriorError
    from lrfcal.provenance import SceneMismatchError
    from lrfcal.scene import SceneError

    try:
        check_paths(args)
        return args.func(args)
    except (
        UserError,
        SceneError,
        ObservationError,
        PriorError,
        CalibrationError,
        ForecastError,
        SceneMismatchError,
        FileNotFoundError,
    ) as e:
        print(f"error: {one_line(str(e))}", file=sys.stderr)
        return EXIT_USER
