"""Fleet calibration: units per second of ``lrfcal.calibrate_many`` against a loop of
``lrfcal.calibrate`` calls, in this process and on 1 and 2 local dask workers.

A synthetic fleet of reference problem (a) units (models/kruapech2010.toml with
models/kruapech2010_priors.toml): unit i has 25 + i mod 8 rows (one row bucket, 32, so
one compiled program) of data/ref_a_kruapech_visibility.csv taken twice, each range
scaled by its own lognormal factor (sd 0.03, seeded per unit), as
tests/inference/test_fleet.py's ``unit_rows``. tiny: 4 units, NUTS 2x60+60; quick: 16
units, 2x500+300 (2x300+300 failed the gate for 11 of 16 units); full: 64 units,
4x500+300. Every unit gets the same seed (as calibrate_many gives each unit ``seed``).

Series "in-process": ``calibrate_many`` at its default batch (``default_batch()``: 1
on a CPU, each unit run as ``calibrate`` runs it; the default row) and, in quick and
full, batches of ``DEFAULT_BATCH`` = 8 (one vmapped NUTS program per batch), against
the baseline of a Python loop of ``calibrate`` per unit with the same scene, priors,
sampler settings and seed, so ``baseline_seconds_per_item / seconds_per_item`` is the
speed-up over the loop. All are warm: a warm-up fleet of the same bucket and batch
width (other data) ran each first.
Error: max over the units of |Δ median C| / (posterior sd of C) between the batched and
the serial fit of the same unit (0: the same bits; calibrate_many promises equality up
to the round-off of the batched program). Series "workers" (quick and full only: each
worker compiles the programs again, 35-60 s on 2 cores, beyond the tiny budget):
``calibrate_many(client=...)`` on a ``LocalCluster(n_workers=N, threads_per_worker=1,
processes=True)`` for N = 1, 2, each worker warmed first (the warm-up fleet calibrated
in it, x64 as here), against the in-process default run (baseline), error as above
against the in-process fits.
Notes: units per second, whether the draws are bit-identical, the gate verdicts, the
cluster start-up time. Item = one unit calibrated.
"""

from __future__ import annotations

import json
import re
import time

import numpy as np

from .schema import Row

KNOB = "fleet"
TITLE = "fleet: units per second, calibrate_many (batched) vs a calibrate loop; 1, 2 workers"
ORDER = 66

SCENE = "models/kruapech2010.toml"
PRIORS = "models/kruapech2010_priors.toml"
DATA = "data/ref_a_kruapech_visibility.csv"
SEED = 0
METRIC = "max over units of |d median C| / posterior sd of C (same seed: round-off, not MC noise)"


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def fleet(path, n_units: int, seed: int) -> dict:
    """``n_units`` units of 25..32 rows (one bucket) of reference problem (a): unit label
    -> DataFrame; unit i's ranges scaled by a lognormal factor seeded by (seed, i)."""
    import pandas as pd

    base = pd.read_csv(path, comment="#")
    base = pd.concat([base, base], ignore_index=True)
    out = {}
    for i in range(n_units):
        n = 25 + i % 8
        rng = np.random.default_rng([seed, i])
        df = base.iloc[:n].copy()
        df["max_range_m"] = (df["max_range_m"] * np.exp(0.03 * rng.standard_normal(n))).round(2)
        out[f"u{i:03d}"] = df
    return out


def _c(dt) -> np.ndarray:
    return np.asarray(dt["posterior"]["C"].values).ravel()


def _compare(ours: dict, ref: dict) -> tuple[float, float]:
    """(max over units of |Δ median C| / sd C of ``ref``, max relative difference of
    any posterior draw of C, log_identified or sigma_obs: 0 = the same bits)."""
    err, rel = 0.0, 0.0
    for u, dt in ours.items():
        c, c_ref = _c(dt), _c(ref[u])
        err = max(err, abs(float(np.median(c) - np.median(c_ref))) / float(np.std(c_ref)))
        for v in ("C", "log_identified", "sigma_obs"):
            a, b = dt["posterior"][v].values, ref[u]["posterior"][v].values
            rel = max(rel, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))))
    return err, rel


def _same(err: float, rel: float) -> str:
    if rel == 0:
        return "bit-identical (error 0)"
    return f"differ by round-off: max rel. |d draw| {rel:.1g}, max |d median C| {err:.2g} sd"


def _lockstep(results: dict, width: int) -> str:
    """Leapfrog steps per draw: the units' mean, and the mean over the batches of the
    per-(chain, draw) maximum over a batch's units (what a vmapped tree build pays: it
    runs until the longest trajectory of the batch ends)."""
    steps = [r["sample_stats"]["n_steps"].values for r in results.values()]
    if not steps or any(s.shape != steps[0].shape for s in steps):
        return ""
    steps = np.stack(steps)  # unit, chain, draw
    lock = np.mean([steps[i : i + width].max(axis=0).mean() for i in range(0, len(steps), width)])
    return (
        f"; leapfrog steps per draw {steps.mean():.1f} per unit, {lock:.1f} per batch in "
        f"lockstep (the batch runs until its longest trajectory ends: {lock / steps.mean():.2f}x)"
    )


def _gates(results: dict) -> str:
    """ "k/n units passed", and how many failed on which check (the gate's failure
    lines without their numbers)."""
    why: dict[str, int] = {}
    for dt in results.values():
        for f in json.loads(dt.attrs["gate"])["failures"]:
            key = re.split(r"[<>:(]", re.sub(r"\b[\d.]+\b", "", f))[0].strip()
            why[key] = why.get(key, 0) + 1
    n = len(results)
    passed = sum(json.loads(dt.attrs["gate"])["passed"] for dt in results.values())
    return f"{passed}/{n} units passed" + (
        " (failures: " + ", ".join(f"{k} x{v}" for k, v in sorted(why.items())) + ")" if why else ""
    )


def _check(results: dict) -> dict:
    bad = {u: r for u, r in results.items() if isinstance(r, BaseException)}
    if bad:
        u, e = next(iter(bad.items()))
        raise RuntimeError(f"fleet: {len(bad)} unit(s) did not calibrate, {u}: {e}")
    return results


def run(ctx) -> list[Row]:
    import lrfcal
    from lrfcal.inference.fleet import DEFAULT_BATCH, default_batch

    n_units, chains, draws, warmup = ctx.pick((4, 2, 60, 60), (16, 2, 500, 300), (64, 4, 500, 300))
    size = {"chains": chains, "draws": draws, "warmup": warmup, "seed": SEED, "progress": False}
    nuts = f"NUTS {chains}x{draws}+{warmup}"
    scene = lrfcal.load_scene(ctx.file(SCENE))
    priors = lrfcal.load_priors(ctx.file(PRIORS))
    units = fleet(ctx.file(DATA), n_units, seed=1)
    dflt, wide = default_batch(), min(DEFAULT_BATCH, n_units)
    warm = fleet(ctx.file(DATA), wide, seed=2)  # same bucket and batch width, other data

    def many(us, **kw):
        return _check(lrfcal.calibrate_many(scene, us, priors, **size, **kw))

    def serial(us):
        return {u: lrfcal.calibrate(scene, df, priors, **size) for u, df in us.items()}

    t_sw, _ = _timed(lambda: serial(dict(list(warm.items())[:1])))  # compiles calibrate's
    many(dict(list(warm.items())[:dflt]))  # the default batch's (on a CPU: calibrate's)
    t_d, res_d = _timed(lambda: many(units))
    t_s, res_s = _timed(lambda: serial(units))
    err, rel = _compare(res_d, res_s)
    ctx.note(
        f"fleet: {n_units} units of 25-32 rows, {nuts}: calibrate_many (default batch "
        f"{dflt}) {n_units / t_d:.2f} units/s, calibrate loop {n_units / t_s:.2f} units/s "
        f"({t_s / t_d:.2f}x); first calibrate (compiling) {t_sw:.1f} s"
    )
    ctx.note(
        "fleet: default batch vs serial posterior draws (C, log_identified, sigma_obs) "
        + _same(err, rel)
        + f"; gate: calibrate_many {_gates(res_d)}, serial {_gates(res_s)}"
    )
    common = {"knob": KNOB, "items": n_units, "error_metric": METRIC, "item": f"unit ({nuts})"}
    serial_ref = {
        "reference": "serial calibrate fit of the same unit, same seed",
        "baseline": "serial loop of lrfcal.calibrate per unit",
        "baseline_seconds_per_item": t_s / n_units,
        "series": "in-process",
    }
    rows = [
        Row(
            **common,
            **serial_ref,
            setting=f"calibrate_many, batch {dflt}",
            seconds_per_item=t_d / n_units,
            error=err,
            default=True,
        ),
        Row(
            **common,
            **serial_ref,
            setting="calibrate loop",
            seconds_per_item=t_s / n_units,
            error=0.0,
        ),
    ]
    if wide > dflt and ctx.size != "tiny":  # a vmapped batch (30 s to compile)
        t_cw, _ = _timed(lambda: many(warm, batch_size=wide))  # compiles the batch programs
        t_b, res_b = _timed(lambda: many(units, batch_size=wide))
        err_b, rel_b = _compare(res_b, res_s)
        ctx.note(
            f"fleet: calibrate_many, batch {wide} (vmapped): {n_units / t_b:.2f} units/s "
            f"({t_s / t_b:.2f}x the loop), first call (compiling) {t_cw:.1f} s; draws vs "
            "serial " + _same(err_b, rel_b) + _lockstep(res_b, wide)
        )
        rows.append(
            Row(
                **common,
                **serial_ref,
                setting=f"calibrate_many, batch {wide}",
                seconds_per_item=t_b / n_units,
                error=err_b,
            )
        )
    if ctx.size != "tiny":
        rows += _cluster_rows(ctx, common, units, warm, res_d, t_d, size, n_units)
    return rows


def _cluster_rows(ctx, common, units, warm, res_b, t_b, size, n_units) -> list[Row]:
    import distributed
    import jax

    import lrfcal

    scene_path, priors_path = str(ctx.file(SCENE)), str(ctx.file(PRIORS))
    scene, priors = lrfcal.load_scene(scene_path), lrfcal.load_priors(priors_path)
    x64 = jax.config.jax_enable_x64

    def warm_up(x64=x64):  # runs in each worker: its programs compiled
        import jax

        jax.config.update("jax_enable_x64", x64)
        import lrfcal

        s, p = lrfcal.load_scene(scene_path), lrfcal.load_priors(priors_path)
        lrfcal.calibrate_many(s, warm, p, **size)

    rows = []
    for n in (1, 2):
        t0 = time.perf_counter()
        cluster = distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0"
        )
        client = distributed.Client(cluster)
        t_start = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            client.run(warm_up)
            t_warm = time.perf_counter() - t0
            t0 = time.perf_counter()
            res = _check(lrfcal.calibrate_many(scene, units, priors, client=client, **size))
            t = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
        err, rel = _compare(res, res_b)
        ctx.note(
            f"fleet: {n} worker(s): {n_units / t:.2f} units/s ({t_b / t:.2f}x in-process), "
            f"cluster start {t_start:.1f} s, worker warm-up {t_warm:.1f} s; draws "
            + _same(err, rel)
            + f"; gate {_gates(res)}"
        )
        rows.append(
            Row(
                **common,
                setting=f"{n} worker{'s' if n > 1 else ''}",
                seconds_per_item=t / n_units,
                error=err,
                reference="in-process calibrate_many fit of the same unit, same seed",
                baseline="in-process calibrate_many (default batch)",
                baseline_seconds_per_item=t_b / n_units,
                series="workers",
            )
        )
    rows.append(
        Row(
            **common,
            setting="in-process",
            seconds_per_item=t_b / n_units,
            error=0.0,
            reference="in-process calibrate_many fit of the same unit, same seed",
            baseline="in-process calibrate_many (default batch)",
            baseline_seconds_per_item=t_b / n_units,
            series="workers",
            default=True,
        )
    )
    return rows
