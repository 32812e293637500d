"""Reference problem (a) for the sampler, likelihood and posterior-draws knobs: its
files, one timed ``lrfcal.calibrate`` call, and the accuracy measures, through the
public API only (``calibrate`` returns an arviz DataTree)."""

from __future__ import annotations

import math
import time

import numpy as np

SCENE = "models/kruapech2010.toml"
DATA = "data/ref_a_kruapech_visibility.csv"
PRIORS = "models/kruapech2010_priors.toml"
QUANTILES = (0.05, 0.5, 0.95)
#: Sites whose ESS the gate checks (those present in the posterior).
SITES = ("C", "rho", "alpha_per_km", "cos_phi", "sigma_obs")


#: The plate radii [m] of the trials set's rows (the NATO plate of problem (a) is 1.15 m).
TRIAL_RADII = (0.6, 1.15, 2.0)
#: The trials set's seed (``lrfcal.simulate``).
TRIALS_SEED = 100


def trials_rows(seed: int = TRIALS_SEED) -> list[dict]:
    """A trials set of 27 point rows: reference problem (a)'s three conditions (its true
    α) × :data:`TRIAL_RADII` (column ``target.radius_m``) × 3 rows, simulated with
    ``lrfcal.simulate`` at seed ``seed`` from (a)'s true values; fitted under (a)'s
    priors."""
    from lrfcal.examples import load
    from lrfcal.inference.simulate import simulate
    from lrfcal.scene.scene import with_params

    ex = load("ref_a")
    truth = {k: ex.truth[k] for k in ("C", "rho", "cos_phi")}
    rows = []
    for radius in TRIAL_RADII:
        drawn, _ = simulate(
            with_params(ex.scene, **{"target.radius_m": radius}),
            3,
            seed=seed,
            sigma_obs=float(ex.truth["sigma_obs"]),
            conditions=list(ex.truth["alpha_per_km"].items()),
            truth=truth,
        )
        rows += [dict(r, **{"target.radius_m": radius}) for r in drawn]
    return rows


def trials_csv(ctx):
    """The trials set (:func:`trials_rows`) as a CSV in a folder of this run (cached)."""
    import tempfile
    from pathlib import Path

    from lrfcal.inference.simulate import write_csv_atomic

    if "trials_csv" not in ctx.cache:
        folder = Path(tempfile.mkdtemp(prefix="lrfcal-bench-trials-"))
        path = folder / "trials.csv"
        write_csv_atomic(trials_rows(), path)
        ctx.cache["trials_csv"] = path
    return ctx.cache["trials_csv"]


#: Reference problem (c): trial rows of the same scene, and their priors (α fixed).
DATA_C = "data/ref_c_kruapech_trials.csv"
PRIORS_C = "models/kruapech2010_trials_priors.toml"


def inputs(ctx, data=None, priors=None):
    """(scene, observations, priors) of problem (a), or of its scene with the observations
    of the CSV ``data`` (the trials set; (c)'s rows) and the priors TOML ``priors``."""
    import lrfcal

    data = data if data is not None else ctx.file(DATA)
    priors = priors if priors is not None else ctx.file(PRIORS)
    key = ("inputs", str(data), str(priors))
    if key not in ctx.cache:
        ctx.cache[key] = (
            lrfcal.load_scene(ctx.file(SCENE)),
            lrfcal.load_observations(data),
            lrfcal.load_priors(priors),
        )
    return ctx.cache[key]


def calibrate(ctx, label: str, data=None, priors=None, **kw) -> dict:
    """One timed ``lrfcal.calibrate`` call on problem (a) (or on other observations and
    priors, :func:`inputs`); cached by its arguments."""
    import lrfcal

    kw = {"sampler": "nuts", "likelihood": "range"} | kw
    key = ("calibrate", str(data), str(priors), tuple(sorted(kw.items())))
    if key in ctx.cache:
        return ctx.cache[key]
    scene, obs, priors = inputs(ctx, data, priors)
    t0 = time.perf_counter()
    dt = lrfcal.calibrate(scene, obs, priors, progress=False, **kw)
    wall = time.perf_counter() - t0
    args = ", ".join(f"{k}={v!r}" for k, v in kw.items())
    print(f"  {label}: calibrate({args}) {wall:.1f} s", flush=True)
    post = dt["posterior"].to_dataset()
    draws = {k: np.asarray(post[k].values) for k in post.data_vars}
    run = {
        "dt": dt,
        "wall": wall,
        "sampling": float(dt.attrs.get("sampling_seconds", math.nan)),
        "draws": draws,
        "ess": min_ess(draws, kw.get("sampler", "nuts")),
    }
    ctx.cache[key] = run
    return run


def min_ess(draws: dict, sampler: str) -> float:
    """Min bulk ESS over the gate's sites: arviz (rank-normalised) for NUTS; for emcee
    N·walkers/τ with emcee's integrated autocorrelation time (walkers are not
    independent chains)."""
    xs = [np.asarray(draws[k]) for k in SITES if k in draws]
    xs = [x.reshape(x.shape[:2] + (-1,)) for x in xs]
    if sampler == "emcee":
        import emcee

        x = np.concatenate(xs, axis=-1)  # (walker, step, dim)
        tau = emcee.autocorr.integrated_time(np.swapaxes(x, 0, 1), tol=0, quiet=True)
        return float(x.shape[0] * x.shape[1] / np.max(tau))
    import arviz as az

    return min(float(np.nanmin(az.ess(x, method="bulk"))) for x in xs)


def columns(draws: dict) -> dict[str, np.ndarray]:
    """Flat draws of what range data identify: log(C·ρ·cos φ) and each α."""
    flat = {k: np.asarray(v).reshape(np.shape(v)[0] * np.shape(v)[1], -1) for k, v in draws.items()}
    out = {"log(C·rho·cos_phi)": np.log(flat["C"] * flat["rho"] * flat["cos_phi"])[:, 0]}
    for j in range(flat["alpha_per_km"].shape[1] if "alpha_per_km" in flat else 0):
        out[f"alpha_per_km[{j}]"] = flat["alpha_per_km"][:, j]
    return out


def max_shift(cols: dict, ref: dict) -> float:
    """max over parameters and the 5/50/95 % quantiles of |Δquantile| / sd(reference)."""
    out = 0.0
    for name, x_ref in ref.items():
        sd = float(np.std(x_ref))
        for q in QUANTILES:
            d = abs(float(np.quantile(cols[name], q)) - float(np.quantile(x_ref, q))) / sd
            out = max(out, d)
    return out


def nuts_size(ctx) -> dict:
    chains, draws, warmup = ctx.pick((2, 100, 100), (2, 300, 300), (4, 1000, 500))
    return {"chains": chains, "draws": draws, "warmup": warmup}


def warm(ctx, label: str, **kw) -> dict:
    """A warm call (the same call with seed 0 first, so compilation is excluded);
    tiny runs (the tests) skip the first call and time the cold one."""
    if ctx.size != "tiny":
        calibrate(ctx, f"{label} (compiles)", **(kw | {"seed": 0}))
    return calibrate(ctx, label, **kw)


def reference(ctx) -> tuple[dict, str]:
    """The NUTS run every sampler row is compared with. Full: 4x4000, seed 2. Tiny and
    quick: the rows' own size, seed 0 (so the error is Monte-Carlo noise at that size)."""
    if ctx.size == "full":
        size, seed = {"chains": 4, "draws": 4000, "warmup": 1000}, 2
    else:
        size, seed = nuts_size(ctx), 0
    run = calibrate(ctx, "reference", sampler="nuts", seed=seed, **size)
    return columns(run["draws"]), "NUTS {chains}x{draws} (seed {seed})".format(**size, seed=seed)
