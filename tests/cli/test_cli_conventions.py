"""Command-line conventions: defaults in every ``--help``, ``lrfcal range --json``,
``--out -`` (a table on standard output, the summary on standard error), progress only
on a terminal, and no XLA log lines on standard error.

Sources of the expectations:
* The defaults the help must show are the parser's own (``action.default``, the value
  the code receives) and, where the parser's default is None, the library's constants
  (``lrfcal.counts``, ``lrfcal.decisions.climatology.DEFAULT_NODES``).
* ``range --json`` is compared with the Python API (``lrfcal.max_range``,
  ``max_range_closed_form``, ``crossover_range``, ``range_at_probability``) and, for the
  reported range, with V(26) R·n/n_assumed (``lrfcal.inference.observation_model``).
  P_d = Φ(SNR − N_f) tends to Φ(−N_f) as R → ∞ (PHYSICS.md §3), so a P_d below
  Φ(−6) ≈ 1e-9 is reached at every range: R_p = inf, which JSON writes as null.
* ``--out -`` writes what ``--out F.csv`` writes into F.csv, byte for byte.
* Progress: a stream that is not a terminal (``isatty()`` False: a file, a pipe, a
  test's capture) gets no progress and no carriage return.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import subprocess
import sys

import pytest
from conftest import DATA, MODELS, REFRACTION_SCENE

import lrfcal
from lrfcal.cli import build_parser, main
from lrfcal.cli import common as cli_common
from lrfcal.cli.common import STDOUT, Activity, progress_on, write_outputs

SCENE = MODELS / "kruapech2010.toml"


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _option_blocks(parser: argparse.ArgumentParser) -> dict[str, str]:
    """{option string: its entry in ``--help``, joined to one line}."""
    text = parser.format_help().split("\noptions:\n", 1)[1]
    blocks, current = {}, None
    for line in text.splitlines():
        m = re.match(r"  (-[-\w]+)", line)
        if m:
            current = m.group(1)
            blocks[current] = line
        elif current:
            blocks[current] += " " + line.strip()
    return {k: " ".join(v.split()) for k, v in blocks.items()}


# ------------------------------------------------------------------ defaults in --help
def test_every_option_with_a_default_shows_it_in_its_help(monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    checked = 0
    for name, parser in _subparsers().items():
        blocks = _option_blocks(parser)
        for a in parser._actions:
            if not a.option_strings or isinstance(a, argparse._HelpAction):
                continue
            if a.default is None or a.default is False or a.default is argparse.SUPPRESS:
                continue
            block = blocks[a.option_strings[0]]
            assert f"(default: {a.default})" in block, (name, a.option_strings, block)
            checked += 1
    assert checked >= 20  # calibrate, simulate, plan, design, sbc ... (not vacuous)


def test_defaults_the_parser_leaves_unset_are_the_library_constants(monkeypatch):
    """Where the parser's default is None, the help states the value the code uses."""
    from lrfcal.cli import calibrate as calibrate_cmd
    from lrfcal.cli import forecast as forecast_cmd
    from lrfcal.counts import DEFAULT_NEWTON_STEPS, DESIGN_DEFAULT_GRID
    from lrfcal.decisions.climatology import DEFAULT_NODES

    monkeypatch.setenv("COLUMNS", "100")
    subs = _subparsers()
    forecast = _option_blocks(subs["forecast"])
    assert f"default {DEFAULT_NODES};" in forecast["--climatology-nodes"]
    assert f"(default {forecast_cmd.DEFAULT_PD:g})" in forecast["--pd"]
    assert "(default 0.9)" in forecast["--availability"]
    assert forecast_cmd.DEFAULT_AVAILABILITY == (0.9,)
    assert f"(default {DESIGN_DEFAULT_GRID}," in _option_blocks(subs["design"])["--n-grid"]
    calibrate = _option_blocks(subs["calibrate"])
    assert f"(default {calibrate_cmd.DEFAULT_CHAINS})" in calibrate["--chains"]
    assert f"lrfcal's, {DEFAULT_NEWTON_STEPS};" in calibrate["--newton-steps"]


# ------------------------------------------------------------------ range --json
def _strict_json(text: str) -> dict:
    def refuse(name):
        raise AssertionError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_range_json_is_the_python_api(capsys):
    assert main(["range", str(SCENE), "--json", "--pd", "0.9"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    d = _strict_json(out)
    scene = lrfcal.load_scene(SCENE)
    r = lrfcal.max_range(scene)
    assert d["scene"] == scene.name == "kruapech2010"
    assert d["r_max_m"] == pytest.approx(float(r.range_m), rel=1e-12)
    assert d["status"] == "success" and int(r.status) == 0
    rx = float(lrfcal.crossover_range(scene))
    assert d["crossover_m"] == pytest.approx(rx, rel=1e-12)
    assert d["overfill_range_m"] == pytest.approx(float(lrfcal.overfill_range(scene)), rel=1e-12)
    over = bool(lrfcal.regime(scene, r.range_m))
    assert d["regime"] == ("overfilled" if over else "underfilled")
    for regime in ("underfilled", "overfilled"):
        cf = lrfcal.max_range_closed_form(scene, regime)
        got = d["closed_forms"][regime]
        assert got["range_m"] == pytest.approx(float(cf.range_m), rel=1e-12)
        assert got["valid"] is bool(cf.valid) and got["exact"] is bool(cf.exact)
    rp = lrfcal.range_at_probability(scene, 0.9)
    assert d["r_at_pd"]["hard_threshold"] is False
    assert d["r_at_pd"]["range_m"] == pytest.approx(float(rp.range_m), rel=1e-12)
    assert d["refraction"] is None


def test_range_json_hard_threshold_r_at_pd_is_r_max(capsys):
    """No noise model (no threshold_factor): P_d steps from 1 to 0 at R_max."""
    path = MODELS / "kruapech2010_min_power.toml"
    assert main(["range", str(path), "--json", "--pd", "0.9"]) == 0
    d = _strict_json(capsys.readouterr().out)
    r = float(lrfcal.max_range(lrfcal.load_scene(path)).range_m)
    assert d["r_at_pd"]["hard_threshold"] is True
    assert d["r_at_pd"]["range_m"] == pytest.approx(r, rel=1e-12) == d["r_max_m"]


def test_range_json_refraction_and_an_infinite_range(capsys, tmp_path):
    from lrfcal.inference.observation_model import reported_range_m

    path = tmp_path / "s.toml"
    path.write_text(REFRACTION_SCENE)
    scene = lrfcal.load_scene(path)
    assert main(["range", str(path), "--json", "--pd", "0.5"]) == 0
    d = _strict_json(capsys.readouterr().out)
    r = float(lrfcal.max_range(scene).range_m)
    refr = d["refraction"]
    assert d["regime"] == "extended" and d["crossover_m"] is None
    assert d["r_max_m"] == pytest.approx(r, rel=1e-12)  # the true range
    assert refr["n"] == float(scene.params["refractive_index"])
    assert refr["n_assumed"] == 1.0002 and refr["kind"] == "group"
    assert refr["r_max_reported_m"] == pytest.approx(r * refr["n"] / 1.0002, rel=1e-12)
    assert refr["r_max_reported_m"] == pytest.approx(float(reported_range_m(scene, r)), rel=1e-12)
    rp = lrfcal.range_at_probability(scene, 0.5)
    assert d["r_at_pd"]["range_m"] == pytest.approx(float(rp.range_m), rel=1e-12)
    assert d["r_at_pd"]["reported_range_m"] == pytest.approx(
        float(rp.range_m) * refr["n"] / 1.0002, rel=1e-12
    )
    # P_d(R -> inf) = Φ(-6) ≈ 9.9e-10: a P_d of 1e-10 holds at every range
    assert main(["range", str(path), "--json", "--pd", "1e-10"]) == 0
    at = _strict_json(capsys.readouterr().out)["r_at_pd"]
    assert at["range_m"] is None and at["status"] == "never_below"
    assert math.isinf(float(lrfcal.range_at_probability(scene, 1e-10).range_m))


def test_range_text_and_json_say_the_same(capsys):
    assert main(["range", str(SCENE)]) == 0
    text = capsys.readouterr().out
    assert main(["range", str(SCENE), "--json"]) == 0
    d = _strict_json(capsys.readouterr().out)
    shown = float(re.search(r"R_max\s+([\d.]+) m", text).group(1))
    assert shown == round(d["r_max_m"], 1)


# ------------------------------------------------------------------ --out -
def test_out_dash_writes_the_table_to_stdout_and_the_notes_to_stderr(capsys, tmp_path):
    def write(path):
        (tmp_path / "seen").write_text(str(path))
        with open(path, "w", encoding="utf-8") as f:
            f.write("# a comment\na,b\n1,2\n")

    write_outputs(STDOUT, write, None, None)
    out, err = capsys.readouterr()
    assert out == "# a comment\na,b\n1,2\n" and err == ""
    assert (tmp_path / "seen").read_text().endswith(".csv")  # the writer picks CSV
    write_outputs(tmp_path / "t.csv", write, None, None)
    out, err = capsys.readouterr()
    assert f"wrote {tmp_path / 't.csv'}" in out and err == ""


def _one_line_error(capsys, argv, *names) -> str:
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert rc == 2, (out, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


def test_out_dash_is_only_for_a_csv_table(capsys, tmp_path):
    (tmp_path / "p.nc").write_bytes(b"x")
    data = DATA / "ref_a_kruapech_visibility.csv"
    _one_line_error(capsys, ["calibrate", SCENE, data, "--out", "-"], "--out", "standard output")
    _one_line_error(capsys, ["forecast", tmp_path / "p.nc", "--plot", "-"], "--plot")
    _one_line_error(capsys, ["report", tmp_path / "p.nc", "--out", "-"], "--out")


def test_out_dash_passes_the_path_rules_of_every_table_command(tmp_path):
    from lrfcal.cli import paths

    build_parser()  # fills paths.PATH_RULES
    (tmp_path / "p.nc").write_bytes(b"x")
    post = str(tmp_path / "p.nc")
    argv = {
        "forecast": [post, "--out", "-"],
        "design": [post, "--require", "R_max>=3km", "--vary", "peak_power_W=1:2", "--out", "-"],
        "plan": [post, "--candidates", str(DATA / "plan_candidates_example.csv"), "--out", "-"],
        "compare": [post, post, "--out", "-"],
        "simulate": [str(SCENE), "--n", "2", "--out", "-"],
    }
    for cmd, rest in argv.items():
        args = build_parser().parse_args([cmd, *rest])
        paths.check_paths(args)  # no error
        assert paths.output_files(args) == []  # stdout is not a file, nor "left as before"


def test_simulate_out_dash_is_the_file_on_stdout(capsys, tmp_path):
    argv = ["simulate", str(SCENE), "--n", "3", "--seed", "5"]
    assert main([*argv, "--out", str(tmp_path / "s.csv")]) == 0
    capsys.readouterr()
    assert main([*argv, "--out", "-", "--truth", str(tmp_path / "t.json")]) == 0
    out, err = capsys.readouterr()
    body = [ln for ln in out.splitlines() if not ln.startswith("#")]
    file_body = [
        ln for ln in (tmp_path / "s.csv").read_text().splitlines() if not ln.startswith("#")
    ]
    assert body == file_body and len(body) == 4  # the header and three rows
    assert "wrote 3 rows to stdout" in err
    truth = json.loads((tmp_path / "t.json").read_text())
    assert truth == json.loads((tmp_path / "s.csv.truth.json").read_text())
    # without --truth: no truth file anywhere, and stderr says so
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main([*argv, "--out", "-"]) == 0
    assert "--truth" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    _one_line_error(
        capsys, [*argv, "--out", "-", "--truth", tmp_path / "t.txt"], "--truth", ".json"
    )


def test_forecast_out_dash_is_the_csv_file_on_stdout(capsys, tmp_path, ref_posterior_path):
    argv = ["forecast", str(ref_posterior_path), "--group", "condition=haze"]
    argv += ["--max-draws", "100", "--ranges-km", "1:5:2"]
    assert main([*argv, "--out", str(tmp_path / "f.csv")]) == 0
    summary = capsys.readouterr().out
    assert main([*argv, "--out", "-"]) == 0
    out, err = capsys.readouterr()
    assert out == (tmp_path / "f.csv").read_text(encoding="utf-8")
    assert "R_max quantiles" in err and "R_max quantiles" in summary
    assert "wrote" not in err


# ------------------------------------------------------------------ progress
class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_only_on_a_terminal(monkeypatch):
    on, off = argparse.Namespace(no_progress=False), argparse.Namespace(no_progress=True)
    monkeypatch.setattr(sys, "stderr", _Terminal())
    monkeypatch.setattr(sys, "stdout", _Terminal())
    assert progress_on(on) and not progress_on(off)
    monkeypatch.setattr(sys, "stdout", io.StringIO())  # stdout to a file or a pipe
    assert not progress_on(on)
    monkeypatch.setattr(sys, "stdout", _Terminal())
    monkeypatch.setattr(sys, "stderr", io.StringIO())  # stderr to a log
    assert not progress_on(on)


def test_every_long_command_has_no_progress():
    subs = _subparsers()
    for cmd in ("calibrate", "forecast", "report", "sbc", "demo", "plan", "design", "map"):
        assert "--no-progress" in subs[cmd]._option_string_actions, cmd


def test_sampler_progress_bar_is_off_when_stderr_is_not_a_terminal(monkeypatch):
    from lrfcal.inference.samplers.nuts import _progress_bar

    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    assert _progress_bar(True, 10) is None and _progress_bar(False, 10) is None
    assert "\r" not in log.getvalue()
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    bar = _progress_bar(True, 10)
    assert bar is not None
    bar.update(10)
    bar.close()
    assert "\r" in tty.getvalue()  # a terminal gets the redrawn bar


def test_activity_line_is_drawn_on_a_terminal_and_erased(monkeypatch):
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    with Activity(True, "lrfcal plan: scoring"):
        pass
    assert tty.getvalue().startswith("\rlrfcal plan: scoring (")
    assert tty.getvalue().endswith("\r\x1b[K")
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    with Activity(False, "lrfcal plan: scoring"):
        pass
    assert log.getvalue() == ""


@pytest.mark.standard_promotion
def test_calibrate_into_a_log_has_no_carriage_returns(capfd, tmp_path):
    """stdout and stderr captured at the file descriptors (not terminals): no bar."""
    argv = ["calibrate", str(SCENE), str(DATA / "ref_a_kruapech_visibility.csv")]
    argv += ["--chains", "2", "--warmup", "20", "--draws", "20", "--out", str(tmp_path / "p.nc")]
    main(argv)  # the gate may fail at these sizes: only the streams matter here
    out, err = capfd.readouterr()
    assert "wrote" in out
    assert "\r" not in out and "\r" not in err


# ------------------------------------------------------------------ XLA logs, start-up
def _env(**extra) -> dict:
    drop = {"XLA_FLAGS", "TF_CPP_MIN_LOG_LEVEL"}
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(extra)
    return env


def test_range_writes_nothing_on_stderr():
    """No XLA/absl start-up lines: lrfcal sets TF_CPP_MIN_LOG_LEVEL before JAX loads."""
    proc = subprocess.run(
        [sys.executable, "-m", "lrfcal", "range", str(SCENE)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "R_max" in proc.stdout


def test_a_log_level_the_user_set_is_kept(monkeypatch):
    monkeypatch.setenv("TF_CPP_MIN_LOG_LEVEL", "0")
    cli_common.quiet_xla()
    assert os.environ["TF_CPP_MIN_LOG_LEVEL"] == "0"
    monkeypatch.delenv("TF_CPP_MIN_LOG_LEVEL")
    cli_common.quiet_xla()
    assert os.environ["TF_CPP_MIN_LOG_LEVEL"] == cli_common.XLA_LOG_LEVEL


def test_help_version_and_a_usage_error_do_not_load_jax():
    code = (
        "import sys, lrfcal.cli\n"
        "rcs = []\n"
        "for argv in (['--help'], ['--version'], ['range', '--help'], ['range']):\n"
        "    try:\n"
        "        rcs.append(lrfcal.cli.main(argv))\n"
        "    except SystemExit as e:\n"
        "        rcs.append(e.code)\n"
        "print(rcs, sorted({'jax', 'numpy', 'jaxlib'} & set(sys.modules)), file=sys.stderr)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=120
    )
    last = proc.stderr.strip().splitlines()[-1]
    assert last == "[0, 0, 0, 2] []", proc.stderr


def test_setup_jax_starts_no_more_host_devices_than_usable_cores(monkeypatch):
    """More host devices than cores only share the cores (docs: 4 devices on 2 cores were
    slower than 2), so ``setup_jax(devices=N)`` asks for min(N, usable cores)."""
    import numpyro

    from lrfcal.cli import common

    seen = []
    monkeypatch.setattr(numpyro, "set_host_device_count", seen.append)
    monkeypatch.setattr(common, "persistent_compile_cache", lambda jax: None)
    monkeypatch.setattr(common, "usable_cores", lambda: 2)
    common.setup_jax(devices=4)
    common.setup_jax(devices=1)
    assert seen == [2]
    monkeypatch.undo()
    assert 1 <= common.usable_cores() <= (os.cpu_count() or 1)
