"""Calibration cost against data size: rows (300, 3000, 30 000 point rows in three
conditions, α per condition) and groups (10, 100, 500 LRF units, a partially pooled C
per unit, one ρ and cos φ for the fleet, 10 rows each). What more data buys is a
narrower posterior.

Time per item = warm ``lrfcal.calibrate`` wall seconds (NUTS, the second call on data
of the same structure: no compilation) per row (rows series) or per unit (groups
series): a linear cost keeps it flat. Error = the posterior sd of log(C·ρ·cos φ) (rows)
or the mean posterior sd of log C over the units (groups): the accuracy the data buy.
The series ``rows: ESS`` and ``groups: ESS`` time the same calls per effective draw
(the item count is the least bulk ESS over the posterior's parameters; 1 / seconds
per item is ESS per second); a note gives, per size, the leapfrog steps per draw, the
divergences, the mass matrix and the gate verdict. The datasets are simulated from the
bundled Kruapech scene at fixed true values (seeded), so every run measures the same
problems.
"""

from __future__ import annotations

import time

import numpy as np

from .schema import Row

KNOB = "calibration_scaling"
TITLE = "warm lrfcal.calibrate (NUTS) against rows and groups; error = posterior sd"
ORDER = 65

SCENE = "models/kruapech2010.toml"
PRIORS = "models/kruapech2010_priors.toml"
CONDITIONS = (("clear", 0.06), ("haze", 0.22), ("mist", 0.9))
TRUTH = {"C": 0.3, "rho": 0.21, "cos_phi": 0.5}
#: The full run's sizes: rows of the rows series, units (10 rows each) of the groups one.
ROWS = (300, 3000, 30_000)
UNITS = (10, 100, 500)


def _rows_dataset(ctx, rows: int, seed: int, folder):
    import lrfcal
    from lrfcal.inference.simulate import simulate, write_csv_atomic

    scene = lrfcal.load_scene(ctx.file(SCENE))
    data, _ = simulate(scene, rows // 3, seed=seed, conditions=list(CONDITIONS), truth=TRUTH)
    path = folder / f"rows{rows}_{seed}.csv"
    write_csv_atomic(data, path)
    return lrfcal.load_observations(path)


def _groups_dataset(ctx, units: int, seed: int, folder):
    import lrfcal
    from lrfcal.inference.simulate import simulate, write_csv_atomic

    scene = lrfcal.load_scene(ctx.file(SCENE))
    rng = np.random.default_rng(seed)
    out = []
    for u in range(units):
        c_u = float(np.clip(0.3 * np.exp(0.3 * rng.standard_normal()), 0.02, 0.99))
        rows, _ = simulate(scene, 10, seed=seed * 1000 + u, truth=TRUTH | {"C": c_u})
        out += [r | {"unit": f"u{u:03d}"} for r in rows]
    path = folder / f"units{units}_{seed}.csv"
    write_csv_atomic(out, path)
    return lrfcal.load_observations(path)


def _group_priors():
    from lrfcal.inference.priors import parse_priors

    return parse_priors(
        {
            "C": {"dist": "uniform", "low": 0.01, "high": 1.0, "per": "unit", "pool": "partial"},
            "rho": {"dist": "truncnormal", "loc": 0.21, "scale": 0.03, "low": 0.01, "high": 1.0},
            "cos_phi": {"dist": "uniform", "low": 0.2, "high": 1.0},
            "sigma_obs": {"dist": "halfnormal", "scale": 0.2},
        }
    )


def _timed(scene, obs, priors, size, seed):
    import lrfcal

    t0 = time.perf_counter()
    dt = lrfcal.calibrate(scene, obs, priors, seed=seed, progress=False, **size)
    return time.perf_counter() - t0, dt


def _measure(ctx, scene, make, priors, size):
    """Warm wall time of a calibration on a second dataset of the same structure, and
    its posterior."""
    folder = ctx.cache.setdefault("scaling_folder", _tmp_folder())
    _timed(scene, make(1, folder), priors, size, 0)  # compiles
    return _timed(scene, make(2, folder), priors, size, 1)


def _tmp_folder():
    import tempfile
    from pathlib import Path

    return Path(tempfile.mkdtemp(prefix="lrfcal-scaling-"))


def _sd_log_identified(dt) -> float:
    return float(np.std(dt["posterior"]["log_identified"].values))


def _mean_sd_log_c(dt) -> float:
    c = dt["posterior"]["C"].values
    return float(np.mean(np.std(np.log(c.reshape(-1, c.shape[-1])), axis=0)))


def _sampler_facts(dt) -> dict:
    """Least bulk ESS, divergences, leapfrog steps per draw, mass matrix, gate verdict."""
    import json

    gate = json.loads(dt.attrs["gate"])
    settings = json.loads(dt.attrs["sampler_settings"])
    stats = dt["sample_stats"]
    return {
        "ess": float(gate["checks"].get("ess_bulk_min", float("nan"))),
        "divergences": int(gate["checks"].get("divergences", 0)),
        "steps": float(stats["n_steps"].mean()) if "n_steps" in stats else float("nan"),
        "mass": settings.get("mass_matrix", ""),
        "gate": "passed" if gate["passed"] else "failed: " + "; ".join(gate["failures"]),
        "sampling": float(dt.attrs["sampling_seconds"]),
    }


def run(ctx) -> list[Row]:
    import lrfcal

    # tiny (the tests): MAP + Laplace on 24 rows (the structure of reference problem (a),
    # whose programs the other knobs compiled already), to run the code path, not measure
    # full: 4 chains x 500 draws (not the 4x1000 default) to keep the 30 000-row and
    # 500-unit runs to minutes; the cost per draw is what scales, the count does not
    chains, draws, warmup = ctx.pick((None, 100, 0), (2, 300, 300), (4, 500, 300))
    if chains is None:
        size, item = {"sampler": "map", "laplace_draws": draws}, "calibration (MAP+Laplace)"
    else:
        size = {"chains": chains, "draws": draws, "warmup": warmup}
        item = f"NUTS {chains}x{draws}+{warmup}"
    scene = lrfcal.load_scene(ctx.file(SCENE))
    series = (
        (
            "rows",
            ctx.pick((24,), (300, 3000), ROWS),
            lambda n: lambda seed, f: _rows_dataset(ctx, n, seed, f),
            lrfcal.load_priors(ctx.file(PRIORS)),
            _sd_log_identified,
            ("posterior sd of log(C·rho·cos_phi)", "simulated, 3 conditions, alpha each"),
        ),
        (
            "groups",
            ctx.pick((), (10, 100), UNITS),
            lambda g: lambda seed, f: _groups_dataset(ctx, g, seed, f),
            _group_priors(),
            _mean_sd_log_c,
            ("mean posterior sd of log C per unit", "simulated, 10 rows/unit, C pooled"),
        ),
    )
    out: list[Row] = []
    for name, sizes, maker, priors, spread, (metric, ref) in series:
        unit = "row" if name == "rows" else "unit"
        per = []
        for n in sizes:
            wall, dt = _measure(ctx, scene, maker(n), priors, size)
            common = {"knob": KNOB, "setting": f"{n} {unit}s", "default": n == sizes[0]}
            out.append(
                Row(
                    **common,
                    seconds_per_item=wall / n,
                    items=n,
                    error=spread(dt),
                    error_metric=metric,
                    reference=ref,
                    series=name,
                    item=f"{unit} ({item})",
                )
            )
            per.append((n, wall / n))
            if chains is None:
                continue
            f = _sampler_facts(dt)
            out.append(
                Row(
                    **common,
                    seconds_per_item=wall / f["ess"],
                    items=int(f["ess"]),
                    error=float("nan"),
                    error_metric="none (the time per effective draw; see the note)",
                    reference=ref,
                    series=f"{name}: ESS",
                    item=f"effective draw, least bulk ESS ({item})",
                )
            )
            ctx.note(
                f"calibration_scaling: {n} {unit}s: {wall:.2f} s warm ({f['sampling']:.2f} s "
                f"sampling), least bulk ESS {f['ess']:.0f} ({f['ess'] / wall:.1f} per s), "
                f"{f['steps']:.0f} leapfrog steps per draw, {f['divergences']} divergences, "
                f"{f['mass']} mass matrix, gate {f['gate']}"
            )
        if per:
            first = per[0][1]
            ctx.note(
                f"calibration_scaling: seconds per {unit} "
                + ", ".join(f"{n} {unit}s {s * 1e3:.2f} ms ({s / first:.2f}x)" for n, s in per)
                + " (flat = linear cost)"
            )
    return out
