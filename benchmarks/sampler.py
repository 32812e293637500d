"""Sampler: NUTS and emcee on reference problem (a), against a plain numpyro + optimistix
NUTS peer and plain emcee + NumPy + brentq; and (quick and full sizes) NUTS on a trials
set, 27 point rows at (a)'s three conditions × three plate radii
(``benchmarks._problem.trials_rows``, under (a)'s priors), and on reference problem (c)
(7 trial rows, its priors), each against its plain numpyro peer on the same rows
(``benchmarks.reference.NumpyroPeer`` with per-row radii; ``NumpyroTrialsPeer``, no
root) (series ``..., trials set (27 rows)`` and ``..., reference (c)``).

Time per item = wall seconds of a warm ``lrfcal.calibrate`` call (the second call: the
first pays compilation, reported as a note; ``--tiny`` times the first; NUTS: the median
of :data:`REPEATS` such calls, the same seed) per effective sample (min bulk ESS over
C, ρ, α, cos φ, sigma_obs). Error = max over log(C·ρ·cos φ) and each α of
|Δquantile|/sd at 5/50/95 % against a reference NUTS run.

Baseline of the NUTS row: :class:`benchmarks.reference.NumpyroPeer`, the model
a numpyro user would write (same priors, likelihood and data; the R_max root by
``optimistix.root_find`` with a ``custom_jvp``; the whole run in one ``jax.jit``), with
numpyro's defaults, at lrfcal's sizes, in this process, timed warm (the same call with
another key first; the median of :data:`REPEATS` calls with one key). Its four
settings, diagonal / dense mass matrix × chains in sequence (``lax.map``) / side by side
(``vmap``), are rows of their own (series ``baseline: ...``; ``--tiny`` runs the
diagonal, sequential one); the best (least s per effective
sample) is the baseline. A note splits each ratio into its factors: with K chains, W
warmup and D draws per chain, ESS/s = e / (n·c) · D/(W + D), where n is leapfrog steps
per draw (after warmup), c = wall / (K·(W + D)·n) seconds per step (one gradient,
warmup counted at the post-warmup tree size, so that the identity is exact) and e = ESS /
(K·D) effective samples per draw; at equal sizes the speed-up is (e/e')·(n'/n)·(c'/c).

Baseline of the emcee row: emcee with lrfcal's walkers and moves (DE 0.8, DE-snooker
0.2) on a NumPy/``math`` posterior with one ``brentq`` per row per step
(:class:`benchmarks.reference.NumpyPosterior`). Same chain dynamics on the same target
give the same autocorrelation per step, so its seconds per effective sample are its
seconds per step times lrfcal-emcee's steps per effective sample.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from . import _problem
from .reference import NumpyPosterior, NumpyroPeer, NumpyroTrialsPeer
from .schema import Row

KNOB = "sampler"
TITLE = "lrfcal.calibrate on reference problems (a) and (c) and a trials set: NUTS and emcee"
ORDER = 60
#: The NUTS row's baseline; its own rows are the series ``baseline: PEER`` (the figure
#: draws them as points, not as a line).
PEER = "numpyro + optimistix peer"


def run(ctx) -> list[Row]:
    size = _problem.nuts_size(ctx)
    e_draws, e_warm = ctx.pick((150, 100), (600, 300), (2000, 500))
    base_steps = ctx.pick(3, 15, 100)
    ref, ref_text = _problem.reference(ctx)
    cold = _problem.calibrate(ctx, "nuts", sampler="nuts", seed=0, **size)
    warm = _problem.calibrate(ctx, "nuts warm", sampler="nuts", seed=1, **size)
    warm = dict(warm, wall=_median_warm_wall(ctx, size, warm["wall"]))
    ctx.note(
        f"sampler: the first NUTS call took {cold['wall']:.1f} s wall, the second "
        f"{warm['wall']:.1f} s ({warm['sampling']:.1f} s sampling): compilation is the rest"
    )
    emc = _problem.warm(ctx, "emcee", sampler="emcee", seed=1, draws=e_draws, warmup=e_warm)
    # Baseline: the same emcee on the NumPy posterior, from lrfcal's posterior draws.
    npost = NumpyPosterior(
        ctx.file(_problem.SCENE), ctx.file(_problem.DATA), ctx.file(_problem.PRIORS)
    )
    theta, n_draws = _points(cold["draws"])
    walkers = emc["draws"]["C"].shape[0]
    pick = np.random.default_rng(3).choice(n_draws, walkers, replace=False)
    p0 = np.array([npost.unconstrain(*theta(i)) for i in pick])
    t0 = time.perf_counter()
    npost.run_emcee(p0, base_steps, seed=0)
    t_step = (time.perf_counter() - t0) / base_steps
    steps_per_ess = e_draws / emc["ess"]
    t_base = t_step * steps_per_ess
    ctx.note(
        f"sampler: baseline {1 / t_step:.1f} steps/s ({walkers} walkers x {npost.y.size} "
        f"brentq each); {npost.failures} steps outside the bracket"
    )
    _check_numpy_likelihood(ctx, "sampler", cold["dt"], npost, theta, pick[:5])

    c, dr, w = size["chains"], size["draws"], size["warmup"]
    peers = _peers(
        ctx,
        size,
        ref,
        NumpyroPeer(ctx.file(_problem.SCENE), ctx.file(_problem.DATA), ctx.file(_problem.PRIORS)),
    )
    best = min(peers, key=lambda p: p["wall"] / p["ess"])
    rows = []
    for name, setting, run, default, base, t_b in (
        ("NUTS", f"{c}x{dr}+{w}", warm, True, PEER, best["wall"] / best["ess"]),
        (
            "emcee",
            f"{walkers} walkers x {e_draws}+{e_warm}",
            emc,
            False,
            "emcee + NumPy + brentq, same walkers and moves",
            t_base,
        ),
    ):
        rows.append(
            Row(
                knob=KNOB,
                setting=setting,
                seconds_per_item=run["wall"] / run["ess"],
                items=int(round(run["ess"])),
                error=_problem.max_shift(_problem.columns(run["draws"]), ref),
                error_metric="max |Δquantile|/sd (5/50/95 %)",
                reference=ref_text,
                baseline=base,
                baseline_seconds_per_item=t_b,
                series=f"calibrate(sampler={name.lower()!r})",
                default=default,
                item="effective sample",
            )
        )
    rows += _peer_rows(peers, ref_text, "")
    _factor_notes(ctx, "sampler", size, warm, peers, best)
    _check_peer_likelihood(ctx, "sampler", peers[0]["peer"], npost, theta, pick[:5])
    if ctx.size != "tiny":
        rows += _trials(ctx, size)
    ess = rows[0].items
    ctx.note(
        f"sampler: Monte-Carlo sd of a median at ESS {ess}: about "
        f"{1.25 / math.sqrt(max(ess, 1)):.3f} sd; shifts below ~3x that are noise"
    )
    return rows


def _points(draws: dict):
    """(theta(i) -> (C, ρ, cos φ, α array, sigma_obs) of flat draw i, number of draws)."""
    d = {k: np.asarray(v) for k, v in draws.items()}
    flat = {k: v.reshape(v.shape[0] * v.shape[1], -1) for k, v in d.items()}

    def theta(i):
        return (
            flat["C"][i, 0],
            flat["rho"][i, 0],
            flat["cos_phi"][i, 0],
            flat["alpha_per_km"][i],
            flat["sigma_obs"][i, 0],
        )

    return theta, flat["C"].shape[0]


def _check_numpy_likelihood(ctx, tag: str, dt, npost, theta, pick) -> None:
    """Note the NumPy reference's log-likelihood against lrfcal's at draws ``pick``
    (``npost.log_lik_rows(*theta(i))``: a ``NumpyPosterior`` or a ``TrialRows``)."""
    try:  # the two implementations of one likelihood agree (the tests check it too)
        ll = dt["log_likelihood"].to_dataset()
        ll = np.asarray(next(iter(ll.data_vars.values())).values)
        ll = ll.reshape(ll.shape[0] * ll.shape[1], -1)  # (chain·draw, row)
        diff = max(float(np.max(np.abs(npost.log_lik_rows(*theta(i)) - ll[i]))) for i in pick)
        n = len(pick)
        ctx.note(f"{tag}: NumPy log-likelihood vs lrfcal's at {n} draws: max |Δ| {diff:.1e}")
    except (KeyError, StopIteration, ValueError) as e:
        ctx.note(f"{tag}: no log_likelihood group to cross-check ({e})")


def _check_peer_likelihood(ctx, tag: str, peer, npost, theta, pick) -> None:
    """Note the peer's log-likelihood against the NumPy reference's at draws ``pick``."""
    try:  # the peer's likelihood is the NumPy one (tests/test_peer.py checks it too)
        diff = max(
            float(np.max(np.abs(peer.log_lik_rows(*theta(i)) - npost.log_lik_rows(*theta(i)))))
            for i in pick
        )
        n = len(pick)
        ctx.note(f"{tag}: peer log-likelihood vs NumPy brentq at {n} draws: max |Δ| {diff:.1e}")
    except ValueError as e:
        ctx.note(f"{tag}: peer log-likelihood not cross-checked ({e})")


def _trials(ctx, size: dict) -> list[Row]:
    """NUTS on the trials set (``benchmarks._problem.trials_rows``: 27 point rows, problem
    (a)'s three conditions × three plate radii, under (a)'s priors) and on reference
    problem (c) (7 trial rows, its priors): lrfcal's warm call against every setting of
    the peer on the same rows, the best as the baseline. Error: against lrfcal's own
    first run (seed 0, the same size)."""
    path = _problem.trials_csv(ctx)
    peer = NumpyroPeer(ctx.file(_problem.SCENE), path, ctx.file(_problem.PRIORS))
    what = "trials set (27 rows)"
    rows, cold = _versus_peer(ctx, size, what, peer, path, None)
    npost = NumpyPosterior(ctx.file(_problem.SCENE), path, ctx.file(_problem.PRIORS))
    theta, n_draws = _points(cold["draws"])
    pick = np.random.default_rng(3).choice(n_draws, 5, replace=False)
    _check_numpy_likelihood(ctx, f"sampler, {what}", cold["dt"], npost, theta, pick)
    _check_peer_likelihood(ctx, f"sampler, {what}", peer, npost, theta, pick)

    data_c, priors_c = ctx.file(_problem.DATA_C), ctx.file(_problem.PRIORS_C)
    peer_c = NumpyroTrialsPeer(ctx.file(_problem.SCENE), data_c, priors_c)
    rows_c, cold = _versus_peer(ctx, size, "reference (c)", peer_c, data_c, priors_c)
    post = {k: np.ravel(cold["draws"][k]) for k in ("C", "rho", "cos_phi")}

    def theta_c(i):
        return post["C"][i], post["rho"][i], post["cos_phi"][i]

    _check_numpy_likelihood(ctx, "sampler, reference (c)", cold["dt"], peer_c.ref, theta_c, pick)
    _check_peer_likelihood(ctx, "sampler, reference (c)", peer_c, peer_c.ref, theta_c, pick)
    return rows + rows_c


def _peer_rows(peers: list[dict], ref_text: str, what: str) -> list[Row]:
    """One row per peer setting (series ``baseline: PEER``, then ``, what`` if given)."""
    return [
        Row(
            knob=KNOB,
            setting=f"{what} {p['setting']}".strip(),
            seconds_per_item=p["wall"] / p["ess"],
            items=int(round(p["ess"])),
            error=p["error"],
            error_metric="max |Δquantile|/sd (5/50/95 %)",
            reference=ref_text,
            series=f"baseline: {PEER}, {what}" if what else f"baseline: {PEER}",
            item="effective sample",
        )
        for p in peers
    ]


def _versus_peer(ctx, size: dict, what: str, peer, data, priors) -> tuple[list[Row], dict]:
    """lrfcal's warm NUTS call on the observations ``data`` (priors ``priors``) against
    every setting of ``peer`` on the same rows (rows and notes labelled ``what``); the
    rows and lrfcal's first run (seed 0, the error's reference)."""
    tag = f"sampler, {what}"
    cold = _problem.calibrate(
        ctx, f"nuts ({what})", data=data, priors=priors, sampler="nuts", seed=0, **size
    )
    warm = _problem.calibrate(
        ctx, f"nuts warm ({what})", data=data, priors=priors, sampler="nuts", seed=1, **size
    )
    warm = dict(warm, wall=_median_warm_wall(ctx, size, warm["wall"], data, priors))
    ref = _problem.columns(cold["draws"])
    c, dr, w = size["chains"], size["draws"], size["warmup"]
    ref_text = f"NUTS {c}x{dr}+{w} (seed 0) on {what}"
    peers = _peers(ctx, size, ref, peer)
    best = min(peers, key=lambda p: p["wall"] / p["ess"])
    rows = [
        Row(
            knob=KNOB,
            setting=f"{what} {c}x{dr}+{w}",
            seconds_per_item=warm["wall"] / warm["ess"],
            items=int(round(warm["ess"])),
            error=_problem.max_shift(_problem.columns(warm["draws"]), ref),
            error_metric="max |Δquantile|/sd (5/50/95 %)",
            reference=ref_text,
            baseline=PEER,
            baseline_seconds_per_item=best["wall"] / best["ess"],
            series=f"calibrate(sampler='nuts'), {what}",
            item="effective sample",
        )
    ]
    rows += _peer_rows(peers, ref_text, what)
    _factor_notes(ctx, tag, size, warm, peers, best)
    return rows, cold


#: Warm calls timed per NUTS setting (lrfcal's and the peer's; the same seed each time, so
#: the same draws): the median wall is reported. Tiny: one call.
REPEATS = 3


def _median_warm_wall(ctx, size: dict, first: float, data=None, priors=None) -> float:
    """The median wall of ``REPEATS`` warm lrfcal NUTS calls (seed 1), ``first`` one of them
    (on problem (a), or on other observations and priors: ``_problem.inputs``)."""
    import lrfcal

    if ctx.size == "tiny":
        return first
    scene, obs, priors = _problem.inputs(ctx, data, priors)
    walls = [first]
    for _ in range(REPEATS - 1):
        t0 = time.perf_counter()
        lrfcal.calibrate(scene, obs, priors, progress=False, sampler="nuts", seed=1, **size)
        walls.append(time.perf_counter() - t0)
    print(
        f"  nuts warm, {REPEATS} calls: " + ", ".join(f"{t:.2f}" for t in walls) + " s", flush=True
    )
    return float(np.median(walls))


#: The peer's settings: (dense mass matrix, chain method); tiny runs the first only.
PEER_SETTINGS = (
    (False, "sequential"),
    (False, "vectorized"),
    (True, "sequential"),
    (True, "vectorized"),
)


def _peers(ctx, size: dict, ref: dict, peer) -> list[dict]:
    """Each setting of the numpyro peer ``peer`` at lrfcal's sizes: the median wall of warm
    runs (key 1, after key 0 compiled it), with its ESS, steps and error."""
    import jax

    c, dr, w = size["chains"], size["draws"], size["warmup"]
    out = []
    for dense, method in PEER_SETTINGS[: ctx.pick(1, 4, 4)]:
        prog = peer.program(chains=c, warmup=w, draws=dr, dense_mass=dense, chain_method=method)
        label = f"{'dense' if dense else 'diag'} {method}"
        t0 = time.perf_counter()
        jax.block_until_ready(prog(jax.random.PRNGKey(0)))
        cold = time.perf_counter() - t0
        walls = []
        for _ in range(ctx.pick(1, REPEATS, REPEATS)):
            t0 = time.perf_counter()
            res = jax.block_until_ready(prog(jax.random.PRNGKey(1)))
            walls.append(time.perf_counter() - t0)
        wall = float(np.median(walls))
        shown = ", ".join(f"{t:.2f}" for t in walls)
        print(f"  peer {label}: {cold:.1f} s cold, warm {shown} s", flush=True)
        draws = {k: np.asarray(v) for k, v in res[0].items()}
        steps = np.asarray(res[1])
        out.append(
            {
                "peer": peer,
                "label": label,
                "setting": f"{label} {c}x{dr}+{w}",
                "wall": wall,
                "cold": cold,
                "ess": _problem.min_ess(draws, "nuts"),
                "steps_per_draw": float(np.mean(steps[:, w:])),
                "all_steps": int(np.sum(steps)),
                "divergences": int(np.sum(np.asarray(res[2]))),
                "error": _problem.max_shift(_problem.columns(draws), ref),
            }
        )
    return out


def _factors(wall: float, ess: float, n: float, size: dict) -> tuple[float, float, float]:
    """(steps per draw n, seconds per step c, ESS per draw e): ESS/s = e/(n·c)·D/(W+D)."""
    c, dr, w = size["chains"], size["draws"], size["warmup"]
    return n, wall / (c * (w + dr) * n), ess / (c * dr)


def _factor_notes(ctx, tag: str, size: dict, warm: dict, peers: list[dict], best: dict) -> None:
    """Where the NUTS speed-up over each peer setting comes from (the module docstring);
    each note starts with ``tag``."""
    stats = warm["dt"]["sample_stats"].to_dataset()
    n_l = float(np.mean(np.asarray(stats["n_steps"].values)))
    n_l, c_l, e_l = _factors(warm["wall"], warm["ess"], n_l, size)
    try:
        n_dev = json.loads(warm["dt"].attrs["sampler_settings"])["chain_devices"]
    except (KeyError, TypeError, ValueError):
        n_dev = "?"
    ctx.note(
        f"{tag}: lrfcal NUTS: {warm['ess'] / warm['wall']:.0f} ESS/s = ESS/draw {e_l:.3f} / "
        f"({n_l:.1f} steps/draw x {1e6 * c_l:.1f} us/step) x D/(W+D); the wall "
        f"{warm['wall']:.2f} s holds {warm['sampling']:.2f} s sampling (MAP start included; "
        f"{1e6 * c_l * warm['sampling'] / warm['wall']:.1f} us/step), the rest is building "
        f"the posterior tree; its chains are split over "
        f"{n_dev} host device(s) (the peer's run on one)"
    )
    for p in peers:
        n_p, c_p, e_p = _factors(p["wall"], p["ess"], p["steps_per_draw"], size)
        best_tag = " (best: the baseline)" if p is best else ""
        speedup = (p["wall"] / p["ess"]) / (warm["wall"] / warm["ess"])
        ctx.note(
            f"{tag}: peer {p['label']}{best_tag}: {p['ess'] / p['wall']:.0f} ESS/s = ESS/draw "
            f"{e_p:.3f} / ({n_p:.1f} steps/draw x {1e6 * c_p:.1f} us/step); "
            f"{1e6 * p['wall'] / p['all_steps']:.1f} us per step counting warmup's own "
            f"trees; {p['divergences']} divergences; compiled in {p['cold']:.1f} s. "
            f"lrfcal / peer = {e_l / e_p:.2f} (ESS/draw) x {n_p / n_l:.2f} (steps/draw) x "
            f"{c_p / c_l:.2f} (s/step) = {speedup:.2f}"
        )
