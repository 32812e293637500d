"""Synthetic observations from known parameters (for demos, tests and coverage studies).

Point rows: ``R_obs = R_max·exp(σ_obs·ε)``; censored rows: the point value bracketed by
the nearest steps of a range grid; trial rows: ``Binomial(shots, P_d(R))``. The truth goes
to a JSON sidecar ``<out>.truth.json`` beside the CSV.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from lrfcal._io import atomic_text
from lrfcal.errors import SceneError, SimulationError
from lrfcal.inference import observation_model as observation
from lrfcal.physics.rmax import Status, max_range
from lrfcal.scene import fields as schema
from lrfcal.scene.scene import Scene, validate_override, with_params

__all__ = [
    "simulate",
    "write_csv_atomic",
    "parse_conditions",
    "MAX_ROWS",
    "MAX_TRIAL_RANGES",
    "MAX_SHOTS",
]

#: Most rows one call writes (conditions × (n + censored + trial ranges)). Memory: a row
#: is a dict of one to four short strings, 263 B each (tracemalloc, 2e5 rows), so 1e6
#: rows hold 0.26 GB plus the CSV text (~30 MB); time: 0.2 ms a row on 2 shared cores,
#: about 200 s for 1e6. Checked before any row is drawn.
MAX_ROWS = 1_000_000
#: Most trial ranges per condition: each is one eager P_d evaluation, 68 ms measured,
#: so 1000 take about 70 s.
MAX_TRIAL_RANGES = 1000
#: Most shots per trial row: the loader stores counts as float64, exact to 2^53.
MAX_SHOTS = 2**53


def _check_sizes(n, censored, trials, shots, conditions) -> None:
    for name, v in (("n", n), ("censored", censored)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise SimulationError(f"{name}: expected an integer >= 0, got {v!r}")
    if trials is not None and len(trials) > MAX_TRIAL_RANGES:
        raise SimulationError(
            f"trials: at most {MAX_TRIAL_RANGES} ranges per condition, got {len(trials)}"
        )
    if isinstance(shots, bool) or not isinstance(shots, int | np.integer):
        raise SimulationError(f"shots: expected an integer in [1, {MAX_SHOTS}], got {shots!r}")
    if trials and not 1 <= shots <= MAX_SHOTS:
        raise SimulationError(f"shots: expected an integer in [1, {MAX_SHOTS}], got {shots}")
    k = len(conditions) if conditions else 1
    total = k * (int(n) + int(censored) + len(trials or ()))
    if total > MAX_ROWS:
        which = "n" if n >= censored else "censored"
        raise SimulationError(
            f"{which}: {k} condition(s) × ({n} point + {censored} censored + "
            f"{len(trials or ())} trial) rows = {total} rows, above the bound of {MAX_ROWS}"
        )


def parse_conditions(text: str) -> list[tuple[str, float]]:
    """``"clear:0.05,haze:0.2"`` -> [("clear", 0.05), ("haze", 0.2)] (extinction km⁻¹)."""
    out = []
    for item in text.split(","):
        if ":" not in item:
            raise ValueError(f"--conditions: expected name:extinction_per_km, got {item!r}")
        name, val = item.split(":", 1)
        name = name.strip()
        if not name:
            raise ValueError(f"--conditions: {item!r}: empty condition name")
        if any(name == n for n, _ in out):
            raise ValueError(f"--conditions: {name}: given twice")
        try:
            v = float(val)
        except ValueError:
            raise ValueError(f"--conditions: {name}: not a number {val!r}") from None
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"--conditions: {name}: extinction must be finite and >= 0, got {v}")
        out.append((name, v))
    return out


def simulate(
    scene: Scene,
    n: int,
    *,
    seed: int = 0,
    sigma_obs: float = 0.05,
    conditions: list[tuple[str, float]] | None = None,
    censored: int = 0,
    trials: list[float] | None = None,
    shots: int = 50,
    truth: dict | None = None,
) -> tuple[list[dict], dict]:
    """Rows of synthetic observations and the truth dict.

    Args:
        n: point observations per condition.
        conditions: (name, extinction km⁻¹) pairs; rows get ``condition`` and
            ``extinction_per_km`` is *not* written (it is what calibration infers).
        censored: censored rows per condition (bracketed on a 250 m grid).
        trials: ranges [m] for detection-trial rows (per condition), ``shots`` each.
        truth: parameter values set on the scene first (mission names).

    Raises:
        SimulationError: more than :data:`MAX_ROWS` rows, :data:`MAX_TRIAL_RANGES`
            trial ranges or :data:`MAX_SHOTS` shots, checked before any row is drawn.
    """
    _check_sizes(n, censored, trials, shots, conditions)
    rng = np.random.default_rng(seed)
    truth = dict(truth or {})
    where = f"{scene.config.source_path}: true value"
    for key, val in truth.items():
        validate_override(scene, key, val, where)
    base = with_params(scene, **truth) if truth else scene
    conds = conditions or [(None, None)]
    rows: list[dict] = []
    alphas = {}
    for name, ext in conds:
        s = base if ext is None else with_params(base, alpha_per_km=ext)
        r = max_range(s)
        if int(r.status) not in (Status.SUCCESS,):
            cond = "" if name is None else f" (condition {name})"
            raise SceneError(
                f"{scene.config.source_path}: the true scene{cond} has no valid R_max "
                f"({Status(int(r.status)).message})"
            )
        rtrue = float(observation.reported_range_m(s, r.range_m))
        if name is not None:
            alphas[name] = ext
        for _ in range(n):
            row = {"max_range_m": f"{rtrue * np.exp(sigma_obs * rng.standard_normal()):.2f}"}
            if name is not None:
                row["condition"] = name
            rows.append(row)
        for _ in range(censored):
            rv = rtrue * np.exp(sigma_obs * rng.standard_normal())
            lo = 250.0 * np.floor(rv / 250.0)
            row = {"range_lo_m": f"{max(lo, 1.0):.1f}", "range_hi_m": f"{lo + 250.0:.1f}"}
            if name is not None:
                row["condition"] = name
            rows.append(row)
        for rng_m in trials or ():
            p = float(observation.detection_probability_reported(s, jnp.asarray(rng_m)))
            row = {
                "range_m": f"{rng_m:.1f}",
                "shots": str(shots),
                "detections": str(int(rng.binomial(shots, p))),
            }
            if name is not None:
                row["condition"] = name
            rows.append(row)
    tr = {
        "scene": scene.config.name,
        "seed": seed,
        "sigma_obs": sigma_obs,
        "C": float(base.params["C"]),
        "rho": float(base.params["reflectance"]),
        "cos_phi": float(base.params["cos_phi"]),
    }
    tr["log_identified"] = float(np.log(tr["C"] * tr["rho"] * tr["cos_phi"]))
    if alphas:
        tr["alpha_per_km"] = alphas
    elif base.config.atmosphere == "extinction":  # the file's α (a visibility: none)
        ext = float(base.params["extinction_per_m"])
        tr["alpha_per_km"] = float(schema.to_file("atmosphere.extinction_per_km", ext))
    return rows, tr


def write_csv_atomic(rows: list[dict], path: str | Path, header_comment: str = "") -> None:
    """Write rows (union of keys as columns) whole or not at all."""
    path = Path(path)
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    if header_comment:
        for line in header_comment.splitlines():
            buf.write(f"# {line}\n")
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: r.get(c, "") for c in cols})
    _atomic_text(path, buf.getvalue())


_atomic_text = atomic_text


def write_truth(truth: dict, path: str | Path) -> None:
    _atomic_text(Path(path), json.dumps(truth, indent=2) + "\n")
