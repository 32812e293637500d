"""The ``lrfcal`` command line, run in-process: ``main(argv)`` returns the exit status.

Exit 0 on success; a user's mistake gives exit 2 and one line ``error: ...`` on stderr
naming the file (DESIGN.md, Contract: CLI), and no traceback.
"""

import json
import pathlib
import re

import numpy as np
import pytest
from conftest import DATA, MODELS

from lrfcal.cli import main
from lrfcal.inference.observations import load_observations
from lrfcal.inference.posterior import read_posterior

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

SCENE = MODELS / "kruapech2010.toml"
PRIORS = MODELS / "kruapech2010_priors.toml"
REF_A = DATA / "ref_a_kruapech_visibility.csv"
# The sizes of the reference runs in test_calibrate.py: the same programs, compiled once
# per session (small settings either way).
SIZES = {
    "nuts": ["--chains", "2", "--warmup", "200", "--draws", "200"],
    "emcee": ["--warmup", "300", "--draws", "600"],
    "map": [],
}


def _user_error(capsys, argv, *names) -> str:
    """Run argv, expect exit 2 and one 'error:' line naming each of names."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert rc == 2, (out, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def _r_max(text: str) -> float:
    m = re.search(r"R_max\s+([0-9.]+) m", text)
    assert m, text
    return float(m.group(1))


# ------------------------------------------------------------------------------ range
def test_range(capsys):
    assert main(["range", str(SCENE)]) == 0
    base = capsys.readouterr().out
    assert "kruapech2010" in base and "converged" in base
    r0 = _r_max(base)
    assert 3000 < r0 < 6000

    assert main(["range", str(SCENE), "--pd", "0.9"]) == 0
    out = capsys.readouterr().out
    assert _r_max(out) == r0
    m = re.search(r"R at P_d = 0\.9\s+([0-9.]+) m", out)
    assert m, out
    assert 0 < float(m.group(1)) < r0  # P_d = 0.9 needs more signal than the threshold

    # the scene's own extinction (0.1 /km) reproduces R_max; more extinction, less range
    assert main(["range", str(SCENE), "--extinction-per-km", "0.1"]) == 0
    assert _r_max(capsys.readouterr().out) == r0
    assert main(["range", str(SCENE), "--extinction-per-km", "0.5"]) == 0
    r_hazy = _r_max(capsys.readouterr().out)
    assert r_hazy < r0

    ranges = []
    for vis in ("5", "20"):
        assert main(["range", str(SCENE), "--visibility-km", vis]) == 0
        out = capsys.readouterr().out
        assert "visibility" in out
        ranges.append(_r_max(out))
    assert 0 < ranges[0] < ranges[1]


def test_range_bad_inputs(capsys, tmp_path):
    _user_error(capsys, ["range", tmp_path / "nope.toml"], tmp_path / "nope.toml")
    _user_error(capsys, ["range", SCENE, "--visibility-km", "0"], "--visibility-km")
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENE.read_text().replace("[receiver]", "[receiver]\ncolour = 'red'"))
    _user_error(capsys, ["range", bad], bad, "colour")
    with pytest.raises(SystemExit) as info:  # argparse: both atmosphere flags
        main(["range", str(SCENE), "--visibility-km", "5", "--extinction-per-km", "0.1"])
    assert info.value.code == 2


# ------------------------------------------------------------------------------ simulate
def test_simulate_writes_csv_and_truth(capsys, tmp_path):
    out = tmp_path / "sim.csv"
    argv = ["simulate", str(SCENE), "--n", "4", "--seed", "7", "--out", str(out)]
    argv += ["--conditions", "clear:0.05,haze:0.25", "--set", "C=0.3", "--set", "cos_phi=0.5"]
    assert main(argv) == 0
    assert "wrote 8 rows" in capsys.readouterr().out
    truth = json.loads((tmp_path / "sim.csv.truth.json").read_text())
    assert truth["C"] == 0.3 and truth["cos_phi"] == 0.5 and truth["seed"] == 7
    assert truth["alpha_per_km"] == {"clear": 0.05, "haze": 0.25}
    assert truth["log_identified"] == pytest.approx(np.log(0.3 * truth["rho"] * 0.5))
    obs = load_observations(out)
    assert obs.counts() == {"point": 8, "censored": 0, "trial": 0}
    assert obs.groups["condition"][1] == ("clear", "haze")
    assert np.all(obs.max_range_m > 0)
    # the same seed gives the same file
    first = out.read_bytes()
    assert main(argv) == 0
    assert out.read_bytes() == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim.csv", "sim.csv.truth.json"]


def test_simulate_censored_and_trials(capsys, tmp_path):
    out = tmp_path / "mixed.csv"
    argv = ["simulate", str(SCENE), "--n", "0", "--censored", "3", "--trials", "1500,3000"]
    assert main([*argv, "--shots", "20", "--out", str(out)]) == 0
    capsys.readouterr()
    obs = load_observations(out)
    assert obs.counts() == {"point": 0, "censored": 3, "trial": 2}
    assert np.all(obs.shots[obs.kind == 2] == 20)


@pytest.mark.parametrize(
    "bad, names",
    [
        (["--set", "bogus=1"], ["bogus"]),
        (["--set", "C"], ["--set"]),
        (["--set", "C=abc"], ["C", "abc"]),
        (["--set", "C=-1"], [SCENE, "C"]),
        (["--set", "rho=1.5"], [SCENE, "rho"]),
        (["--conditions", "clear"], ["--conditions"]),
        (["--conditions", "clear:0.1,clear:0.2"], ["--conditions", "clear"]),
        (["--conditions", "fog:-1"], ["--conditions", "fog"]),
    ],
)
def test_simulate_bad_set_or_conditions(capsys, tmp_path, bad, names):
    out = tmp_path / "sim.csv"
    _user_error(capsys, ["simulate", SCENE, "--n", "3", *bad, "--out", out], *names)
    assert list(tmp_path.iterdir()) == []  # nothing written


# ------------------------------------------------------------------------------ calibrate
@pytest.mark.parametrize("sampler", ["nuts", "emcee", "map"])
def test_calibrate(capsys, tmp_path, sampler):
    out = tmp_path / f"{sampler}.nc"
    argv = ["calibrate", str(SCENE), str(REF_A), "--priors", str(PRIORS), "--sampler", sampler]
    argv += [*SIZES[sampler], "--seed", "0", "--no-progress", "--strict", "--out", str(out)]
    rc = main(argv)
    stdout, stderr = capsys.readouterr()
    assert rc in (0, 1), stderr
    assert "Traceback" not in stderr
    assert "Posterior summary" in stdout and "log_identified" in stdout
    assert f"wrote {out}" in stdout
    gate = [ln for ln in stdout.splitlines() if ln.startswith("Gate:")]
    assert len(gate) == 1, stdout
    failed = gate[0].startswith("Gate: FAILED")
    assert rc == (1 if failed else 0), (rc, gate[0])
    assert ("gate failed (--strict)" in stderr) == failed
    if sampler == "map":
        assert gate[0].startswith("Gate: MAP/Laplace") and rc == 0

    dt = read_posterior(out)
    settings = json.loads(dt.attrs["sampler_settings"])
    assert settings["sampler"] == sampler
    assert json.loads(dt.attrs["gate"])["passed"] == (not failed)
    post = dt["posterior"]
    assert list(post["alpha_per_km"].coords["condition"].values) == ["clear", "haze", "mist"]
    x = post["log_identified"].values
    assert np.all(np.isfinite(x)) and -4.5 < np.median(x) < -2.5
    if sampler == "nuts":
        assert (post.sizes["chain"], post.sizes["draw"]) == (2, 200)
    assert [p.name for p in tmp_path.iterdir()] == [out.name]


def test_calibrate_bad_inputs(capsys, tmp_path):
    out = tmp_path / "post.nc"
    tail = ["--chains", "2", "--draws", "50", "--warmup", "50", "--no-progress", "--out", out]
    missing = tmp_path / "missing.toml"
    _user_error(capsys, ["calibrate", missing, REF_A, *tail], missing)
    _user_error(capsys, ["calibrate", SCENE, tmp_path / "none.csv", *tail], "none.csv")

    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("max_range_m,condition\n3000,clear\n-12,haze\n")
    line = _user_error(capsys, ["calibrate", SCENE, bad_csv, *tail], bad_csv)
    assert "row 3" in line and "'max_range_m'" in line

    bad_priors = tmp_path / "priors.toml"
    bad_priors.write_text('[priors]\nC = { dist = "gamma", a = 1.0 }\n')
    _user_error(capsys, ["calibrate", SCENE, REF_A, "--priors", bad_priors, *tail], bad_priors, "C")
    with pytest.raises(SystemExit) as info:  # argparse, before any work
        main([str(a) for a in ["calibrate", SCENE, REF_A, *tail, "--chains", "0"]])
    err = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == 2 and len(err) == 1 and "--chains" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv", "priors.toml"]


# ------------------------------------------------------------------------------ output paths
# README, "Command line": an output never resolves to an input; the suffix matches the
# format written; a file output's folder must exist and be writable. All before any work.
def _inputs(tmp_path):
    """Copies of a scene, data and priors, and a stand-in posterior (the checks run before
    anything is read, so its content does not matter), with their bytes."""
    scene, data, priors = tmp_path / "s.toml", tmp_path / "d.csv", tmp_path / "p.toml"
    scene.write_bytes(SCENE.read_bytes())
    data.write_bytes(REF_A.read_bytes())
    priors.write_bytes(PRIORS.read_bytes())
    post = tmp_path / "post.nc"
    post.write_bytes(b"old posterior")
    return scene, data, priors, post


def _link(kind, target, link):
    if kind == "symlink":
        link.symlink_to(target)
    elif kind == "hardlink":
        import os

        os.link(target, link)
    return link


OUT_IS_INPUT = {
    # none of these three may overwrite its input
    "calibrate --out DATA": lambda s, d, p, n, t: (["calibrate", s, d, "--out", d], d),
    "forecast --out POSTERIOR": lambda s, d, p, n, t: (["forecast", n, "--out", n], n),
    "simulate --out SCENE": lambda s, d, p, n, t: (["simulate", s, "--n", "3", "--out", s], s),
    "calibrate --out PRIORS": lambda s, d, p, n, t: (
        ["calibrate", s, d, "--priors", p, "--out", p],
        p,
    ),
    "calibrate --out symlink to DATA": lambda s, d, p, n, t: (
        ["calibrate", s, d, "--out", _link("symlink", d, t / "l.nc")],
        d,
    ),
    "calibrate --out hard link to SCENE": lambda s, d, p, n, t: (
        ["calibrate", s, d, "--out", _link("hardlink", s, t / "h.nc")],
        s,
    ),
    "forecast --plot SCENE": lambda s, d, p, n, t: (
        ["forecast", n, "--scene", s, "--plot", t / ".." / t.name / s.name],
        s,
    ),
    "forecast --out via ../ to POSTERIOR": lambda s, d, p, n, t: (
        ["forecast", n, "--out", t / ".." / t.name / n.name],
        n,
    ),
    "report --out DATA": lambda s, d, p, n, t: (
        ["report", n, "--data", _link("symlink", d, t / "d.html"), "--out", t / "d.html"],
        d,
    ),
    "simulate truth file is the SCENE": lambda s, d, p, n, t: (
        ["simulate", _link("symlink", s, t / "x.csv.truth.json"), "--n", "3", "--out", t / "x.csv"],
        s,
    ),
    # compare's inputs are a list (nargs="+"): every one is checked, not only the first
    "compare --out symlink to the second POSTERIOR": lambda s, d, p, n, t: (
        ["compare", d, n, "--out", _link("symlink", n, t / "c.csv")],
        n,
    ),
    "compare --plot via ../ to POSTERIOR": lambda s, d, p, n, t: (
        ["compare", n, d, "--plot", t / ".." / t.name / n.name],
        n,
    ),
}


@pytest.mark.parametrize("case", list(OUT_IS_INPUT))
def test_out_resolving_to_an_input_is_refused_before_any_work(capsys, tmp_path, case):
    scene, data, priors, post = _inputs(tmp_path)
    argv, victim = OUT_IS_INPUT[case](scene, data, priors, post, tmp_path)
    before = {p: p.read_bytes() for p in (scene, data, priors, post)}
    _user_error(capsys, argv, "refusing to overwrite an input")
    assert victim.read_bytes() == before[victim]
    assert {p: p.read_bytes() for p in before} == before
    assert not list(tmp_path.glob(".*"))  # no temporary file either


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["calibrate", SCENE, REF_A, "--out", "{t}/x.csv"], ["--out", "x.csv", ".nc"]),
        (["calibrate", SCENE, REF_A, "--out", "{t}/x"], ["--out", ".nc"]),
        (["simulate", SCENE, "--n", "3", "--out", "{t}/x.nc"], ["--out", ".csv"]),
        (["report", "{t}/p.nc", "--out", "{t}/r.pdf"], ["--out", ".html"]),
        (["forecast", "{t}/p.nc", "--out", "{t}/f.txt"], ["--out", ".csv or .nc"]),
    ],
)
def test_output_suffix_must_match_the_format(capsys, tmp_path, argv, names):
    (tmp_path / "p.nc").write_bytes(b"x")
    _user_error(capsys, [str(a).format(t=tmp_path) for a in argv], *names)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.nc"]


def test_missing_or_bad_output_folder_is_an_error_before_sampling(capsys, tmp_path, monkeypatch):
    """The path rules run first: no sampler, simulation or SBC is entered and no XLA
    program is compiled (JAX's own monitoring event, one per backend compilation, as
    tests/inference/test_model.py counts them) before the error."""
    import jax

    import lrfcal.inference.calibrate
    import lrfcal.inference.sbc
    import lrfcal.inference.simulate

    def never(*args, **kwargs):
        raise AssertionError("sampling started before the output path was checked")

    monkeypatch.setattr(lrfcal.inference.calibrate, "calibrate", never)
    monkeypatch.setattr(lrfcal.inference.simulate, "simulate", never)
    monkeypatch.setattr(lrfcal.inference.sbc, "run_sbc_cli", never)
    compiled = []
    active = [True]

    def listen(event, duration, **kw):
        if active[0] and event == "/jax/core/compile/backend_compile_duration":
            compiled.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        nodir = tmp_path / "no" / "such"
        line = _user_error(capsys, ["calibrate", SCENE, REF_A, "--out", nodir / "p.nc"], "--out")
        assert "does not exist" in line and str(nodir) in line
        assert not (tmp_path / "no").exists()  # not created (README: folders must exist)
        afile = tmp_path / "a.csv"
        afile.write_text("x")
        argv = ["simulate", SCENE, "--n", "2", "--out", afile / "s.csv"]
        line = _user_error(capsys, argv, "--out")
        assert "is not a folder" in line
        _user_error(capsys, ["calibrate", SCENE, REF_A, "--out", tmp_path], "is a folder")
        _user_error(capsys, ["sbc", SCENE, "--n-sims", "1", "--out", afile], "is a file")
    finally:
        active[0] = False  # the listener stays registered (JAX has no public removal)
    assert compiled == []  # nothing was compiled, let alone sampled


def test_a_folder_among_compare_posteriors_is_refused(capsys, tmp_path):
    # every path of a list-valued input (compare's nargs="+" posteriors) is checked
    post = tmp_path / "a.nc"
    post.write_bytes(b"not read: the path rules run first")
    folder = tmp_path / "b.nc"
    folder.mkdir()
    _user_error(capsys, ["compare", post, folder], f"{folder}: is a folder, not a posterior")


def test_unwritable_output_folder_is_an_error_before_sampling(capsys, tmp_path):
    import os

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        probe = ro / "probe"
        try:  # root ignores permission bits: then /sys (read-only) stands in
            probe.write_text("")
            probe.unlink()
            ro = pathlib.Path("/sys")
            if not ro.is_dir() or os.access(ro, os.W_OK) and _writable(ro):
                pytest.skip("no unwritable folder available as this user")
        except PermissionError:
            pass
        line = _user_error(capsys, ["calibrate", SCENE, REF_A, "--out", ro / "p.nc"], "--out")
        assert "cannot write in" in line and str(ro) in line
    finally:
        (tmp_path / "ro").chmod(0o755)


def _writable(folder) -> bool:
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def test_folder_outputs_are_created_with_their_parents():
    from lrfcal.cli import build_parser
    from lrfcal.cli.paths import check_paths

    args = build_parser().parse_args(["sbc", str(SCENE), "--n-sims", "1", "--out", "a/b/c"])
    check_paths(args)  # accepted: sbc creates a/b/c when it writes
    assert not pathlib.Path("a").exists()  # the check itself creates nothing


# ------------------------------------------------------------------------------ interruption
def test_atomic_write_removes_its_temp_file_on_keyboard_interrupt(tmp_path):
    from lrfcal._io import atomic_write

    out = tmp_path / "p.nc"
    out.write_text("old")

    def writer(tmp):
        tmp.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(out, writer)
    assert out.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["p.nc"]


@pytest.mark.parametrize(("sig", "code"), [("int", 130), ("term", 143)])
def test_ctrl_c_or_sigterm_while_writing_exits_cleanly(capsys, tmp_path, monkeypatch, sig, code):
    import os
    import signal

    import lrfcal._io

    out = tmp_path / "sim.csv"
    out.write_text("old output\n")
    real_chmod = os.chmod

    def stop(path, mode):  # inside atomic_write, after the temp file is written
        assert pathlib.Path(path).exists()
        if sig == "int":
            raise KeyboardInterrupt
        os.kill(os.getpid(), signal.SIGTERM)  # the CLI's handler raises in this thread
        real_chmod(path, mode)

    monkeypatch.setattr(lrfcal._io.os, "chmod", stop)
    rc = main(["simulate", str(SCENE), "--n", "3", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == code
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: lrfcal simulate: "), err
    assert out.read_text() == "old output\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim.csv"]  # no temp file left


@pytest.mark.slow  # a fresh process compiling NUTS before the signal (~50 s)
def test_sigint_to_the_console_script_during_calibration(tmp_path):
    """The real ``lrfcal`` process: SIGINT once sampling has started."""
    import fcntl
    import os
    import pty
    import shutil
    import signal
    import struct
    import subprocess
    import sys
    import termios
    import time

    exe = shutil.which("lrfcal", path=str(pathlib.Path(sys.executable).parent))
    assert exe, "the lrfcal console script is installed beside the interpreter"
    out = tmp_path / "p.nc"
    out.write_bytes(b"old posterior")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    argv = [exe, "calibrate", str(SCENE), str(REF_A), "--priors", str(PRIORS)]
    # 5e5 warmup steps: ~20 s of sampling at the ~25 000 steps/s measured here,
    # so the signal lands while the chains run, whatever the machine's load
    argv += ["--chains", "1", "--warmup", "500000", "--draws", "10", "--out", str(out)]
    # A user's terminal delivers Ctrl-C with SIGINT at its default disposition. A test run
    # started in the background of a non-interactive shell (`cmd &`, as a CI job may be)
    # inherits SIGINT *ignored*, and an ignored disposition survives exec, so Python in
    # the child would install no KeyboardInterrupt handler. A *handled* signal is reset
    # to the default at exec: handle SIGINT here while the child starts (no preexec_fn,
    # whose fork JAX warns about).
    # stdout and stderr on a pseudo-terminal (100 columns), as a user's: the progress bar
    # is drawn only on a terminal (lrfcal.cli.common.progress_on)
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=slave, stderr=slave)
    finally:
        signal.signal(signal.SIGINT, old_int)
        os.close(slave)
    os.set_blocking(master, False)

    def read() -> bytes:
        try:
            return os.read(master, 1 << 16)
        except OSError:  # nothing yet (EAGAIN), or the child has gone (EIO)
            return b""

    err = b""
    deadline = time.time() + 300
    # wait for the sampling progress bar (compilation done, the chains running)
    while b"chains x steps" not in err and time.time() < deadline and proc.poll() is None:
        err += read()
        time.sleep(0.2)
    assert b"chains x steps" in err, err
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=120)
    finally:
        proc.kill()
    time.sleep(0.2)
    while chunk := read():
        err += chunk
    os.close(master)
    err = err.decode()
    assert proc.returncode == 130, err
    # the bar's last frame ends in a carriage return, the terminal's lines in \r\n
    tail = [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith("error:")]
    assert tail == [f"error: lrfcal calibrate: interrupted (Ctrl-C); {out} left as before"], err
    assert "Traceback" not in err
    assert out.read_bytes() == b"old posterior"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.nc"]


# ------------------------------------------------------------------------------ bad posteriors
def test_report_and_forecast_on_something_that_is_not_a_posterior(capsys, tmp_path):
    # report must not fail in "cell 2 ('%matplotlib inline')"
    line = _user_error(capsys, ["report", SCENE, "--out", tmp_path / "r.html"], SCENE)
    assert "posterior" in line
    # a folder: one line, not an HDF5 dump
    _user_error(capsys, ["report", tmp_path, "--out", tmp_path / "r.html"], tmp_path, "folder")
    _user_error(capsys, ["forecast", tmp_path], tmp_path, "folder")
    _user_error(capsys, ["forecast", REF_A], REF_A, "posterior")
    assert list(tmp_path.iterdir()) == []


def test_one_line_cuts_library_messages():
    from lrfcal.cli.common import one_line

    assert one_line("a: b\n  HDF5-DIAG: x\n  y") == "a: b (...)"
    assert one_line("short") == "short"


# ------------------------------------------------------------------------------ one row
def test_one_row_calibration_does_not_claim_identified_components(capsys, tmp_path):
    # one row must not print "contraction +1.00 (data)" for C, rho and cos_phi; one
    # range fixes at most one combination of the parameters (PHYSICS.md §6)
    data = tmp_path / "one.csv"
    data.write_text("max_range_m\n3000\n")
    out = tmp_path / "one.nc"
    argv = ["calibrate", SCENE, data, "--sampler", "map", "--no-progress", "--out", out]
    assert main([str(a) for a in argv]) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    rows = {ln.split()[0]: ln for ln in text.splitlines() if "contraction" in ln and "prior" in ln}
    for name in ("C", "rho", "cos_phi"):
        assert name in rows and "(data)" not in rows[name], rows
        assert "not separable" in rows[name] or "undetermined" in rows[name], rows[name]
    assert "1 observation" in text


def test_version_flag_prints_the_package_version(capsys):
    from lrfcal.version import __version__

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"lrfcal {__version__}"


def test_python_dash_m_lrfcal_is_the_command_line():
    import subprocess
    import sys

    from lrfcal.version import __version__

    proc = subprocess.run(
        [sys.executable, "-m", "lrfcal", "--version"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"lrfcal {__version__}"
    assert importlib_metadata_version() == __version__


def importlib_metadata_version() -> str:
    """The installed distribution's version (pyproject reads it from lrfcal.version)."""
    from importlib.metadata import version

    return version("lrfcal")
