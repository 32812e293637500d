"""The command line when the system, not the user, fails, and at its edges: a full disk, a
file-size limit, a closed or full standard output, Ctrl-C during start-up, a platform
JAX cannot start, out-of-range numbers.

README, "Command line" (the table of exit statuses): a system failure writing an output is one
line naming the file and the reason, exit 1, the old file left as before and no temporary
file; a usage mistake is one line and exit 2; Ctrl-C is exit 130 and SIGTERM 143, one
line, from the first instant. Every error a user can meet derives from
:class:`lrfcal.errors.LrfcalError`, so none escapes as a traceback.
"""

from __future__ import annotations

import errno
import importlib
import inspect
import os
import pathlib
import pkgutil
import shutil
import signal
import subprocess
import sys
import time
import warnings

import pytest
from conftest import DATA, MODELS, ROOT

from lrfcal.cli import main
from lrfcal.errors import FlatTopOverlapWarning

SCENE = MODELS / "kruapech2010.toml"
PRIORS = MODELS / "kruapech2010_priors.toml"
REF_A = DATA / "ref_a_kruapech_visibility.csv"
#: numpyro samples in this module (a MAP calibration): standard promotion (conftest.py)
DTYPE_PROMOTION = "standard"


def _one_error_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    return lines[0]


def _usage_error(capsys, argv, *names) -> str:
    """argv is refused before any work: exit 2, one line naming each of names."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's own exit (a bad flag value)
        rc = e.code
    out, err = capsys.readouterr()
    assert rc == 2, (out, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def _env(**extra) -> dict:
    """The test run's environment without its XLA flags; a child given its own
    LRFCAL_COMPILE_CACHE also leaves the run-wide JAX cache (tests/conftest.py)."""
    drop = {"XLA_FLAGS"}
    if "LRFCAL_COMPILE_CACHE" in extra:
        drop |= {"JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"}
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(extra)
    return env


def _popen(argv, **kw) -> subprocess.Popen:
    """A child with SIGINT at its default disposition even when this test run inherited
    it ignored (a background CI job): a handled signal is reset to the default at exec
    (tests/test_cli.py, test_sigint_to_the_console_script_during_calibration)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return subprocess.Popen(argv, **kw)
    finally:
        signal.signal(signal.SIGINT, old)


def _console_script() -> str:
    exe = shutil.which("lrfcal", path=str(pathlib.Path(sys.executable).parent))
    assert exe, "the lrfcal console script is installed beside the interpreter"
    return exe


# ------------------------------------------------------------------ one error base
def _lrfcal_modules():
    import lrfcal

    for info in pkgutil.walk_packages(lrfcal.__path__, "lrfcal."):
        if info.name.endswith("__main__"):
            continue  # running it is the command line itself
        yield importlib.import_module(info.name)


def test_every_error_class_derives_from_lrfcal_error():
    from lrfcal.errors import LrfcalError, LrfcalWarning

    errors, warns = [], []
    for mod in _lrfcal_modules():
        for _name, obj in inspect.getmembers(mod, inspect.isclass):
            if obj.__module__ != mod.__name__ or not issubclass(obj, Exception):
                continue  # BaseException-only classes are signals, not errors
            (warns if issubclass(obj, Warning) else errors).append(obj)
    assert len(errors) >= 10 and len(warns) >= 3  # the package's own, found by the walk
    stray = [f"{c.__module__}.{c.__qualname__}" for c in errors if not issubclass(c, LrfcalError)]
    assert stray == [], stray
    assert [c.__qualname__ for c in warns if not issubclass(c, LrfcalWarning)] == []


def test_lrfcal_error_keeps_the_standard_bases():
    from lrfcal.errors import ForecastError, LrfcalError, SceneError

    assert issubclass(SceneError, ValueError) and issubclass(SceneError, LrfcalError)
    assert issubclass(ForecastError, ValueError)
    with pytest.raises(ValueError):
        raise SceneError("x")


def test_a_new_error_type_is_one_line_not_a_traceback(capsys, monkeypatch):
    from lrfcal.cli import range as range_cmd
    from lrfcal.errors import LrfcalError

    class SomeNewError(LrfcalError, RuntimeError):
        pass

    def boom(args):
        raise SomeNewError("line one\nline two")

    monkeypatch.setattr(range_cmd, "run", boom)
    rc = main(["range", str(SCENE)])
    err = capsys.readouterr().err
    assert rc == 2
    assert _one_error_line(err) == "error: line one (...)"


def test_cli_module_imports_nothing_heavy():
    """``lrfcal.cli`` (the console script's import) loads neither JAX nor numpy, so that
    main() installs the signal handlers before anything slow starts."""
    code = "import sys, lrfcal.cli; print(sorted({'jax', 'numpy'} & set(sys.modules)))"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


# ------------------------------------------------------------------ out-of-range numbers
@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["calibrate", SCENE, REF_A, "--seed", str(2**70), "--out", "{t}/p.nc"], ["--seed"]),
        (["calibrate", SCENE, REF_A, "--seed", "-5", "--out", "{t}/p.nc"], ["--seed"]),
        (["simulate", SCENE, "--n", "3", "--seed", str(2**32), "--out", "{t}/d.csv"], ["--seed"]),
        (["sbc", SCENE, "--n-sims", "1", "--seed", "-1", "--out", "{t}/s"], ["--seed"]),
        (
            ["calibrate", SCENE, REF_A, "--pointwise-draws", "-1", "--out", "{t}/p.nc"],
            ["--pointwise-draws"],
        ),
        (["report", "{t}/p.nc", "--timeout", "-5", "--out", "{t}/r.html"], ["--timeout"]),
        (["simulate", SCENE, "--n", "3", "--sigma-obs", "nan", "--out", "{t}/d.csv"], ["--sigma"]),
        (["simulate", SCENE, "--n", "3", "--sigma-obs", "-0.1", "--out", "{t}/d.csv"], ["--sigma"]),
        (
            ["simulate", SCENE, "--n", "0", "--trials", "3000", "--shots", "0", "--out", "{t}/d"],
            ["--shots"],
        ),
    ],
)
def test_out_of_range_numbers_are_refused_naming_the_flag(capsys, tmp_path, argv, names):
    (tmp_path / "p.nc").write_bytes(b"x")
    line = _usage_error(capsys, [str(a).format(t=tmp_path) for a in argv], *names)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.nc"], line


def test_seed_range_is_what_every_generator_accepts():
    """0 <= seed < 2**32: numpy's RandomState (emcee's generator) takes no more; JAX's
    PRNGKey and numpy's default_rng take every seed in that range (seed + 2 included)."""
    import jax
    import numpy as np

    from lrfcal.cli.common import SEED_MAX

    assert SEED_MAX == 2**32 - 1
    for s in (0, SEED_MAX):
        np.random.RandomState(s), np.random.default_rng(s), jax.random.PRNGKey(s + 2)
    with pytest.raises(ValueError):
        np.random.RandomState(SEED_MAX + 1)
    with pytest.raises(ValueError):
        np.random.default_rng(-1)


# ------------------------------------------------------------------ output paths
def test_simulate_truth_file_that_is_a_folder_is_refused_before_any_work(capsys, tmp_path):
    (tmp_path / "d.csv.truth.json").mkdir()
    out = tmp_path / "d.csv"
    _usage_error(
        capsys, ["simulate", SCENE, "--n", "3", "--out", out], "d.csv.truth.json", "folder"
    )
    assert not out.exists()


def test_sbc_output_inside_its_folder_that_is_a_folder_is_refused(capsys, tmp_path):
    (tmp_path / "sbc" / "sbc_ranks.csv").mkdir(parents=True)
    argv = ["sbc", SCENE, "--n-sims", "1", "--draws", "10", "--out", tmp_path / "sbc"]
    _usage_error(capsys, argv, "sbc_ranks.csv", "folder")
    assert [p.name for p in (tmp_path / "sbc").iterdir()] == ["sbc_ranks.csv"]


# ------------------------------------------------------------------ a write that fails
@pytest.mark.parametrize(
    ("code", "words"),
    [
        (errno.ENOSPC, "no space left on device"),
        (errno.EFBIG, "file too large"),
        (errno.EACCES, "permission denied"),
        (errno.EROFS, "read-only file system"),
        (errno.EIO, "input/output error"),
    ],
)
def test_a_write_that_fails_for_a_system_reason(capsys, tmp_path, monkeypatch, code, words):
    """simulate --out, its write failing half-way: one line naming the file and the
    reason (os.strerror), exit 1, the old file as before, no temporary file."""
    import lrfcal._io

    out = tmp_path / "sim.csv"
    out.write_text("old output\n")
    real_write_text = pathlib.Path.write_text

    def fail(self, text, *a, **kw):
        real_write_text(self, text[:10], *a, **kw)  # half a file, then the system says no
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(lrfcal._io.Path, "write_text", fail)
    rc = main(["simulate", str(SCENE), "--n", "3", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1, err
    line = _one_error_line(err)
    assert line == f"error: {words} writing {out}; {out} left as before", line
    assert out.read_text() == "old output\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim.csv"]


@pytest.fixture
def full_fs():
    """A 64 KiB tmpfs (needs root and mount; else skip)."""
    import tempfile

    if shutil.which("mount") is None:
        pytest.skip("no mount command here")
    where = pathlib.Path(tempfile.mkdtemp(prefix="lrfcal-full-"))
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(where)], capture_output=True
    )
    if proc.returncode != 0:
        where.rmdir()
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], check=False)
        where.rmdir()


def _calibrate_argv(out) -> list[str]:
    return ["calibrate", str(SCENE), str(REF_A), "--sampler", "map", "--no-progress"] + [
        "--out",
        str(out),
    ]


def test_posterior_writer_on_a_full_file_system(full_fs):
    """write_posterior (and every netCDF writer) on a full disk: OutputWriteError, the old
    file as before, no temporary file; no HDF5 file is ever opened on the disk."""
    import numpy as np
    import xarray as xr

    from lrfcal.errors import OutputWriteError
    from lrfcal.inference.posterior import write_posterior

    # 2 x 10^4 float64 = 160 kB of draws: more than the 64 KiB file system holds
    dt = xr.DataTree.from_dict({"posterior": xr.Dataset({"C": ("draw", np.ones(20_000))})})
    out = full_fs / "p.nc"
    out.write_bytes(b"old posterior")
    with pytest.raises(OutputWriteError) as info:
        write_posterior(dt, out)
    assert info.value.errno == errno.ENOSPC and info.value.exit_status == 1
    assert str(info.value) == f"no space left on device writing {out}; {out} left as before"
    assert out.read_bytes() == b"old posterior"
    assert [p.name for p in full_fs.iterdir()] == ["p.nc"]
    new = full_fs / "new.nc"
    with pytest.raises(OutputWriteError, match=f"writing {new}; {new} not written"):
        write_posterior(dt, new)
    assert [p.name for p in full_fs.iterdir()] == ["p.nc"]


@pytest.mark.slow
def test_posterior_on_a_full_file_system(capsys, full_fs):
    out = full_fs / "p.nc"
    out.write_bytes(b"old posterior")
    rc = main(_calibrate_argv(out))
    err = capsys.readouterr().err
    assert rc == 1, err
    line = _one_error_line(err)
    assert line == f"error: no space left on device writing {out}; {out} left as before"
    assert out.read_bytes() == b"old posterior"
    assert [p.name for p in full_fs.iterdir()] == ["p.nc"]


FSIZE_WRAPPER = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit returns EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY))
from lrfcal.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.slow
@pytest.mark.parametrize("limit", ["tmpfs", "rlimit"])
def test_posterior_past_a_system_limit_in_a_real_process(tmp_path, limit, request):
    """The real process: no HDF5 error stack, no segmentation fault at exit."""
    if limit == "tmpfs":
        folder = request.getfixturevalue("full_fs")
        argv = [_console_script(), *_calibrate_argv(folder / "p.nc")]
        words = "no space left on device"
    else:
        folder = tmp_path
        argv = [sys.executable, "-c", FSIZE_WRAPPER, "20000", *_calibrate_argv(folder / "p.nc")]
        words = "file too large"
    out = folder / "p.nc"
    out.write_bytes(b"old posterior")
    cache = tmp_path / "xla"
    proc = subprocess.run(
        argv, capture_output=True, text=True, timeout=900, env=_env(LRFCAL_COMPILE_CACHE=str(cache))
    )
    assert proc.returncode == 1, proc.stderr[-3000:]
    line = _one_error_line(proc.stderr)
    assert line == f"error: {words} writing {out}; {out} left as before"
    assert "HDF5" not in proc.stderr and "h5py" not in proc.stderr, proc.stderr[-3000:]
    assert out.read_bytes() == b"old posterior"
    assert sorted(p.name for p in folder.iterdir() if p.name.startswith(".p.")) == []


# ------------------------------------------------------------------ standard output
class _BadStdout:
    def __init__(self, exc):
        self.exc = exc

    def write(self, text):
        raise self.exc

    def flush(self):
        raise self.exc


@pytest.mark.parametrize(
    ("exc", "rc", "words"),
    [
        (OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), 1, "no space left on device"),
        (BrokenPipeError(errno.EPIPE, os.strerror(errno.EPIPE)), 1, None),
    ],
)
def test_standard_output_that_cannot_be_written(capsys, monkeypatch, exc, rc, words):
    capsys.readouterr()
    monkeypatch.setattr(sys, "stdout", _BadStdout(exc))
    got = main(["range", str(SCENE)])
    err = capsys.readouterr().err
    assert got == rc, err
    if words is None:  # a closed pipe (| head): quiet
        assert err.strip() == "", err
    else:
        assert _one_error_line(err) == f"error: lrfcal range: {words} writing standard output"


@pytest.mark.slow
def test_standard_output_full_or_closed_in_a_real_process():
    exe = _console_script()
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [exe, "range", str(SCENE)], stdout=full, stderr=subprocess.PIPE, text=True, env=_env()
        )
    assert proc.returncode == 1, proc.stderr
    line = _one_error_line(proc.stderr)
    assert line == "error: lrfcal range: no space left on device writing standard output"
    # | head -1: the reader has gone when the report is written (closed before it starts)
    p = _popen([exe, "range", SCENE], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env())
    p.stdout.close()
    with p.stderr:
        err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 1, err
    assert err.strip() == "", err


# ------------------------------------------------------------------ signals at start-up
def _reach_main_seconds() -> float:
    """How long this machine takes to start Python and import the console script's module
    (main() installs the handlers next): before that, no program can handle a signal."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import lrfcal.cli"], check=True, env=_env())
    return time.perf_counter() - t


def _signal_after(argv: list[str], signum: int, wait: float) -> tuple[int, str]:
    """Start the real console script, send ``signum`` after ``wait`` seconds: its exit
    status and standard error."""
    p = _popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env())
    time.sleep(wait)
    p.send_signal(signum)
    try:
        _, err = p.communicate(timeout=120)
    finally:
        p.kill()
    return p.returncode, err.decode()


@pytest.mark.parametrize("delay", ["early", 3.0])
def test_ctrl_c_during_start_up(tmp_path, delay):
    """SIGINT just after main() has started (JAX not loaded yet) or while JAX loads (3 s):
    exit 130, one line."""
    out = tmp_path / "p.nc"
    argv = [_console_script(), *_calibrate_argv(out)]
    wait = _reach_main_seconds() + 0.1 if delay == "early" else delay
    returncode, err = _signal_after(argv, signal.SIGINT, wait)
    if returncode == 0:
        pytest.skip("the run finished before the signal")
    assert returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if delay != "early" and lines and lines[0].startswith("calibrating "):
        lines = lines[1:]  # JAX loaded within the delay: the run had begun (its first line)
    assert lines == [f"error: lrfcal calibrate: interrupted (Ctrl-C); {out} left as before"] or (
        lines == ["error: lrfcal: interrupted (Ctrl-C)"]
    )
    assert not out.exists()


def test_sigterm_during_start_up(tmp_path):
    argv = [_console_script(), "range", str(SCENE)]
    returncode, err = _signal_after(argv, signal.SIGTERM, _reach_main_seconds() + 0.1)
    assert returncode == 143, err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1, err
    assert _one_error_line(err).endswith("terminated (SIGTERM)")


# ------------------------------------------------------------------ a platform JAX lacks
@pytest.mark.slow
def test_a_jax_platform_that_is_not_available(tmp_path):
    import jax

    if any(d.platform == "gpu" for d in jax.devices()):
        pytest.skip("this machine has a GPU")
    proc = subprocess.run(
        [_console_script(), "range", str(SCENE)],
        capture_output=True,
        text=True,
        env=_env(JAX_PLATFORMS="cuda"),
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 2, proc.stderr
    line = _one_error_line(proc.stderr)
    assert "JAX_PLATFORMS=cuda" in line and "JAX_PLATFORMS=cpu" in line, line
    assert "not available" in line, line


def test_warning_classes_are_still_warnings():
    from lrfcal.errors import Float32Warning, LrfcalWarning

    assert issubclass(Float32Warning, UserWarning) and issubclass(Float32Warning, LrfcalWarning)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.warn("x", Float32Warning, stacklevel=1)
    assert caught and caught[0].category is Float32Warning


# ------------------------------------------------------------------ library warnings
def _flat_top_rectangle(tmp_path) -> pathlib.Path:
    """The reference scene with a flat-top beam on a 2.3 m square and no
    flat_top_overlap: loading it warns (tests/scene/test_scene.py, FLAT_TOP_RECT)."""
    text = SCENE.read_text(encoding="utf-8")
    text = text.replace('beam = "gaussian"', 'beam = "flat_top"')
    text = text.replace('shape = "circle"', 'shape = "rectangle"')
    text = text.replace("radius_m = 1.15", "width_m = 2.3\nheight_m = 2.3\n#")
    path = tmp_path / "flat_top.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_library_warning_is_one_line(capsys, tmp_path, monkeypatch):
    import lrfcal
    import lrfcal.report.range

    monkeypatch.setattr(lrfcal.report.range, "range_report", lambda *a, **k: "report")
    scene = _flat_top_rectangle(tmp_path)  # the warning comes from loading it
    before = warnings.showwarning
    with warnings.catch_warnings():
        warnings.simplefilter("default")  # what the console script gets
        rc = main(["range", str(scene)])
        assert warnings.showwarning is before  # restored after the command
    err = capsys.readouterr().err
    assert rc == 0, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("warning: "), err
    assert str(scene) in lines[0] and "flat_top_overlap" in lines[0]
    assert FlatTopOverlapWarning.__name__ not in lines[0]  # no file:line: Class:


def test_another_library_warning_keeps_its_class(capsys, monkeypatch):
    from lrfcal.cli import range as range_cmd

    def noisy(args):
        warnings.warn("first line\nsecond line", RuntimeWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(range_cmd, "run", noisy)
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        assert main(["range", str(SCENE)]) == 0
    err = capsys.readouterr().err
    assert err.splitlines() == ["warning: RuntimeWarning: first line (...)"], err


def test_every_netcdf_writer_is_atomic():
    """Every netCDF output is built in memory and renamed into place (lrfcal._io,
    atomic_netcdf): HDF5 writing a file itself can crash on a full disk."""
    src = ROOT / "src" / "lrfcal"
    found = [
        f"{p.relative_to(src)}:{n}"
        for p in sorted(src.rglob("*.py"))
        if p.name != "_io.py"
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if ".to_netcdf(" in line
    ]
    assert found == [], found


# ------------------------------------------------------------------ light parser
def test_building_the_parser_imports_nothing_heavy():
    """``lrfcal --help`` and every ``lrfcal CMD --help`` build the whole parser: no JAX,
    numpy, scipy, xarray or pandas, so the help is instant and Ctrl-C during start-up
    finds main()'s handlers."""
    code = (
        "import sys, lrfcal.cli\n"
        "ap = lrfcal.cli.build_parser()\n"
        "sub = next(a for a in ap._actions if a.dest == 'cmd')\n"
        "for p in sub.choices.values(): p.format_help()\n"
        "print(sorted({'jax', 'numpy', 'scipy', 'xarray', 'pandas'} & set(sys.modules)))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_help_defaults_are_the_ones_the_code_uses(capsys):
    """The defaults --help shows are the library's (one definition, lrfcal.counts)."""
    from lrfcal import counts
    from lrfcal.physics import rmax

    design = importlib.import_module("lrfcal.decisions.design")
    plan = importlib.import_module("lrfcal.decisions.plan")

    assert rmax.DEFAULT_NEWTON_STEPS is counts.DEFAULT_NEWTON_STEPS
    assert rmax.MAX_NEWTON_STEPS is counts.MAX_NEWTON_STEPS
    assert plan.DEFAULTS is counts.PLAN_DEFAULTS and plan.METHODS is counts.PLAN_METHODS
    assert design.DEFAULT_GRID == counts.DESIGN_DEFAULT_GRID
    sig = inspect.signature(design.design).parameters
    assert sig["n_curve"].default == counts.DESIGN_DEFAULT_CURVE
    with pytest.raises(SystemExit):
        main(["range", "--help"])
    assert f"the solver's, {counts.DEFAULT_NEWTON_STEPS})" in capsys.readouterr().out


# ------------------------------------------------------------------ every command's JAX
#: argv that passes the parser and the path checks of each command (the posteriors are
#: placeholders: the JAX set-up comes before any input is read)
_REACHES_JAX = {
    "range": [SCENE],
    "calibrate": [SCENE, REF_A, "--out", "{t}/p2.nc"],
    "simulate": [SCENE, "--n", "3", "--out", "{t}/d.csv"],
    "forecast": ["{t}/p.nc"],
    "report": ["{t}/p.nc", "--out", "{t}/r.html"],
    "sbc": [SCENE, "--n-sims", "1", "--out", "{t}/s"],
    "bench": ["--out", "{t}/b"],
    "demo": ["--out", "{t}/demo"],
    "compare": ["{t}/p.nc", "{t}/p.nc"],
    "design": ["{t}/p.nc", "--require", "R_max>=3km", "--vary", "receiver.efficiency=0.1:0.9"],
    "plan": ["{t}/p.nc", "--candidates", str(DATA / "plan_candidates_example.csv")],
    "schema": [],
    "map": ["{t}/p.nc", "--sites", "{t}/p.nc", "--out", "{t}/m.zarr"],
}


def test_every_command_sets_up_jax_first(capsys, tmp_path, monkeypatch):
    """Each command goes through setup_jax (float64, the platform check: one line for
    ``JAX_PLATFORMS=cuda`` without a GPU) before it reads its inputs."""
    from lrfcal.cli import command_modules
    from lrfcal.errors import UserError

    names = [m.__name__.rsplit(".", 1)[1] for m in command_modules()]
    assert sorted(names) == sorted(_REACHES_JAX)  # a new command joins the table

    def refuse(devices: int = 1) -> None:
        raise UserError("the JAX set-up ran")

    for mod in command_modules():
        monkeypatch.setattr(mod, "setup_jax", refuse)
    (tmp_path / "p.nc").write_bytes(b"x")
    for name, argv in _REACHES_JAX.items():
        rc = main([name, *(str(a).format(t=tmp_path) for a in argv)])
        err = capsys.readouterr().err
        assert rc == 2 and err.strip() == "error: the JAX set-up ran", (name, err)
