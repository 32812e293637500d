"""What every command shares: the user-error type, JAX set-up (float64, host devices, the
persistent compile cache, XLA's log level), argument types, the posterior/scene checks,
progress on a terminal and the output tail (a file, or a CSV table on standard output)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from lrfcal.errors import UserError

EXIT_USER = 2

#: ``--out -``: the table goes to standard output as CSV (lrfcal.cli.paths)
STDOUT = "-"

#: XLA's C++ log level while a command runs, unless the user set one: 2 drops its INFO
#: and WARNING lines (start-up chatter) and keeps its errors (0: everything).
XLA_LOG_LEVEL = "2"


def quiet_xla() -> None:
    """No XLA/absl log lines on stderr in normal use: set ``TF_CPP_MIN_LOG_LEVEL`` (read
    once, when jaxlib loads; so before the first ``import jax``) unless it is set."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", XLA_LOG_LEVEL)


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask, else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity call on this platform
        return max(1, os.cpu_count() or 1)


def setup_jax(devices: int = 1) -> None:
    """Before the JAX backend starts: host devices for parallel chains (``devices``, at
    most :func:`usable_cores`: more devices than cores only share the cores; a warm
    calibration of reference problem (a), 4 chains on 2 cores, took 0.29-0.34 s on 2
    host devices and 0.35-0.39 s on 4), float64, the persistent compile cache."""
    quiet_xla()  # main() calls it before JAX loads; here for a caller without main()
    devices = min(devices, usable_cores())
    if devices > 1:
        import numpyro

        numpyro.set_host_device_count(devices)
    import jax

    jax.config.update("jax_enable_x64", True)
    persistent_compile_cache(jax)
    check_platform(jax)


def check_platform(jax) -> None:
    """Start the JAX backend now: a platform it cannot start (``JAX_PLATFORMS=cuda`` on a
    machine without a GPU, where JAX raises a bare AssertionError) is one line naming the
    setting and the way back to the CPU, exit 2."""
    try:
        jax.devices()
    except (RuntimeError, AssertionError) as e:
        wanted = jax.config.jax_platforms or os.environ.get("JAX_PLATFORMS", "")
        setting = f"JAX_PLATFORMS={wanted}: " if wanted else ""
        detail = f" ({one_line(str(e), 200)})" if str(e).strip() else ""
        raise UserError(
            f"{setting}the JAX platform {wanted or 'default'!r} is not available on this "
            f"machine{detail}; choose the CPU with JAX_PLATFORMS=cpu"
        ) from None


#: Programs that take longer than this to compile are kept in the persistent cache: 0,
#: every one. With JAX's 1 s, the ~26 small programs of a calibration (0.1 s each) were
#: compiled again by every process; a fresh ``lrfcal calibrate`` with the cache kept took
#: 12.8-14.4 s at 1 s and 7.4-10.2 s at 0 (``python -m benchmarks --knob cold_start``,
#: reference problem (a), 2 cores, load about 1).
COMPILE_CACHE_MIN_SECONDS = 0.0


def persistent_compile_cache(jax) -> None:
    """Keep compiled XLA programs between runs of the CLI (the NUTS program of a
    calibration takes most of a cold run to compile): in ``$LRFCAL_COMPILE_CACHE``, else
    ``$XDG_CACHE_HOME/lrfcal/xla`` (``~/.cache/lrfcal/xla``). ``LRFCAL_COMPILE_CACHE=0``
    turns it off; a cache directory the user set for JAX is left alone."""
    setting = os.environ.get("LRFCAL_COMPILE_CACHE", "")
    if setting == "0" or jax.config.jax_compilation_cache_dir:
        return
    if setting:
        folder = Path(setting)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache")
        folder = Path(base) / "lrfcal" / "xla"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # an unwritable cache only costs time: compile as usual
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_SECONDS)


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def positive(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (v >= 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text}")
        return v

    return conv


def bounded_int(name: str, lo: int | None = None, hi: int | None = None, why: str = ""):
    """argparse type: an integer in [lo, hi] (either end open when None); anything else
    is a usage error, one line before any work: argparse names the flag, the message the
    range. ``name`` names the converter (argparse shows it for a bad value of unknown
    kind); ``why`` says where the range comes from."""
    if lo is not None and hi is not None:
        allowed = f"an integer from {lo} to {hi}"
    elif lo is not None:
        allowed = f"an integer >= {lo}"
    elif hi is not None:
        allowed = f"an integer <= {hi}"
    else:
        allowed = "an integer"
    note = f"; {why}" if why else ""

    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"not an integer: {text!r} (expected {allowed}{note})"
            ) from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            shown = text if len(text) <= 30 else text[:27] + "..."
            raise argparse.ArgumentTypeError(f"must be {allowed}{note}, got {shown}")
        return v

    conv.__name__ = name  # argparse names the type in some messages
    return conv


#: The largest ``--seed``: numpy's RandomState (emcee's generator) takes 0 <= seed < 2**32;
#: JAX's PRNGKey and numpy's default_rng take every seed in that range.
SEED_MAX = 2**32 - 1


def seed_arg(name: str = "--seed"):
    """argparse type of a ``--seed``: 0 <= seed < 2**32 (:data:`SEED_MAX`)."""
    return bounded_int(name, 0, SEED_MAX, "0 <= seed < 2**32")


def finite_at_least(name: str, lo: float = 0.0):
    """argparse type: a finite number >= lo (``nan``, ``inf`` and less are refused)."""

    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(v) and v >= lo):
            raise argparse.ArgumentTypeError(f"must be finite and >= {lo:g}, got {text}")
        return v

    conv.__name__ = name
    return conv


def int_at_least(lo: int):
    """argparse type: an integer >= lo (a usage error, one line, before any work)."""

    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    return conv


def add_cluster_options(p, what: str) -> None:
    """``--scheduler ADDRESS`` or ``--workers N`` (one of them; neither: in this
    process), the dask options of the commands that spread work
    (:func:`lrfcal.cluster.dask_client`); ``what`` starts their help."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help=f"{what} on a running dask.distributed scheduler, e.g. tcp://host:8786 "
        "(lrfcal[distributed])",
    )
    g.add_argument(
        "--workers",
        type=int_at_least(1),
        metavar="N",
        help=f"{what} on N local worker processes (lrfcal[distributed]); "
        "neither option: in this process",
    )


def cluster_where(args) -> str:
    """Where ``--scheduler`` / ``--workers`` send the work, for the start-up line."""
    if args.scheduler is not None:
        return f"on the scheduler {args.scheduler}"
    if args.workers is not None:
        return f"on {args.workers} local worker{'s' if args.workers != 1 else ''}"
    return "in this process"


def scene_with_atmosphere(args):
    import lrfcal

    scene = lrfcal.load_scene(args.scene)
    if getattr(args, "extinction_per_km", None) is not None:
        scene = lrfcal.with_params(scene, alpha_per_km=args.extinction_per_km)
    if getattr(args, "visibility_km", None) is not None:
        if args.visibility_km <= 0:
            raise UserError(f"--visibility-km: must be positive, got {args.visibility_km}")
        scene = lrfcal.with_params(scene, visibility_km=args.visibility_km)
    return scene


def check_scene(posterior, scene, posterior_path, *, strict: bool) -> None:
    """The posterior's scene against ``scene``: one 'warning:' line on stderr when they
    differ, a UserError under ``strict`` (lrfcal.scene.provenance)."""
    import warnings

    from lrfcal.errors import SceneMismatchError, SceneMismatchWarning
    from lrfcal.scene.provenance import check_posterior_scene

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SceneMismatchWarning)
            check_posterior_scene(posterior, scene, strict=strict)
    except SceneMismatchError as e:
        raise UserError(f"{posterior_path}: {e} (--strict)") from None
    for w in caught:
        if issubclass(w.category, SceneMismatchWarning):
            print(f"warning: {posterior_path}: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def check_gate(posterior, posterior_path, *, strict: bool) -> dict[str, str]:
    """The posterior's diagnostics gate (R-hat, ESS, divergences, E-BFMI;
    lrfcal.inference.diagnostics): one 'warning:' line on stderr naming the failed
    checks, a UserError under ``strict``. Returns ``{"posterior_gate": status}`` for the
    output's attributes (design, forecast, plan and compare record it)."""
    from lrfcal.inference.diagnostics import gate_status

    status = gate_status(posterior)
    if status.startswith("failed"):
        msg = (
            f"{posterior_path}: the posterior failed its diagnostics gate "
            f"({status.removeprefix('failed: ')})"
        )
        if strict:
            raise UserError(f"{msg} (--strict)")
        print(
            f"warning: {msg}; its draws may not be a posterior sample, nor the answers "
            "below (calibrate with more draws; --strict refuses)",
            file=sys.stderr,
        )
    return {"posterior_gate": status}


def forecast_provenance(posterior, scene, posterior_path) -> dict:
    """Attributes that say which posterior and scene a forecast used."""
    from lrfcal.scene.provenance import scene_sha256, text_sha256

    a = posterior.attrs
    if scene is None:
        name, path = a.get("scene_name", ""), a.get("scene_path", "")
        sha = a.get("scene_sha256") or text_sha256(a.get("scene_toml", ""))
    else:
        name, path, sha = scene.config.name, scene.config.source_path, scene_sha256(scene)
    return {
        "scene_name": str(name),
        "scene_path": str(path),
        "scene_sha256": str(sha),
        "posterior_path": str(Path(posterior_path).resolve()),
        "posterior_scene_name": str(a.get("scene_name", "")),
        "posterior_scene_sha256": str(
            a.get("scene_sha256") or text_sha256(a.get("scene_toml", ""))
        ),
    }


def float_list(flag: str, values, positive: bool = False) -> list[float]:
    """The finite, distinct values >= 0 (> 0 with ``positive``) of a list flag; a
    UserError naming the flag and the value otherwise."""
    from lrfcal.inference.observations import parse_float

    out = []
    for text in values:
        v = parse_float(text, flag, UserError)
        if positive and not v > 0:
            raise UserError(f"{flag}: must be positive, got {text}")
        if not v >= 0:
            raise UserError(f"{flag}: must be >= 0, got {text}")
        if v in out:
            raise UserError(f"{flag}: value {text} given twice")
        out.append(v)
    return out


def one_line(msg: str, limit: int = 400) -> str:
    """A message as one line (a library's multi-line text, e.g. an HDF5 error stack, is
    cut to its first line)."""
    lines = [ln.strip() for ln in msg.strip().splitlines() if ln.strip()]
    text = lines[0] if lines else msg.strip()
    if len(lines) > 1:
        text += " (...)"
    return text if len(text) <= limit else text[: limit - 5] + " ...)"


def summary_stream(out):
    """Where a table command prints its summary for people: stdout, or stderr when the
    table itself goes to stdout (``--out -``), so that stdout is only the CSV."""
    return sys.stderr if out == STDOUT else sys.stdout


def write_outputs(out, write, plot, figure) -> None:
    """The tail every table command shares: ``write(out)`` when ``--out`` is given, then
    ``figure()`` saved to ``--plot``; each file is named once it is written (on stdout,
    on stderr after ``--out -``). ``--out -``: the CSV ``write`` makes goes to stdout
    (the writer writes a file, so the table has one format; it writes it in a temporary
    folder). ``figure`` is called only when a plot is asked for (it imports matplotlib)."""
    said = summary_stream(out)
    if out == STDOUT:
        write_to_stdout(write)
    elif out:
        write(out)
        print(f"\nwrote {out}", file=said)
    if plot:
        from lrfcal.report.figures import save_figure

        save_figure(figure(), plot)
        print(f"wrote {plot}", file=said)


def write_to_stdout(write, name: str = "table.csv") -> None:
    """``write(path)`` into a temporary folder, then that file's text to stdout."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="lrfcal-") as folder:
        path = Path(folder) / name
        write(path)
        text = path.read_text(encoding="utf-8")
    sys.stdout.write(text)
    sys.stdout.flush()


def _terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, OSError, ValueError):  # no stream, or a closed one
        return False


#: The help of every command's ``--no-progress``.
NO_PROGRESS = "no progress display (it is off anyway unless stderr and stdout are terminals)"


def progress_on(args) -> bool:
    """Show progress? Not with ``--no-progress``; otherwise only while both stderr (where
    it is drawn) and stdout are terminals: a log file or a pipe gets no
    carriage-return frames."""
    if getattr(args, "no_progress", False):
        return False
    return _terminal(sys.stderr) and _terminal(sys.stdout)


class Activity:
    """One status line on stderr while a long step runs, ``lrfcal plan: scoring 23
    candidates (12 s)``, redrawn each second and erased at the end; nothing at all when
    ``on`` is False (see :func:`progress_on`). A context manager."""

    def __init__(self, on: bool, text: str) -> None:
        self.on, self.text = on, text
        self._stop = None
        self._thread = None

    def __enter__(self):
        if self.on:
            import threading
            import time

            self._stop = threading.Event()
            start = time.monotonic()

            def draw() -> None:
                while True:
                    self._write(f"\r{self.text} ({time.monotonic() - start:.0f} s)\x1b[K")
                    if self._stop.wait(1.0):
                        break
                self._write("\r\x1b[K")

            self._thread = threading.Thread(target=draw, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()

    @staticmethod
    def _write(text: str) -> None:
        try:
            sys.stderr.write(text)
            sys.stderr.flush()
        except (AttributeError, OSError, ValueError):
            pass  # stderr gone: there is nobody to show progress to


def parse_groups(items) -> dict[str, str]:
    """``--group COL=LABEL ...`` as {column: label}."""
    group = {}
    for item in items or []:
        col, sep, lab = item.partition("=")
        if not sep or not col.strip() or not lab.strip():
            raise UserError(f"--group: expected COL=LABEL, got {item!r}")
        group[col.strip()] = lab.strip()
    return group


def load_posterior_and_scene(args, group: dict[str, str] | None = None):
    """The inputs every posterior command starts from: ``args.posterior`` read (a file
    that is not a posterior is one line), the ``--group`` labels checked against it, and
    ``--scene`` (if given) loaded and compared with the calibrated scene
    (:func:`check_scene`). Returns ``(posterior, scene or None)``."""
    import lrfcal
    from lrfcal.errors import ForecastError
    from lrfcal.forecasting.request import check_group

    try:
        posterior = lrfcal.read_posterior(args.posterior)
    except ValueError as e:  # not a posterior file (FileNotFoundError passes through)
        raise UserError(str(e)) from None
    if group:
        try:
            check_group(posterior, group, where="--group")
        except ForecastError as e:
            raise UserError(str(e)) from None
    scene = lrfcal.load_scene(args.scene) if args.scene else None
    if scene is not None:
        check_scene(posterior, scene, args.posterior, strict=args.strict)
    return posterior, scene


def stamp_provenance(ds, posterior, scene, args) -> None:
    """Record in ``ds.attrs`` which posterior and scene were used and the posterior's
    diagnostics gate (a warning line, or a UserError under ``--strict``)."""
    ds.attrs.update(forecast_provenance(posterior, scene, args.posterior))
    ds.attrs.update(check_gate(posterior, args.posterior, strict=args.strict))


def ranges_km(text: str):
    """``--ranges-km A:B:STEP`` as ranges [m] (at most 10000); UserError names the flag."""
    import numpy as np

    from lrfcal.scene.fields import RANGE_UNITS

    parts = text.split(":")
    if len(parts) != 3:
        raise UserError(f"--ranges-km: expected A:B:STEP in km, got {text!r}")
    try:
        a, b, step = (float(x) for x in parts)
    except ValueError:
        raise UserError(f"--ranges-km: not a number in {text!r} (want A:B:STEP in km)") from None
    if not all(math.isfinite(x) for x in (a, b, step)):
        raise UserError(f"--ranges-km: must be finite, got {text!r}")
    if not a > 0:
        raise UserError(f"--ranges-km: start must be positive, got {parts[0]}")
    if not a < b:
        raise UserError(f"--ranges-km: start {parts[0]} must be below end {parts[1]}")
    if not step > 0:
        raise UserError(f"--ranges-km: step must be positive, got {parts[2]}")
    n = int(math.floor((b - a) / step + 1e-9)) + 1  # rounding tolerance, not a unit factor
    if n > 10000:
        raise UserError(f"--ranges-km: {n} ranges is too many (at most 10000); use a larger step")
    return (a + step * np.arange(n)) * RANGE_UNITS["km"]
