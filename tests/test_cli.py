"""The ``lrfcal`` command line, run in-process: ``main(argv)`` returns the exit status.

Exit 0 on success; a user's mistake gives exit 2 and one line ``error: ...`` on stderr
naming the file (DESIGN.md, Contract: CLI), and no traceback.
"""

import json
import re

import numpy as np
import pytest
from conftest import DATA, MODELS

from lrfcal.cli import main
from lrfcal.data import load_observations
from lrfcal.inference.calibrate import read_posterior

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


pytestmark = pytest.mark.usefixtures("shared_compile_cache")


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
    _user_error(capsys, ["calibrate", SCENE, REF_A, *tail, "--chains", "0"], "--chains")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv", "priors.toml"]
