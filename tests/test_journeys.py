"""The paths users walk: simulate -> calibrate -> forecast -> report, through
the CLI exactly as the README shows it, for every bundled scene.

Each journey is run in-process (``lrfcal.cli.main``) so that compiled programs are shared;
one smoke test runs the real console script. Every stage checks what it wrote, not just
the exit status. The numbers asserted come from the truth file ``simulate`` writes, from
physics monotonicity (more extinction or less visibility never lengthens R_max) or from
probability axioms; tolerances are stated where they are used.

Sizes are tiny (NUTS 1 chain x 50 draws, 50 warmup): the gate is expected to fail, which
is not an error without ``--strict``. Journeys beyond one per scene and sampler are
marked ``slow`` (CI still runs them).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import MODELS, ROOT

import lrfcal
from lrfcal.cli import main
from lrfcal.scene.provenance import scene_sha256

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"


SIZES = {
    "nuts": ["--chains", "1", "--draws", "50", "--warmup", "50"],
    "emcee": ["--draws", "50", "--warmup", "50"],
    "map": [],
}
#: condition labels that the scene's priors file knows (its per-condition α table)
CONDITIONS = {
    "composite_haze": "haze:0.018,maritime_haze:0.08",
}
DEFAULT_CONDITIONS = "clear:0.05,haze:0.25"
PRIORS_FILE = {
    ("kruapech2010", "conditions"): "kruapech2010_priors.toml",
    ("kruapech2010", "trials"): "kruapech2010_trials_priors.toml",
    ("composite_haze", "censored"): "composite_haze_priors.toml",
}


def _has_noise_model(name: str) -> bool:
    # P_d (and so trial rows) needs a threshold factor N_f (README, "Scene files")
    return "threshold_factor" in lrfcal.load_scene(MODELS / f"{name}.toml").params


#: every bundled scene; the README's first journey (kruapech2010, NUTS) comes first
FIRST = ("kruapech2010", "voxtel2018", "composite_haze", "vehicle_side")
SCENES = sorted(
    (p.stem for p in MODELS.glob("*.toml") if not p.stem.endswith("_priors")),
    key=lambda s: (FIRST.index(s) if s in FIRST else len(FIRST), s),
)


def _embedded_priors(name: str) -> bool:
    return "[priors]" in (MODELS / f"{name}.toml").read_text()


def _priors_per_condition(name: str) -> bool:
    import tomllib

    doc = tomllib.loads((MODELS / f"{name}.toml").read_text())
    return any(p.get("per") == "condition" for p in doc.get("priors", {}).values())


def _journeys():
    """(id, scene, simulate kind, priors file or None, sampler, forecast kind, slow,
    refused). The fast set is each scene's first journey that can calibrate; the rest of
    the matrix is slow (CI runs it)."""
    out = []
    samplers = ("nuts", "map", "emcee")
    forecasts = ("default", "extinction", "visibility")
    for i, name in enumerate(SCENES):
        kinds = ["default", "conditions", "censored"]
        if _has_noise_model(name):
            kinds.append("trials")
        for j, kind in enumerate(kinds):
            sampler = samplers[(i + j) % 3]
            fc = forecasts[(i + 2 * j) % 3]
            priors = PRIORS_FILE.get((name, kind))
            # a scene whose own [priors] are per condition cannot calibrate data without
            # that column: the journey must end in one clear line (exit 2)
            refused = _priors_per_condition(name) and kind in ("default", "trials")
            slow = not refused and any(o[1] == name and not o[6] and not o[7] for o in out)
            how = "priorsfile" if priors else "sceneprior" if _embedded_priors(name) else "defaults"
            jid = f"{name}-{kind}-{how}-{sampler}-{fc}"
            out.append((jid, name, kind, priors, sampler, fc, slow, refused))
    return out


JOURNEYS = _journeys()
PARAMS = [pytest.param(j, id=j[0], marks=[pytest.mark.slow] if j[6] else []) for j in JOURNEYS]
FORECASTS = [p for p, j in zip(PARAMS, JOURNEYS) if not j[7]]  # refused: no posterior


# --------------------------------------------------------------------------- the stages
class Journey:
    """One journey's files; each stage runs once per session (later stages reuse it)."""

    def __init__(self, spec, folder: Path):
        self.id, self.name, self.kind, self.priors, self.sampler, self.fc = spec[:6]
        self.refused = spec[7]
        self.scene = MODELS / f"{self.name}.toml"
        self.dir = folder
        self.data = folder / "sim.csv"
        self.post = folder / "post.nc"
        self.fc_out = folder / "forecast.csv"
        self.done: dict[str, object] = {}

    def simulate_argv(self) -> list[str]:
        argv = ["simulate", str(self.scene), "--seed", "1", "--out", str(self.data)]
        conds = CONDITIONS.get(self.name, DEFAULT_CONDITIONS)
        if self.kind == "default":
            return argv + ["--n", "12"]  # README: `lrfcal simulate SCENE --n N --seed N --out`
        if self.kind == "conditions":
            return argv + ["--n", "5", "--conditions", conds]
        if self.kind == "censored":
            return argv + ["--n", "3", "--censored", "4", "--conditions", conds]
        # trials around the true R_max, where P_d is between 0 and 1
        r = float(lrfcal.max_range(lrfcal.load_scene(self.scene)).range_m)
        ranges = ",".join(f"{f * r:.0f}" for f in (0.8, 0.95, 1.0, 1.05, 1.2))
        return argv + ["--n", "4", "--trials", ranges, "--shots", "30"]

    def calibrate_argv(self) -> list[str]:
        argv = ["calibrate", str(self.scene), str(self.data), "--sampler", self.sampler]
        if self.priors:
            argv += ["--priors", str(MODELS / self.priors)]
        return argv + [
            *SIZES[self.sampler],
            "--seed",
            "0",
            "--no-progress",
            "--out",
            str(self.post),
        ]

    def forecast_argv(self) -> list[str]:
        argv = ["forecast", str(self.post), "--out", str(self.fc_out)]
        if self.fc == "extinction":
            argv += ["--extinction-per-km", "0.05", "0.5"]
        elif self.fc == "visibility":
            argv += ["--visibility-km", "5", "20"]
        elif self.kind in ("conditions", "censored"):  # calibrated atmosphere: one condition
            first = CONDITIONS.get(self.name, DEFAULT_CONDITIONS).split(":")[0]
            argv += ["--group", f"condition={first}"]
        return argv

    def run(self, stage: str, capsys):
        if stage not in self.done:
            if stage != "simulate":
                prev = {"calibrate": "simulate", "forecast": "calibrate"}[stage]
                if self.done.get(prev) is None:
                    self.run(prev, capsys)
                if self.done[prev][0] != 0:
                    pytest.fail(f"{self.id}: {prev} failed, so {stage} cannot run")
            self.dir.mkdir(parents=True, exist_ok=True)  # a later stage may run first
            argv = getattr(self, f"{stage}_argv")()
            capsys.readouterr()
            try:
                rc = main(argv)
            except SystemExit as e:  # argparse
                rc = e.code
            out, err = capsys.readouterr()
            self.done[stage] = (rc, out, err)
        return self.done[stage]


@pytest.fixture(scope="session")
def journeys(tmp_path_factory):
    root = tmp_path_factory.mktemp("journeys")
    return {j[0]: Journey(j, root / j[0]) for j in JOURNEYS}


def _ok(result, what: str):
    rc, out, err = result
    assert rc == 0, f"{what}: exit {rc}\n{err[-3000:]}"
    assert "Traceback" not in err, err
    return out, err


def _forecast_rows(path: Path) -> tuple[str, list[dict]]:
    text = path.read_text()
    comments = "".join(ln for ln in text.splitlines(True) if ln.startswith("#"))
    body = "".join(ln for ln in text.splitlines(True) if not ln.startswith("#"))
    return comments, list(csv.DictReader(io.StringIO(body)))


# --------------------------------------------------------------------------- simulate
@pytest.mark.parametrize("spec", PARAMS)
def test_simulate(journeys, spec, capsys):
    j = journeys[spec[0]]
    j.dir.mkdir(parents=True, exist_ok=True)
    _ok(j.run("simulate", capsys), "simulate")
    obs = lrfcal.load_observations(j.data)
    truth = json.loads((j.dir / "sim.csv.truth.json").read_text())
    assert truth["scene"] == lrfcal.load_scene(j.scene).name and truth["seed"] == 1
    conds = CONDITIONS.get(j.name, DEFAULT_CONDITIONS).split(",")
    ncond = 1 if j.kind in ("default", "trials") else len(conds)
    want = {
        "default": {"point": 12, "censored": 0, "trial": 0},
        "conditions": {"point": 5 * ncond, "censored": 0, "trial": 0},
        "censored": {"point": 3 * ncond, "censored": 4 * ncond, "trial": 0},
        "trials": {"point": 4, "censored": 0, "trial": 5},
    }[j.kind]
    assert obs.counts() == want
    assert ("condition" in obs.groups) == (j.kind in ("conditions", "censored"))
    assert np.all(np.nan_to_num(obs.max_range_m, nan=1.0) > 0)
    if j.kind == "trials":
        t = obs.rows(2)
        assert np.all(obs.shots[t] == 30) and np.all(obs.detections[t] <= 30)


# --------------------------------------------------------------------------- calibrate
@pytest.mark.parametrize("spec", PARAMS)
def test_calibrate(journeys, spec, capsys):
    j = journeys[spec[0]]
    if j.refused:
        rc, _out, err = j.run("calibrate", capsys)
        lines = err.strip().splitlines()
        assert rc == 2 and lines[-1].startswith("error:"), err
        assert str(j.data) in lines[-1] and "condition" in lines[-1], err
        return
    out, _ = _ok(j.run("calibrate", capsys), "calibrate")
    assert "Posterior summary" in out and "Gate:" in out and f"wrote {j.post}" in out
    dt = lrfcal.read_posterior(j.post)
    scene = lrfcal.load_scene(j.scene)
    # provenance (README, "Observations and priors"; scene name and hash)
    assert dt.attrs["scene_name"] == scene.name
    assert dt.attrs["scene_sha256"] == scene_sha256(scene)
    assert dt.attrs["data_sha256"] == hashlib.sha256(j.data.read_bytes()).hexdigest()
    assert json.loads(dt.attrs["sampler_settings"])["sampler"] == j.sampler
    for group in ("posterior", "prior", "observed_data", "log_likelihood", "posterior_predictive"):
        assert group in dt.children, group
    post = dt["posterior"]
    free = json.loads(dt.attrs["free_parameters"])
    assert {"C", "rho", "cos_phi"} <= set(free) and all(v in post for v in free)
    if j.kind != "trials" or "sigma_obs" in post:
        assert "sigma_obs" in post
    if j.kind in ("conditions", "censored") and "alpha_per_km" in post:
        assert "condition" in post["alpha_per_km"].dims
    # the identified product: the data move it to the truth. Tolerance: one prior sd of
    # log C·ρ·cos φ (what the data must beat to have taught anything), plus 0.25 for
    # tiny samplers (50 draws) and a truth at the edge of C's prior (C = 1)
    truth = json.loads((j.dir / "sim.csv.truth.json").read_text())
    x = np.asarray(post["log_identified"]).ravel()
    prior_sd = float(np.std(np.asarray(dt["prior"]["log_identified"])))
    assert np.all(np.isfinite(x))
    assert abs(np.median(x) - truth["log_identified"]) < prior_sd + 0.25, (
        np.median(x),
        truth["log_identified"],
        prior_sd,
    )
    # no claim the data separate C, ρ, cos φ
    assert "contraction" not in out or not any(
        ln.lstrip().startswith(("C ", "rho ", "cos_phi ")) and ln.rstrip().endswith("(data)")
        for ln in out.splitlines()
    )


# --------------------------------------------------------------------------- forecast
@pytest.mark.parametrize("spec", FORECASTS)
def test_forecast(journeys, spec, capsys):
    j = journeys[spec[0]]
    out, _ = _ok(j.run("forecast", capsys), "forecast")
    assert "R_max" in out
    comments, rows = _forecast_rows(j.fc_out)
    # the forecast records which scene and posterior it used
    scene = lrfcal.load_scene(j.scene)
    assert f"scene_name = {scene.name}" in comments
    assert f"scene_sha256 = {scene_sha256(scene)}" in comments
    assert f"posterior_path = {j.post.resolve()}" in comments
    sweep = {"extinction": "extinction_per_km", "visibility": "visibility_km"}.get(j.fc)
    cols = {"quantity", "range_m", "quantile", "value"} | ({sweep} if sweep else set())
    assert set(rows[0]) == cols
    vals = {}
    for r in rows:
        v = float(r["value"]) if r["value"] != "" else float("nan")
        key = (r.get(sweep, ""), r["quantity"], r["range_m"], r["quantile"])
        vals[key] = v
    rmax = {k: v for k, v in vals.items() if k[1] == "max_range_m"}
    assert rmax and all(np.isfinite(v) and v > 0 for v in rmax.values())
    for s in {k[0] for k in rmax}:
        q = [rmax[(s, "max_range_m", "", q)] for q in ("0.05", "0.5", "0.95")]
        assert q[0] <= q[1] <= q[2], q  # quantiles are ordered
    pd = [v for k, v in vals.items() if k[1].startswith("p_detect")]
    assert pd and all(0.0 <= v <= 1.0 for v in pd)  # a probability
    med = {s: rmax[(s, "max_range_m", "", "0.5")] for s in {k[0] for k in rmax}}
    if j.fc == "extinction":  # exp(-2αR): more extinction, shorter range
        assert med["0.5"] < med["0.05"], med
    elif j.fc == "visibility":  # Kim/Kruse: lower visibility, more extinction
        assert med["5"] < med["20"], med
    else:  # the calibrated scene: the median within a factor 2 of the median observed
        obs = lrfcal.load_observations(j.data)
        pts = obs.max_range_m[obs.rows(0)]
        if obs.groups:
            first = obs.groups["condition"][1][0]
            pts = pts[obs.groups["condition"][0][obs.rows(0)] == 0] if first else pts
        if pts.size:
            assert 0.5 < med[""] / np.median(pts) < 2.0, (med, np.median(pts))


# --------------------------------------------------------------------------- scene check
def test_forecast_with_another_scene_warns_and_strict_refuses(journeys, capsys):
    j = journeys[JOURNEYS[0][0]]
    j.dir.mkdir(parents=True, exist_ok=True)
    _ok(j.run("calibrate", capsys), "calibrate")
    other = MODELS / ("voxtel2018.toml" if j.name != "voxtel2018" else "kruapech2010.toml")
    out = j.dir / "other.csv"
    argv = ["forecast", str(j.post), "--scene", str(other), "--extinction-per-km", "0.1"]
    assert main([*argv, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    # the journey's short one-chain posterior also fails its gate: that warning is apart
    warn = [ln for ln in err.splitlines() if ln.startswith("warning:") and "gate" not in ln]
    assert len(warn) == 1 and other.stem in warn[0] and j.name in warn[0], err
    comments, _ = _forecast_rows(out)
    assert f"scene_name = {other.stem}" in comments  # it records what it used
    assert main([*argv, "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--strict" in err[0]
    # the same scene is silent; a netCDF forecast records the same in its attributes
    nc = j.dir / "same.nc"
    argv = ["forecast", str(j.post), "--scene", str(j.scene), "--out", str(nc)]
    assert main(argv) == 0
    assert "is not the scene" not in capsys.readouterr().err
    import xarray as xr

    with xr.open_dataset(nc, engine="h5netcdf") as ds:
        scene = lrfcal.load_scene(j.scene)
        assert ds.attrs["scene_name"] == scene.name
        assert ds.attrs["scene_sha256"] == scene_sha256(scene)
        assert ds.attrs["posterior_path"] == str(j.post.resolve())


# --------------------------------------------------------------------------- report
def _report(j, capsys):
    html = j.dir / "report.html"
    assert main(["report", str(j.post), "--out", str(html)]) == 0, capsys.readouterr().err
    text = html.read_text()
    from lrfcal.report.html import REPORT_SECTIONS

    for heading in REPORT_SECTIONS:
        assert heading in text, heading
    assert "data:image/png;base64" in text  # figures embedded
    assert not list(j.dir.glob(".*"))  # no temporary file left


def test_report_on_the_first_journey(journeys, capsys):
    j = journeys[JOURNEYS[0][0]]
    j.dir.mkdir(parents=True, exist_ok=True)
    _ok(j.run("calibrate", capsys), "calibrate")
    _report(j, capsys)


@pytest.mark.slow
def test_report_on_a_trials_journey(journeys, capsys):
    spec = next(s for s in JOURNEYS if s[2] == "trials")
    j = journeys[spec[0]]
    j.dir.mkdir(parents=True, exist_ok=True)
    _ok(j.run("calibrate", capsys), "calibrate")
    _report(j, capsys)


# --------------------------------------------------------------------------- console script
@pytest.mark.slow  # three fresh processes, each importing JAX and compiling (~50 s)
def test_console_script_first_journey(tmp_path):
    """The README's first journey with the installed ``lrfcal`` script (MAP for speed)."""
    exe = shutil.which("lrfcal", path=str(Path(sys.executable).parent))
    assert exe, "the lrfcal console script is installed beside the interpreter"
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64")}
    scene = str(MODELS / "kruapech2010.toml")

    def run(*argv):
        p = subprocess.run(
            [exe, *argv], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
        )
        assert p.returncode == 0, p.stderr[-3000:]
        assert "Traceback" not in p.stderr and "Float32Warning" not in p.stderr
        return p.stdout

    run("simulate", scene, "--n", "24", "--seed", "1", "--out", "sim.csv")
    out = run("calibrate", scene, "sim.csv", "--sampler", "map", "--out", "p.nc")
    assert "Gate: MAP/Laplace" in out
    out = run("forecast", "p.nc", "--visibility-km", "5", "10", "--out", "f.csv")
    assert "R_max" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "f.csv",
        "p.nc",
        "sim.csv",
        "sim.csv.truth.json",
    ]
    assert ROOT.is_dir()
