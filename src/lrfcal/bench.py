"""``lrfcal bench``: accuracy-versus-time tables for every numerical knob of lrfcal.

Each section is one function and one knob (or one comparison):

1. ``forward``         log G throughput, against plain NumPy and a bare jitted kernel;
2. ``newton_steps``    the unified root solver's fixed step count, against SciPy's
                       vectorised Newton and a ``brentq`` loop;
3. ``ellipse_nodes``   quadrature nodes of the Gaussian-beam fraction on an elliptical
                       projection (and the equal-area circle);
4. ``fading_nodes``    quadrature nodes of the fading average in P_d;
5. ``sampler`` and ``likelihood``  reference problem (a): NUTS (cold and warm), emcee,
                       MAP/Laplace, a plain emcee + NumPy + ``brentq`` baseline, and the
                       range-versus-signal likelihood;
6. ``posterior_draws`` Monte-Carlo error of forecast R_max quantiles against the number
                       of posterior draws.

Rules every section follows: warm up first (compile outside the timed region), time
with :func:`time.perf_counter` around :func:`jax.block_until_ready`, report the median
of several repeats, print *ratios* against a baseline run in the same process, and print
the accuracy next to the time. Each knob writes ``<knob>.csv`` into the output folder
(atomically: a temporary file, then :func:`os.replace`) and, where the knob trades time
for accuracy, ``<knob>_pareto.png`` (time against error, log-log).

A failing section prints its traceback and the run goes on; at the end
:class:`BenchError` is raised naming the failed sections, so the command exits non-zero.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import datetime
import functools
import json
import math
import os
import statistics
import time
import tomllib
import traceback
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lrfcal._io import atomic_write, bundled_file

__all__ = ["run_bench", "BenchError"]


class BenchError(RuntimeError):
    """One or more benchmark sections failed (their tracebacks were printed)."""


# --------------------------------------------------------------------------------------
# Helpers: files, timing, tables, plots.
# --------------------------------------------------------------------------------------
_repo_file = bundled_file


def _median_time(
    fn: Callable[[], Any], repeats: int = 5, warmup: int = 1, budget_s: float = 4.0
) -> float:
    """Median wall time [s] of one ``fn()`` call over ``repeats`` repeats, after ``warmup``.

    Every call is followed by :func:`jax.block_until_ready` on its result, so JAX's
    asynchronous dispatch cannot hide work outside the timed region. A repeat runs
    ``fn`` enough times to last about 20 ms (timer and dispatch noise), and the number
    of repeats drops (to 3 at least) when they would take longer than ``budget_s``.
    """
    import jax

    for _ in range(max(warmup, 1)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        one = time.perf_counter() - t0
    number = max(1, math.ceil(0.02 / max(one, 1e-9)))
    repeats = max(3, min(repeats, int(budget_s / max(one * number, 1e-9))))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            jax.block_until_ready(fn())
        times.append((time.perf_counter() - t0) / number)
    return statistics.median(times)


_atomic_write = atomic_write  # one writer for the package (lrfcal._io)


def _write_csv(out: Path, knob: str, rows: Sequence[dict]) -> Path:
    """``<out>/<knob>.csv`` from a list of dicts (union of keys, first-seen order)."""
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: _csv_cell(r.get(k, "")) for k in cols})

    return _atomic_write(out / f"{knob}.csv", write)


def _csv_cell(v):
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, np.integer | np.bool_):
        return v.item()
    return v


def _fmt(v, spec: str) -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    return format(v, spec)


def _print_table(knob: str, title: str, columns: Sequence[tuple[str, str, str]], rows) -> None:
    """One table: a header line naming the knob, column heads, then one line per row.

    ``columns`` are (key, heading, format spec); the width is the wider of the heading
    and the widest cell.
    """
    cells = [[_fmt(r.get(k), spec) for k, _, spec in columns] for r in rows]
    widths = [max([len(h)] + [len(c[i]) for c in cells]) for i, (_, h, _) in enumerate(columns)]
    print(f"\n== [{knob}] {title}")
    print("  ".join(h.rjust(w) for (_, h, _), w in zip(columns, widths)))
    print("  ".join("-" * w for w in widths))
    for c in cells:
        print("  ".join(x.rjust(w) for x, w in zip(c, widths)))


def _pareto(
    title: str,
    series: dict[str, tuple[Sequence[float], Sequence[float], Sequence[str]]],
    xlabel: str,
    ylabel: str,
    floor: float = 1e-17,
):
    """A log-log time-vs-error scatter (one line per series, points labelled).

    Errors of exactly 0 are drawn at ``floor`` (the plot says so). Returns the figure;
    the caller saves and closes it.
    """
    import matplotlib

    if matplotlib.get_backend().lower() != "agg":
        matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6), layout="constrained")
    floored = False
    for name, (xs, ys, labels) in series.items():
        xs = np.asarray(xs, float)
        ys = np.asarray(ys, float)
        floored |= bool(np.any(ys <= 0))
        ys = np.where(ys > 0, ys, floor)
        ax.plot(xs, ys, "o-", label=name)
        for x, y, lab in zip(xs, ys, labels):
            ax.annotate(lab, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xscale("log")
    ax.set_yscale("log")
    # Plain tick labels: the default log formatter's mathtext costs seconds on first use.
    from matplotlib.ticker import FuncFormatter, NullFormatter

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        axis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel + (f" (0 drawn at {floor:g})" if floored else ""))
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _save_fig(fig, out: Path, knob: str) -> Path:
    import matplotlib.pyplot as plt

    try:
        return _atomic_write(
            out / f"{knob}_pareto.png", lambda tmp: fig.savefig(tmp, dpi=120, format="png")
        )
    finally:
        plt.close(fig)


@dataclasses.dataclass
class _Ctx:
    quick: bool
    out: Path
    written: list[Path] = dataclasses.field(default_factory=list)
    posterior: Any = None  # the reference-problem posterior (section 5), for section 6
    notes: list[str] = dataclasses.field(default_factory=list)

    def csv(self, knob: str, rows) -> None:
        self.written.append(_write_csv(self.out, knob, rows))

    def fig(self, fig, knob: str) -> None:
        self.written.append(_save_fig(fig, self.out, knob))


def _kruapech_doc() -> dict:
    return tomllib.loads(_repo_file("models/kruapech2010.toml").read_text(encoding="utf-8"))


def _floats(scene) -> dict[str, float]:
    return {k: float(np.asarray(v)) for k, v in scene.params.items() if np.ndim(v) == 0}


# --------------------------------------------------------------------------------------
# Independent NumPy / math versions of the two paper formulas (K(21), V(14)).
# --------------------------------------------------------------------------------------
def _np_log_gain_kruapech(p: dict, r: np.ndarray) -> np.ndarray:
    """K(21): G = C η_t η_r ρ cosφ (D²/8R²) (1 - exp(-2r_t²/(θR)²)) exp(-2σR)."""
    a = np.log(p["C"] * p["eta_tx"] * p["eta_rx"] * p["reflectance"] * p["cos_phi"]) + np.log(
        p["aperture_m"] ** 2 / 8.0
    )
    x = 2.0 * p["radius_m"] ** 2 / (p["divergence_rad"] * r) ** 2
    return a - 2.0 * np.log(r) + np.log(-np.expm1(-x)) - 2.0 * p["extinction_per_m"] * r


def _np_log_gain_voxtel(p: dict, r: np.ndarray) -> np.ndarray:
    """V(14): G = η_t η_r ρ cosφ (D²/4R²) min(1, A cosφ/(π(θR)²)) exp(-2σR), C = 1."""
    cos = p["cos_phi"]
    a = np.log(p["C"] * p["eta_tx"] * p["eta_rx"] * p["reflectance"] * cos) + np.log(
        p["aperture_m"] ** 2 / 4.0
    )
    area = p["width_m"] * p["height_m"] * cos
    frac = np.minimum(1.0, area / (math.pi * (p["divergence_rad"] * r) ** 2))
    return a - 2.0 * np.log(r) + np.log(frac) - 2.0 * p["extinction_per_m"] * r


class _KruapechRoot:
    """h(u) = log G(e^u) - log(S_th/S_tx) for the Kruapech scene, in NumPy and in math.

    Vectorised over C, ρ, cos φ, σ [1/m]; everything else from the scene file.
    """

    def __init__(self, p: dict):
        self.k = math.log(p["eta_tx"] * p["eta_rx"]) + math.log(p["aperture_m"] ** 2 / 8.0)
        self.l_req = math.log(p["min_signal"]) - math.log(p["tx_signal"])
        self.x0 = 2.0 * p["radius_m"] ** 2 / p["divergence_rad"] ** 2  # x = x0 e^{-2u}

    def a(self, c, rho, cphi):
        return np.log(c * rho * cphi) + self.k

    def h(self, u, a, sigma):
        x = self.x0 * np.exp(-2.0 * u)
        return a - 2.0 * u + np.log(-np.expm1(-x)) - 2.0 * sigma * np.exp(u) - self.l_req

    def dh(self, u, a, sigma):
        x = self.x0 * np.exp(-2.0 * u)
        return -2.0 - 2.0 * x / np.expm1(x) - 2.0 * sigma * np.exp(u)

    def h_scalar(self, u, a, sigma):
        x = self.x0 * math.exp(-2.0 * u)
        return a - 2.0 * u + math.log(-math.expm1(-x)) - 2.0 * sigma * math.exp(u) - self.l_req

    def start(self, a, sigma):
        """The closed-form upper bound min(u_UF, u_OF) (Lambert W), as lrfcal uses."""
        from scipy.special import lambertw

        u_uf0 = 0.5 * (a - self.l_req)
        u_uf = u_uf0 - lambertw(sigma * np.exp(u_uf0)).real
        u_of0 = 0.25 * (a + math.log(self.x0) - self.l_req)
        u_of = u_of0 - lambertw(0.5 * sigma * np.exp(u_of0)).real
        return np.minimum(u_uf, u_of)

    def h_mp(self, u, a, sigma):
        import mpmath as mp

        x = mp.mpf(self.x0) * mp.exp(-2 * u)
        return a - 2 * u + mp.log(-mp.expm1(-x)) - 2 * sigma * mp.exp(u) - mp.mpf(self.l_req)


#: scipy's brentq refuses rtol below 4·eps (8.9e-16); the reference uses that floor.
_BRENTQ_RTOL_MIN = 4.0 * np.finfo(float).eps


def _brentq_log_range(root: _KruapechRoot, a: float, sigma: float, **tol) -> float:
    from scipy.optimize import brentq

    return brentq(root.h_scalar, math.log(1.0), math.log(1e7), args=(a, sigma), **tol)


# --------------------------------------------------------------------------------------
# 1. Forward model throughput.
# --------------------------------------------------------------------------------------
def bench_forward(ctx: _Ctx) -> None:
    import jax
    import jax.numpy as jnp

    import lrfcal

    n = 200_000 if ctx.quick else 1_000_000
    reps = 7
    r = np.geomspace(100.0, 20_000.0, n)
    rj = jnp.asarray(r)
    kernel = jax.jit(lambda x: jnp.log(x) + jnp.exp(-x))
    t_kernel = _median_time(lambda: kernel(rj), reps)
    log_gain = jax.jit(lrfcal.log_gain)
    rows = []
    for name, np_fn, formula in (
        ("kruapech2010", _np_log_gain_kruapech, "K(21)"),
        ("voxtel2018", _np_log_gain_voxtel, "V(14)"),
    ):
        scene = lrfcal.load_scene(_repo_file(f"models/{name}.toml"))
        p = _floats(scene)
        t_jax = _median_time(lambda s=scene: log_gain(s, rj), reps)
        t_np = _median_time(lambda p=p, f=np_fn: f(p, r), reps)
        err = float(np.max(np.abs(np.asarray(log_gain(scene, rj)) - np_fn(p, r))))
        rows.append(
            {
                "scene": name,
                "formula": formula,
                "n_ranges": n,
                "lrfcal_evals_per_s": n / t_jax,
                "numpy_evals_per_s": n / t_np,
                "kernel_evals_per_s": n / t_kernel,
                "ratio_vs_numpy": t_np / t_jax,
                "ratio_vs_kernel": t_kernel / t_jax,
                "target_vs_kernel": 0.4,
                "target_met": t_kernel / t_jax >= 0.4,
                "max_abs_dlogG": err,
            }
        )
    ctx.csv("forward", rows)
    _print_table(
        "forward",
        f"log_gain throughput on {n:.0e} ranges (jitted, float64; median of {reps}); "
        "kernel = jit(log(x) + exp(-x)); accuracy = max |Δ log G| vs the NumPy formula "
        "(= max rel. diff of G)",
        [
            ("scene", "scene", "s"),
            ("formula", "numpy", "s"),
            ("lrfcal_evals_per_s", "lrfcal eval/s", ".3g"),
            ("numpy_evals_per_s", "numpy eval/s", ".3g"),
            ("kernel_evals_per_s", "kernel eval/s", ".3g"),
            ("ratio_vs_numpy", "x numpy", ".2f"),
            ("ratio_vs_kernel", "x kernel", ".2f"),
            ("target_met", ">=0.4x kernel", ""),
            ("max_abs_dlogG", "max|dlogG|", ".1e"),
        ],
        rows,
    )


# --------------------------------------------------------------------------------------
# 2. Root solver: newton_steps.
# --------------------------------------------------------------------------------------
def bench_root(ctx: _Ctx) -> None:
    import jax
    import jax.numpy as jnp
    from scipy.optimize import newton

    import lrfcal
    from lrfcal.rmax import DEFAULT_NEWTON_STEPS, Status

    n = 2000 if ctx.quick else 10_000
    n_brentq = 200
    n_mp = 50
    reps = 15
    rng = np.random.default_rng(20240611)
    c = 10.0 ** rng.uniform(-2.0, 0.0, n)
    rho = rng.uniform(0.05, 0.6, n)
    alpha = 10.0 ** rng.uniform(-2.0, math.log10(3.0), n)  # per km
    cphi = rng.uniform(0.2, 1.0, n)
    sigma = alpha * 1e-3
    scene = lrfcal.load_scene(_repo_file("models/kruapech2010.toml"))
    root = _KruapechRoot(_floats(scene))
    a = root.a(c, rho, cphi)

    # Reference: brentq at (nearly) full float64 precision on every scene.
    t0 = time.perf_counter()
    u_ref = np.array(
        [
            _brentq_log_range(root, a[i], sigma[i], xtol=1e-14, rtol=_BRENTQ_RTOL_MIN, maxiter=200)
            for i in range(n)
        ]
    )
    t_ref = time.perf_counter() - t0
    r_ref = np.exp(u_ref)
    # ... checked against mpmath (30 digits) on a subset.
    mp_err = float("nan")
    try:
        import mpmath as mp

        mp.mp.dps = 30
        errs = []
        for i in range(n_mp):
            ai, si = mp.mpf(float(a[i])), mp.mpf(float(sigma[i]))
            u_mp = mp.findroot(
                lambda u, ai=ai, si=si: root.h_mp(u, ai, si), mp.mpf(float(u_ref[i]))
            )
            errs.append(abs(float(mp.exp(u_mp)) - r_ref[i]) / float(mp.exp(u_mp)))
        mp_err = max(errs)
    except ImportError:
        ctx.notes.append("newton_steps: mpmath not installed, brentq reference not cross-checked")

    def rel_err(r):
        return float(np.max(np.abs(np.asarray(r, np.float64) - r_ref) / r_ref))

    @functools.partial(jax.jit, static_argnames="steps")
    def solve(s, c, rho, alpha, cphi, steps):
        return lrfcal.max_range(
            lrfcal.with_params(s, C=c, rho=rho, alpha_per_km=alpha, cos_phi=cphi),
            newton_steps=steps,
        )

    args64 = tuple(jnp.asarray(x) for x in (c, rho, alpha, cphi))
    rows = []
    for steps in range(1, 9):
        t = _median_time(lambda steps=steps: solve(scene, *args64, steps=steps), reps)
        res = solve(scene, *args64, steps=steps)
        rows.append(
            {
                "method": "lrfcal.max_range",
                "dtype": "float64",
                "newton_steps": steps,
                "n": n,
                "seconds": t,
                "solves_per_s": n / t,
                "max_rel_err": rel_err(res.range_m),
                "converged_frac": float(np.mean(np.asarray(res.status) == Status.SUCCESS)),
            }
        )
    s32 = scene.astype(jnp.float32)
    args32 = tuple(jnp.asarray(x, jnp.float32) for x in (c, rho, alpha, cphi))
    t = _median_time(lambda: solve(s32, *args32, steps=DEFAULT_NEWTON_STEPS), reps)
    res = solve(s32, *args32, steps=DEFAULT_NEWTON_STEPS)
    rows.append(
        {
            "method": "lrfcal.max_range",
            "dtype": "float32",
            "newton_steps": DEFAULT_NEWTON_STEPS,
            "n": n,
            "seconds": t,
            "solves_per_s": n / t,
            "max_rel_err": rel_err(res.range_m),
            "converged_frac": float(np.mean(np.asarray(res.status) == Status.SUCCESS)),
        }
    )

    # Baseline (a): scipy.optimize.newton, vectorised over the arrays, from the same
    # closed-form start, NumPy log G and its derivative.
    def scipy_newton():
        u0 = root.start(a, sigma)
        return np.exp(newton(root.h, u0, fprime=root.dh, args=(a, sigma), tol=1e-12, maxiter=50))

    t_newton = _median_time(scipy_newton, reps)
    rows.append(
        {
            "method": "scipy.optimize.newton (vectorised, tol 1e-12)",
            "dtype": "float64",
            "newton_steps": "until tol",
            "n": n,
            "seconds": t_newton,
            "solves_per_s": n / t_newton,
            "max_rel_err": rel_err(scipy_newton()),
            "converged_frac": 1.0,
        }
    )
    # Baseline (b): a brentq Python loop (default tolerances) on a subset.
    idx = np.arange(min(n_brentq, n))

    def brentq_loop():
        return np.exp([_brentq_log_range(root, a[i], sigma[i]) for i in idx])

    t_bq = _median_time(brentq_loop, 3)
    rb = brentq_loop()
    rows.append(
        {
            "method": f"scipy.optimize.brentq loop ({idx.size} scenes, default tol)",
            "dtype": "float64",
            "newton_steps": "until tol",
            "n": idx.size,
            "seconds": t_bq,
            "solves_per_s": idx.size / t_bq,
            "max_rel_err": float(np.max(np.abs(rb - r_ref[idx]) / r_ref[idx])),
            "converged_frac": 1.0,
        }
    )
    rows.append(
        {
            "method": "reference: brentq xtol 1e-14 rtol 8.9e-16 (all scenes)",
            "dtype": "float64",
            "newton_steps": "until tol",
            "n": n,
            "seconds": t_ref,
            "solves_per_s": n / t_ref,
            "max_rel_err": mp_err,
            "converged_frac": 1.0,
            "note": f"max_rel_err here is vs mpmath findroot (dps 30) on {n_mp} scenes",
        }
    )
    rate_newton = n / t_newton
    rate_bq = idx.size / t_bq
    for r in rows:
        r["x_scipy_newton"] = r["solves_per_s"] / rate_newton
        r["x_brentq"] = r["solves_per_s"] / rate_bq
    ctx.csv("newton_steps", rows)
    _print_table(
        "newton_steps",
        f"lrfcal.max_range on {n} random Kruapech scenes (C, rho, alpha, cos_phi varied; "
        f"jitted; median of {reps}); error = max |R - R_ref|/R_ref, R_ref = brentq "
        f"(xtol 1e-14, rtol 8.9e-16 = scipy's floor) on all scenes, itself checked "
        f"against mpmath (dps 30) on {n_mp}",
        [
            ("method", "method", "s"),
            ("dtype", "dtype", "s"),
            ("newton_steps", "steps", ""),
            ("solves_per_s", "solves/s", ".3g"),
            ("x_scipy_newton", "x newton", ".2f"),
            ("x_brentq", "x brentq", ".0f"),
            ("max_rel_err", "max rel err", ".1e"),
            ("converged_frac", "converged", ".3f"),
        ],
        rows,
    )
    default = next(
        r for r in rows if r["dtype"] == "float64" and r["newton_steps"] == DEFAULT_NEWTON_STEPS
    )
    print(
        f"unified (steps={DEFAULT_NEWTON_STEPS}, float64) vs vectorised scipy newton: "
        f"{default['x_scipy_newton']:.2f}x (target >= 3x: "
        f"{'met' if default['x_scipy_newton'] >= 3 else 'NOT met'}); vs brentq loop: "
        f"{default['x_brentq']:.0f}x (target >= 300x: "
        f"{'met' if default['x_brentq'] >= 300 else 'NOT met'}); errors "
        f"{default['max_rel_err']:.1e} / {rows[-3]['max_rel_err']:.1e} / "
        f"{rows[-2]['max_rel_err']:.1e}"
    )
    if np.isfinite(mp_err):
        print(f"reference check: brentq vs mpmath on {n_mp} scenes, max rel diff {mp_err:.1e}")
    f64 = [r for r in rows if r["method"] == "lrfcal.max_range" and r["dtype"] == "float64"]
    fig = _pareto(
        "max_range: newton_steps (float64) vs baselines",
        {
            "lrfcal float64": (
                [1e6 * r["seconds"] / r["n"] for r in f64],
                [r["max_rel_err"] for r in f64],
                [str(r["newton_steps"]) for r in f64],
            ),
            "lrfcal float32": (
                [1e6 * rows[8]["seconds"] / n],
                [rows[8]["max_rel_err"]],
                [str(DEFAULT_NEWTON_STEPS)],
            ),
            "scipy newton (vec.)": (
                [1e6 * t_newton / n],
                [rows[9]["max_rel_err"]],
                [""],
            ),
            "brentq loop": ([1e6 * t_bq / idx.size], [rows[10]["max_rel_err"]], [""]),
        },
        "time per solve [µs]",
        "max relative error of R_max",
    )
    ctx.fig(fig, "newton_steps")


# --------------------------------------------------------------------------------------
# 3. Ellipse quadrature nodes.
# --------------------------------------------------------------------------------------
def _np_log_fraction_ellipse(a: float, b: float, w2: np.ndarray, nodes: int = 4096):
    """Reference log F of a centred Gaussian beam on an ellipse: the polar form
    1 - (1/2π)∫exp(-2ρ(ψ)²/w²)dψ by the periodic midpoint rule with ``nodes`` points on a
    quarter period (NumPy, independent of lrfcal; -expm1 per node, so no cancellation).
    Its error decays like exp(-4·nodes·b/a): at round-off for a/b = 3 and 4096 nodes.
    """
    psi = (np.arange(nodes) + 0.5) * (0.5 * math.pi / nodes)
    rho2 = (a * b) ** 2 / (b**2 * np.cos(psi) ** 2 + a**2 * np.sin(psi) ** 2)
    out = np.empty(np.shape(w2))
    flat_w2, flat_out = np.ravel(w2), out.reshape(-1)
    for i in range(0, flat_w2.size, 256):
        x = 2.0 * rho2[None, :] / flat_w2[i : i + 256, None]
        flat_out[i : i + 256] = np.log(np.mean(-np.expm1(-x), axis=1))
    return out


def bench_ellipse(ctx: _Ctx) -> None:
    import jax

    import lrfcal

    n = 50_000 if ctx.quick else 200_000
    n_err = 2000  # ranges where the error is measured against the NumPy reference
    reps = 5
    r_np = np.geomspace(50.0, 20_000.0, n)
    r = jax.numpy.asarray(r_np)
    i_err = np.linspace(0, n - 1, n_err).round().astype(int)  # a subset: no recompile
    r_err = r_np[i_err]
    log_gain = jax.jit(lrfcal.log_gain)
    max_range = jax.jit(lambda s: lrfcal.max_range(s).range_m)
    cos_phi = 1.0 / 3.0
    inc_deg = math.degrees(math.acos(cos_phi))  # projected ellipse a = 3b

    def make(method: str, nodes: int):
        doc = _kruapech_doc()
        doc["name"] = "kruapech_tilted_circle"
        tg = doc["target"]
        tg.pop("cos_incidence")
        tg.update(
            incidence_deg=inc_deg,
            tilt_shrinks_target=True,
            ellipse_method=method,
            ellipse_nodes=nodes,
        )
        return lrfcal.parse_scene(doc, "<bench: tilted circle, a = 3b>")

    # Reference: K(21) with F from the NumPy polar quadrature (4096 nodes).
    s0 = make("quadrature", 16)
    p = _floats(s0)
    a_ax, b_ax = p["radius_m"], p["radius_m"] * p["cos_phi"]
    const = np.log(p["C"] * p["eta_tx"] * p["eta_rx"] * p["reflectance"] * p["cos_phi"]) + np.log(
        p["aperture_m"] ** 2 / 8.0
    )
    sig = p["extinction_per_m"]

    def ref_log_gain(rr):
        w2 = (p["divergence_rad"] * rr) ** 2
        return const - 2 * np.log(rr) + _np_log_fraction_ellipse(a_ax, b_ax, w2) - 2 * sig * rr

    g_ref = ref_log_gain(r_err)
    l_req = math.log(p["min_signal"]) - math.log(p["tx_signal"])
    from scipy.optimize import brentq

    rm_ref = math.exp(
        brentq(
            lambda u: float(ref_log_gain(np.array([math.exp(u)]))[0]) - l_req,
            0.0,
            math.log(1e6),
            xtol=1e-14,
            rtol=_BRENTQ_RTOL_MIN,
        )
    )
    configs = [("quadrature", k) for k in (1, 2, 4, 8, 16, 32)] + [("equal_area", 0)]
    if not ctx.quick:
        configs += [("quadrature", k) for k in (64, 128)]
    t_base = None
    rows = []
    for method, k in configs:
        s = make(method, max(k, 1))
        t = _median_time(lambda s=s: log_gain(s, r), reps)
        err = float(np.max(np.abs(np.asarray(log_gain(s, r))[i_err] - g_ref)))
        rm = float(max_range(s))
        if method == "quadrature" and k == 16:
            t_base = t
        rows.append(
            {
                "method": method,
                "ellipse_nodes": k if method == "quadrature" else "-",
                "n_ranges": n,
                "seconds": t,
                "ns_per_eval": 1e9 * t / n,
                "max_abs_dlogG": err,
                "rmax_rel_err": abs(rm - rm_ref) / rm_ref,
            }
        )
    for row in rows:
        row["x_time_default16"] = row["seconds"] / t_base
    ctx.csv("ellipse_nodes", rows)
    _print_table(
        "ellipse_nodes",
        f"log_gain on {n:.0e} ranges (50 m-20 km), Kruapech circle tilted to a = 3b "
        f"(incidence {inc_deg:.2f} deg; median of {reps}); error vs an independent NumPy "
        f"polar quadrature (4096 nodes) on {n_err} ranges: max |Δ log G| and the rel. "
        f"error of R_max (ref {rm_ref:.2f} m); time ratio vs the default 16 nodes",
        [
            ("method", "method", "s"),
            ("ellipse_nodes", "nodes", ""),
            ("ns_per_eval", "ns/eval", ".1f"),
            ("x_time_default16", "x time(16)", ".2f"),
            ("max_abs_dlogG", "max|dlogG|", ".1e"),
            ("rmax_rel_err", "R_max rel err", ".1e"),
        ],
        rows,
    )
    q = [row for row in rows if row["method"] == "quadrature"]
    ea = next(row for row in rows if row["method"] == "equal_area")
    fig = _pareto(
        "ellipse_nodes: tilted circle (a = 3b), error vs NumPy reference",
        {
            "quadrature": (
                [row["ns_per_eval"] for row in q],
                [row["max_abs_dlogG"] for row in q],
                [str(row["ellipse_nodes"]) for row in q],
            ),
            "equal_area": ([ea["ns_per_eval"]], [ea["max_abs_dlogG"]], ["eq.area"]),
        },
        "time per log_gain evaluation [ns]",
        "max |Δ log G|",
    )
    ctx.fig(fig, "ellipse_nodes")


# --------------------------------------------------------------------------------------
# 4. Fading quadrature nodes for P_d.
# --------------------------------------------------------------------------------------
def _quad_detection_probability(scene, ranges) -> np.ndarray:
    """P_d = E_u[Φ(N_f(u s - 1))] by adaptive scipy quadrature, independent of lrfcal's
    node rules (only s = S/S_th comes from lrfcal's link budget)."""
    from scipy import integrate, special, stats

    import lrfcal
    from lrfcal.link import log_required_gain

    cfg, p = scene.config, _floats(scene)
    nf = p["threshold_factor"]
    ratio = np.exp(np.asarray(lrfcal.log_gain(scene, ranges) - log_required_gain(scene)))
    out = []
    for sr in ratio:
        if cfg.fading == "lognormal":
            s2 = math.log1p(p["scintillation_index"])
            sd, mu = math.sqrt(s2), -0.5 * s2

            def f(z, sr=sr, sd=sd, mu=mu):
                return stats.norm.pdf(z) * special.ndtr(nf * (math.exp(mu + sd * z) * sr - 1))

            z0 = (math.log(1.0 / sr) - mu) / sd
            lo, hi = -40.0, 40.0
            pts = sorted({min(max(z0, lo + 1), hi - 1), 0.0})
        else:
            m = float(cfg.speckle_modes)
            law = stats.gamma(m, scale=1.0 / m)

            def f(u, sr=sr, law=law):
                return law.pdf(u) * special.ndtr(nf * (u * sr - 1))

            lo, hi = 0.0, float(law.isf(1e-18))
            pts = sorted({min(1.0 / sr, 0.5 * hi), 1.0})
        val = 0.0
        edges = [lo, *pts, hi]
        for a, b in zip(edges[:-1], edges[1:]):
            if b > a:
                val += integrate.quad(f, a, b, epsabs=1e-15, epsrel=1e-13, limit=200)[0]
        out.append(val)
    return np.asarray(out)


def bench_fading(ctx: _Ctx) -> None:
    import jax
    import jax.numpy as jnp

    import lrfcal

    n = 10_000 if ctx.quick else 20_000
    n_quad = 60  # ranges with an independent scipy.integrate.quad reference
    reps = 7
    doc0 = tomllib.loads(_repo_file("models/vehicle_side.toml").read_text(encoding="utf-8"))
    base = lrfcal.parse_scene(doc0, "models/vehicle_side.toml")
    r_max = float(lrfcal.max_range(base).range_m)
    r = jnp.asarray(np.geomspace(0.3 * r_max, 2.0 * r_max, n))
    i_quad = np.linspace(0, n - 1, n_quad).round().astype(int)  # a subset: no recompile
    r_quad = r[i_quad]
    pd = jax.jit(lrfcal.detection_probability)
    r90 = jax.jit(lambda s: lrfcal.range_at_probability(s, 0.9).range_m)

    def make(model: str, nodes: int):
        doc = copy.deepcopy(doc0)
        if model == "gamma":
            doc["receiver"]["fading"] = {"model": "gamma", "speckle_modes": 4, "nodes": nodes}
        else:
            doc["receiver"]["fading"]["nodes"] = nodes
        return lrfcal.parse_scene(doc, f"<bench: vehicle_side, {model} fading>")

    rows = []
    series = {}
    for model in ("lognormal", "gamma"):
        ref = make(model, 128)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            p_ref = np.asarray(pd(ref, r))
            r90_ref = None if ctx.quick else float(r90(ref))
        if caught:
            msgs = sorted({str(w.message) for w in caught})
            ctx.notes.append(
                f"fading_nodes: building the 128-node {model} reference raised "
                f"{len(caught)} warning(s): {'; '.join(msgs)}"
            )
        # The reference's own time is only informative; quick mode skips it.
        t_ref = None if ctx.quick else _median_time(lambda ref=ref: pd(ref, r), reps)
        p_quad = _quad_detection_probability(ref, r_quad)
        sub = []
        t_default = None
        for k in (4, 8, 16, 32, 64):
            s = make(model, k)
            t = _median_time(lambda s=s: pd(s, r), reps, budget_s=2.0)
            p_k = np.asarray(pd(s, r))
            if k == 16:
                t_default = t
            sub.append(
                {
                    "fading": model + (" (M = 4)" if model == "gamma" else " (s_I^2 = 0.2)"),
                    "nodes": k,
                    "n_ranges": n,
                    "seconds": t,
                    "ns_per_eval": 1e9 * t / n,
                    "max_abs_dPd": float(np.max(np.abs(p_k - p_ref))),
                    "max_abs_dPd_quad": float(np.max(np.abs(p_k[i_quad] - p_quad))),
                    "r90_rel_err": (None if ctx.quick else abs(float(r90(s)) - r90_ref) / r90_ref),
                }
            )
        sub.append(
            {
                "fading": sub[0]["fading"],
                "nodes": "128 (ref)",
                "n_ranges": n,
                "seconds": t_ref,
                "ns_per_eval": None if t_ref is None else 1e9 * t_ref / n,
                "max_abs_dPd": 0.0,
                "max_abs_dPd_quad": float(np.max(np.abs(p_ref[i_quad] - p_quad))),
                "r90_rel_err": None if ctx.quick else 0.0,
            }
        )
        for row in sub:
            row["x_time_default16"] = None if row["seconds"] is None else row["seconds"] / t_default
        series[model] = (
            [row["ns_per_eval"] for row in sub[:-1]],
            [row["max_abs_dPd"] for row in sub[:-1]],
            [str(row["nodes"]) for row in sub[:-1]],
        )
        rows += sub
    ctx.csv("fading_nodes", rows)
    _print_table(
        "fading_nodes",
        f"detection_probability of models/vehicle_side.toml on {n:.0e} ranges "
        f"({0.3 * r_max:.0f}-{2 * r_max:.0f} m; median of {reps}); error: max |ΔP_d| vs "
        f"128 nodes (all ranges) and vs scipy.integrate.quad ({n_quad} ranges), rel. "
        "error of R at P_d = 0.9 vs 128 nodes (full mode only: each node count compiles "
        "the nested solver); time ratio vs the default 16 nodes",
        [
            ("fading", "fading", "s"),
            ("nodes", "nodes", ""),
            ("ns_per_eval", "ns/eval", ".1f"),
            ("x_time_default16", "x time(16)", ".2f"),
            ("max_abs_dPd", "max|dP_d| v128", ".1e"),
            ("max_abs_dPd_quad", "max|dP_d| vquad", ".1e"),
            ("r90_rel_err", "R_0.9 rel err", ".1e"),
        ],
        rows,
    )
    fig = _pareto(
        "fading_nodes: P_d error vs 128 nodes (vehicle_side)",
        series,
        "time per P_d evaluation [ns]",
        "max |ΔP_d|",
    )
    ctx.fig(fig, "fading_nodes")


# --------------------------------------------------------------------------------------
# 5. Sampler and likelihood on reference problem (a).
# --------------------------------------------------------------------------------------
_QUANTILES = (0.05, 0.5, 0.95)


_REPORTED = ("C", "rho", "alpha_per_km", "cos_phi", "sigma_obs", "log_identified")


def _dt_draws(dt) -> dict[str, np.ndarray]:
    """The posterior group of a DataTree as {name: array (chain, draw, ...)}."""
    post = dt["posterior"].to_dataset()
    return {k: np.asarray(post[k].values) for k in post.data_vars}


def _posterior_columns(draws: dict, labels: Sequence[str]) -> dict[str, np.ndarray]:
    """Flat draws of log_identified and alpha_per_km per condition."""
    out = {"log_identified": np.asarray(draws["log_identified"]).reshape(-1)}
    al = np.asarray(draws["alpha_per_km"])
    for i, lab in enumerate(labels):
        out[f"alpha_per_km[{lab}]"] = al[..., i].reshape(-1)
    return out


def _min_bulk_ess(draws: dict) -> float:
    """Min rank-normalised bulk ESS (arviz) over the reported sites, as the gate uses."""
    import arviz as az

    vals = []
    for k in _REPORTED:
        if k in draws:
            x = np.asarray(draws[k])
            x = x.reshape(x.shape[:2] + (-1,))
            vals.append(float(np.nanmin(az.ess(x, method="bulk"))))
    return min(vals)


def _quantile_shift(cols: dict, ref: dict) -> dict[str, float]:
    """|q(cols) - q(ref)| / sd(ref) per parameter and quantile (keys "name@q05")."""
    out = {}
    for name, x_ref in ref.items():
        sd = float(np.std(x_ref))
        for q in _QUANTILES:
            d = abs(float(np.quantile(cols[name], q)) - float(np.quantile(x_ref, q))) / sd
            out[f"{name}@q{round(100 * q):02d}"] = d
    return out


def _max_shift(shift: dict, q: float) -> float:
    tag = f"@q{round(100 * q):02d}"
    return max(v for k, v in shift.items() if k.endswith(tag))


class _NumpyPosterior:
    """The reference-problem posterior in plain NumPy/math: brentq per row per call.

    Unconstrained coordinates: logit for C in (0.01, 1), ρ in (0.01, 1), cos φ in
    (0.2, 1) (the prior supports); log for the three α [1/km] and sigma_obs.
    """

    def __init__(self, scene, obs, labels: Sequence[str], alpha_loc: dict):
        self.root = _KruapechRoot(_floats(scene))
        self.y = np.log(obs.max_range_m)
        codes, lab = obs.groups["condition"]
        order = [list(lab).index(x) for x in labels]
        self.labels = list(labels)
        self.codes = np.array([order.index(c) for c in codes])
        self.alpha_loc = np.array([alpha_loc[x] for x in labels])
        self.failures = 0

    @staticmethod
    def _bounded(t, lo, hi):
        s = 1.0 / (1.0 + math.exp(-t))
        log_s, log_1ms = -math.log1p(math.exp(-t)), -math.log1p(math.exp(t))
        return lo + (hi - lo) * s, math.log(hi - lo) + log_s + log_1ms

    def constrain(self, x):
        c, j1 = self._bounded(x[0], 0.01, 1.0)
        rho, j2 = self._bounded(x[1], 0.01, 1.0)
        cphi, j3 = self._bounded(x[2], 0.2, 1.0)
        alpha = np.exp(x[3:6])
        sig = math.exp(x[6])
        return c, rho, cphi, alpha, sig, j1 + j2 + j3 + float(np.sum(x[3:6])) + x[6]

    def unconstrain(self, c, rho, cphi, alpha, sig):
        def logit(v, lo, hi):
            s = (v - lo) / (hi - lo)
            return math.log(s) - math.log1p(-s)

        return np.array(
            [logit(c, 0.01, 1.0), logit(rho, 0.01, 1.0), logit(cphi, 0.2, 1.0)]
            + [math.log(v) for v in alpha]
            + [math.log(sig)]
        )

    def log_lik_rows(self, c, rho, cphi, alpha, sig) -> np.ndarray:
        a = math.log(c * rho * cphi) + self.root.k
        out = np.empty(self.y.size)
        for i, (y, g) in enumerate(zip(self.y, self.codes)):  # one brentq per row
            u = _brentq_log_range(self.root, a, 1e-3 * alpha[g])
            out[i] = -math.log(sig) - 0.5 * math.log(2 * math.pi) - 0.5 * ((y - u) / sig) ** 2
        return out

    def __call__(self, x) -> float:
        if not np.all(np.isfinite(x)) or np.any(np.abs(x) > 50):
            return -np.inf
        c, rho, cphi, alpha, sig, logjac = self.constrain(x)
        lp = logjac
        lp += -0.5 * ((rho - 0.21) / 0.03) ** 2  # truncnormal; uniform C, cos φ: constant
        la = np.log(alpha)
        lp += float(np.sum(-la - 0.5 * ((la - self.alpha_loc) / 0.3) ** 2))  # lognormal
        lp += -0.5 * (sig / 0.2) ** 2  # halfnormal
        try:
            return lp + float(np.sum(self.log_lik_rows(c, rho, cphi, alpha, sig)))
        except ValueError:  # no sign change: outside where the model has a root
            self.failures += 1
            return -np.inf


def _kw_text(kw: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in kw.items() if k != "progress")


def bench_sampler(ctx: _Ctx) -> None:
    import emcee
    import jax
    from numpyro.infer import MCMC, NUTS, init_to_median

    import lrfcal
    from lrfcal.data import load_observations
    from lrfcal.inference.calibrate import calibrate
    from lrfcal.inference.model import build_problem, model
    from lrfcal.inference.priors import load_priors
    from lrfcal.inference.samplers import run_emcee, run_map, run_nuts

    quick = ctx.quick
    chains, draws, warmup = (2, 300, 300) if quick else (4, 1000, 500)
    e_warm, e_draws = (200, 400) if quick else (500, 2000)
    base_steps = 40 if quick else 600
    scene = lrfcal.load_scene(_repo_file("models/kruapech2010.toml"))
    obs = load_observations(_repo_file("data/ref_a_kruapech_visibility.csv"))
    priors = load_priors(_repo_file("models/kruapech2010_priors.toml"))
    labels = [str(x) for x in obs.groups["condition"][1]]

    def via_calibrate(**kw) -> dict:
        """calibrate(): the whole user-visible call, DataTree included."""
        t0 = time.perf_counter()
        dt = calibrate(scene, obs, priors, progress=False, **kw)
        wall = time.perf_counter() - t0
        print(f"  calibrate({_kw_text(kw)}): {wall:.1f} s", flush=True)
        checks = json.loads(dt.attrs["gate"])["checks"]
        info = {
            "draws": _dt_draws(dt),
            "wall": wall,
            "secs": float(dt.attrs["sampling_seconds"]),
            "div": checks.get("divergences", "-"),
            "gate": json.loads(dt.attrs["gate"])["passed"],
            "leapfrog": (
                float(dt["sample_stats"]["n_steps"].mean())
                if "sample_stats" in dt.children and "n_steps" in dt["sample_stats"].data_vars
                else float("nan")
            ),
            "api": "calibrate",
            "dt": dt,
        }
        if "emcee_ess" in dt.attrs:
            info["ess"] = float(np.min(json.loads(dt.attrs["emcee_ess"])))
            info["tau"] = np.asarray(json.loads(dt.attrs["emcee_autocorr_time"]))
            info["walkers"] = int(json.loads(dt.attrs["sampler_settings"])["walkers"])
        return info

    def direct(sampler: str, likelihood: str = "range", **kw) -> dict:
        """The sampler alone on the same Problem (no DataTree), to keep --quick short."""
        t0 = time.perf_counter()
        problem = build_problem(scene, obs, priors, likelihood=likelihood)
        fn = {"nuts": run_nuts, "emcee": run_emcee, "map": run_map}[sampler]
        res = fn(problem, **kw)
        wall = time.perf_counter() - t0
        print(f"  run_{sampler}({_kw_text(kw)}, {likelihood=}): {wall:.1f} s", flush=True)
        info = {"draws": res.draws, "wall": wall, "secs": res.seconds, "api": f"run_{sampler}"}
        info["div"] = int(res.stats["diverging"].sum()) if "diverging" in res.stats else "-"
        info["gate"] = "-"
        n_steps = res.stats.get("n_steps")
        info["leapfrog"] = float(np.mean(n_steps)) if n_steps is not None else float("nan")
        if sampler == "emcee":
            info["ess"] = float(np.min(res.extra["ess_autocorr"]))
            info["tau"] = np.asarray(res.extra["autocorr_time"])
            info["walkers"] = int(res.settings["walkers"])
        return info

    nuts_kw = dict(chains=chains, draws=draws, warmup=warmup)
    runs: dict[str, dict] = {}
    runs["cold"] = via_calibrate(sampler="nuts", seed=0, **nuts_kw)
    ctx.posterior = runs["cold"]["dt"]
    runs["warm"] = via_calibrate(sampler="nuts", seed=1, **nuts_kw)

    if not quick:
        # Steady state: the same numpyro MCMC object run twice; the second run reuses
        # the compiled sampler, so wall - steady is what compilation costs per call.
        problem = build_problem(scene, obs, priors)
        mcmc = MCMC(
            NUTS(
                functools.partial(model, problem),
                dense_mass=True,
                target_accept_prob=0.9,
                init_strategy=init_to_median,
            ),
            num_warmup=warmup,
            num_samples=draws,
            num_chains=chains,
            chain_method="parallel" if jax.local_device_count() >= chains else "vectorized",
            progress_bar=False,
        )
        t0 = time.perf_counter()
        mcmc.run(jax.random.PRNGKey(20), extra_fields=("diverging", "num_steps"))
        jax.block_until_ready(mcmc.get_samples())
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        mcmc.run(jax.random.PRNGKey(21), extra_fields=("diverging", "num_steps"))
        smp = mcmc.get_samples(group_by_chain=True)
        jax.block_until_ready(smp)
        t_steady = time.perf_counter() - t0
        ex = mcmc.get_extra_fields()
        runs["steady"] = {
            "draws": {k: np.asarray(v) for k, v in smp.items()},
            "wall": t_steady,
            "secs": t_steady,
            "div": int(np.asarray(ex["diverging"]).sum()),
            "leapfrog": float(np.mean(np.asarray(ex["num_steps"]))),
            "gate": "-",
            "api": f"MCMC.run 2nd (1st {t_first:.1f} s)",
        }
    if quick:
        runs["emcee"] = direct("emcee", warmup=e_warm, draws=e_draws, seed=0, progress=False)
        runs["map"] = direct("map", seed=0, laplace_draws=1000)
        runs["signal"] = direct("nuts", "signal", seed=0, progress=False, **nuts_kw)
        runs["ref"], ref_label = runs["cold"], "the nuts cold run itself (quick)"
    else:
        runs["emcee"] = via_calibrate(sampler="emcee", draws=e_draws, warmup=e_warm, seed=0)
        runs["map"] = via_calibrate(sampler="map", seed=0)
        runs["signal"] = via_calibrate(sampler="nuts", likelihood="signal", seed=0, **nuts_kw)
        runs["ref"] = via_calibrate(sampler="nuts", chains=4, draws=4000, warmup=1000, seed=2)
        ref_label = "nuts 4x4000+1000w, seed 2"
    ref_cols = _posterior_columns(runs["ref"]["draws"], labels)

    # Baseline: plain emcee + NumPy + brentq, same walkers and moves as lrfcal's emcee.
    walkers = runs["emcee"]["walkers"]
    tau_jit = runs["emcee"]["tau"]
    alpha_loc = dict(dict(priors["alpha_per_km"].args)["loc"])
    npost = _NumpyPosterior(scene, obs, labels, alpha_loc)
    flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in runs["cold"]["draws"].items()}
    pick = np.random.default_rng(3).choice(flat["C"].shape[0], walkers, replace=False)

    def theta(i):
        return (
            flat["C"][i],
            flat["rho"][i],
            flat["cos_phi"][i],
            flat["alpha_per_km"][i],
            flat["sigma_obs"][i],
        )

    p0 = np.array([npost.unconstrain(*theta(i)) for i in pick])
    # accuracy check: the NumPy log-likelihood against lrfcal's at the same draws
    ll = runs["cold"]["dt"]["log_likelihood"]["max_range_m"].values.reshape(-1, obs.n)
    ll_err = max(float(np.max(np.abs(npost.log_lik_rows(*theta(i)) - ll[i]))) for i in pick[:10])
    sampler = emcee.EnsembleSampler(
        walkers,
        p0.shape[1],
        npost,
        moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)],
    )
    sampler._random = np.random.mtrand.RandomState(0)
    t0 = time.perf_counter()
    sampler.run_mcmc(p0, base_steps, progress=False)
    t_base = time.perf_counter() - t0
    steps_per_s = base_steps / t_base
    if quick:
        tau_base, tau_src = float(np.max(tau_jit)), "lrfcal emcee (same walkers, moves)"
    else:
        tau_own = sampler.get_autocorr_time(discard=base_steps // 3, quiet=True, tol=0)
        tau_base = max(float(np.max(tau_own)), float(np.max(tau_jit)))
        tau_src = "max of its own and lrfcal emcee's"
    ess_per_s_base = steps_per_s * walkers / tau_base
    cons = [npost.constrain(x) for x in sampler.get_chain(discard=base_steps // 3, flat=True)]
    base_cols = {"log_identified": np.array([math.log(c[0] * c[1] * c[2]) for c in cons])}
    for j, lab in enumerate(labels):
        base_cols[f"alpha_per_km[{lab}]"] = np.array([c[3][j] for c in cons])

    def row(name: str, info: dict, ess: float | None = None) -> dict:
        e = _min_bulk_ess(info["draws"]) if ess is None else ess
        sh = _quantile_shift(_posterior_columns(info["draws"], labels), ref_cols)
        return {
            "run": name,
            "api": info["api"],
            "wall_s": info["wall"],
            "sampler_s": info["secs"],
            "min_ess": e,
            "divergences": info["div"],
            "leapfrog_per_iter": info["leapfrog"],
            "ess_per_s_sampler": e / info["secs"],
            "ess_per_s_wall": e / info["wall"],
            "gate_passed": info["gate"],
            "max_shift_q05": _max_shift(sh, 0.05),
            "max_shift_q50": _max_shift(sh, 0.5),
            "max_shift_q95": _max_shift(sh, 0.95),
            **sh,
        }

    size = f"{chains}x{draws}+{warmup}w"
    rows = [
        row(f"nuts cold {size} s0", runs["cold"]),
        row(f"nuts warm {size} s1", runs["warm"]),
    ]
    if "steady" in runs:
        rows.append(row(f"nuts steady {size}", runs["steady"]))
    rows += [
        row(f"emcee {walkers}w x {e_draws}+{e_warm}", runs["emcee"], ess=runs["emcee"]["ess"]),
    ]
    map_row = row("map + laplace 1000", runs["map"], ess=float("nan"))
    rows.append(map_row)
    bsh = _quantile_shift(base_cols, ref_cols)
    rows.append(
        {
            "run": f"baseline {walkers}w x {base_steps}",
            "api": "emcee+numpy+brentq",
            "wall_s": t_base,
            "sampler_s": t_base,
            "min_ess": base_steps * walkers / tau_base,
            "divergences": "-",
            "ess_per_s_sampler": ess_per_s_base,
            "ess_per_s_wall": ess_per_s_base,
            "gate_passed": "-",
            "max_shift_q05": _max_shift(bsh, 0.05),
            "max_shift_q50": _max_shift(bsh, 0.5),
            "max_shift_q95": _max_shift(bsh, 0.95),
            "tau": tau_base,
            "tau_source": tau_src,
            "steps_per_s": steps_per_s,
            "brentq_per_s": steps_per_s * walkers * obs.n,
            "max_abs_dloglik_vs_lrfcal": ll_err,
            **bsh,
        }
    )
    for r in rows:
        r["x_baseline_ess_per_s"] = r["ess_per_s_sampler"] / ess_per_s_base
        r["x_baseline_ess_per_s_wall"] = r["ess_per_s_wall"] / ess_per_s_base
    ctx.csv("sampler", rows)
    _print_table(
        "sampler",
        "reference problem (a): wall = the whole call (compile, MAP init, sampling, and "
        "for calibrate the DataTree); sampler = the sampler's own seconds; ESS = min bulk "
        "ESS (emcee: autocorrelation ESS; baseline: steps x walkers / tau); accuracy = max "
        f"over log_identified, alpha_per_km of |Δquantile|/sd vs {ref_label}",
        [
            ("run", "run", "s"),
            ("api", "api", "s"),
            ("wall_s", "wall s", ".1f"),
            ("sampler_s", "sampler s", ".1f"),
            ("min_ess", "min ESS", ".0f"),
            ("divergences", "div", ""),
            ("leapfrog_per_iter", "leapfrog", ".1f"),
            ("ess_per_s_sampler", "ESS/s", ".1f"),
            ("x_baseline_ess_per_s", "x base", ".2f"),
            ("x_baseline_ess_per_s_wall", "x base(wall)", ".2f"),
            ("max_shift_q05", "dq05/sd", ".3f"),
            ("max_shift_q50", "dq50/sd", ".3f"),
            ("max_shift_q95", "dq95/sd", ".3f"),
        ],
        rows,
    )
    warm = rows[1]
    steady = f"; steady state {rows[2]['x_baseline_ess_per_s']:.2f}x" if "steady" in runs else ""
    print(
        f"NUTS ESS/s over the baseline: warm calibrate() {warm['x_baseline_ess_per_s']:.2f}x "
        f"(sampler time), {warm['x_baseline_ess_per_s_wall']:.2f}x (wall){steady} "
        f"(target >= 20x: {'met' if warm['x_baseline_ess_per_s'] >= 20 else 'NOT met'}). "
        "Baseline: "
        f"{steps_per_s:.1f} steps/s = {steps_per_s * walkers * obs.n:.0f} brentq/s, tau "
        f"{tau_base:.1f} from {tau_src}; its log-likelihood matches lrfcal's to "
        f"{ll_err:.1e}; {npost.failures} bracket failures."
    )
    if quick:
        print(
            "(quick: emcee, map and signal call the samplers directly (no DataTree); the "
            "baseline ran a few steps from posterior draws, so its shifts are noisy)"
        )

    # The likelihood knob.
    lrows = []
    for name, key in (("range (root solve)", "cold"), ("signal (linearised)", "signal")):
        r = row(name, runs[key])
        lrows.append({"likelihood": r.pop("run"), **r})
    if not quick:
        r = row(f"range reference ({ref_label})", runs["ref"])
        lrows.append({"likelihood": r.pop("run"), **r})
    for r in lrows:
        r["x_time_range"] = r["sampler_s"] / lrows[0]["sampler_s"]
    ctx.csv("likelihood", lrows)
    _print_table(
        "likelihood",
        f"NUTS {size}, seed 0: range vs signal likelihood; shift = |Δquantile|/sd (max "
        f"over log_identified and alpha_per_km per condition) vs {ref_label}",
        [
            ("likelihood", "likelihood", "s"),
            ("api", "api", "s"),
            ("wall_s", "wall s", ".1f"),
            ("sampler_s", "sampler s", ".1f"),
            ("x_time_range", "x time", ".2f"),
            ("min_ess", "min ESS", ".0f"),
            ("ess_per_s_sampler", "ESS/s", ".1f"),
            ("max_shift_q05", "dq05/sd", ".3f"),
            ("max_shift_q50", "dq50/sd", ".3f"),
            ("max_shift_q95", "dq95/sd", ".3f"),
        ],
        lrows,
    )
    ess_min = rows[0]["min_ess"]
    print(
        f"(MC sd of a median, in posterior sd, at ESS {ess_min:.0f}: about "
        f"{1.25 / math.sqrt(ess_min):.3f}; a shift between two runs below ~3x that is noise)"
    )


# --------------------------------------------------------------------------------------
# 6. Number of posterior draws for a forecast.
# --------------------------------------------------------------------------------------
def bench_draws(ctx: _Ctx) -> None:
    import jax
    import jax.numpy as jnp

    import lrfcal

    scene = lrfcal.load_scene(_repo_file("models/kruapech2010.toml"))
    dt = ctx.posterior
    if dt is None:
        from lrfcal.data import load_observations
        from lrfcal.inference.calibrate import calibrate
        from lrfcal.inference.priors import load_priors

        print("(sampler section gave no posterior: running a 2 x 300 NUTS calibration)")
        dt = calibrate(
            scene,
            load_observations(_repo_file("data/ref_a_kruapech_visibility.csv")),
            load_priors(_repo_file("models/kruapech2010_priors.toml")),
            chains=2,
            draws=300,
            warmup=300,
            progress=False,
        )
    post = dt["posterior"].to_dataset()
    c, rho, cphi = (post[k].values.reshape(-1) for k in ("C", "rho", "cos_phi"))
    pool = c.size
    forecast = lrfcal.with_params(scene, alpha_per_km=0.3)

    @jax.jit
    def rmax(c, rho, cphi):
        r = lrfcal.max_range(lrfcal.with_params(forecast, C=c, rho=rho, cos_phi=cphi)).range_m
        return r, jnp.quantile(r, jnp.asarray(_QUANTILES))

    r_all = np.asarray(rmax(jnp.asarray(c), jnp.asarray(rho), jnp.asarray(cphi))[0])
    q_all = np.quantile(r_all, _QUANTILES)
    rng = np.random.default_rng(11)
    n_boot = 500
    rows = []
    for n in (100, 400, 1000, 4000):
        idx = rng.choice(pool, n, replace=n > pool)
        args = tuple(jnp.asarray(x[idx]) for x in (c, rho, cphi))
        t = _median_time(lambda args=args: rmax(*args), 5)
        boot = r_all[rng.integers(0, pool, size=(n_boot, n))]
        qs = np.quantile(boot, _QUANTILES, axis=1)  # (3, n_boot)
        sd = qs.std(axis=1, ddof=1)
        rows.append(
            {
                "draws": n,
                "pool": pool,
                "resampled": n > pool,
                "seconds": t,
                "ms": 1e3 * t,
                **{f"q{round(100 * q):02d}_m": float(v) for q, v in zip(_QUANTILES, q_all)},
                **{f"sd_q{round(100 * q):02d}_m": float(v) for q, v in zip(_QUANTILES, sd)},
                **{
                    f"rel_sd_q{round(100 * q):02d}": float(v / m)
                    for q, v, m in zip(_QUANTILES, sd, q_all)
                },
                "max_rel_sd": float(np.max(sd / q_all)),
            }
        )
    for r in rows:
        r["x_time_100"] = r["seconds"] / rows[0]["seconds"]
    ctx.csv("posterior_draws", rows)
    _print_table(
        "posterior_draws",
        f"forecast R_max (Kruapech at alpha 0.3/km) per posterior draw (C, rho, cos_phi "
        f"from the reference posterior, {pool} draws); MC error = bootstrap sd "
        f"({n_boot} resamples) of the 5/50/95 % quantiles; time = jitted max_range + "
        "quantiles (median of 5)",
        [
            ("draws", "draws", "d"),
            ("ms", "ms", ".2f"),
            ("x_time_100", "x time(100)", ".2f"),
            ("sd_q05_m", "sd q05 m", ".1f"),
            ("sd_q50_m", "sd q50 m", ".1f"),
            ("sd_q95_m", "sd q95 m", ".1f"),
            ("max_rel_sd", "max rel sd", ".2e"),
            ("resampled", "n>pool", ""),
        ],
        rows,
    )
    print(
        f"quantiles (all {pool} draws): "
        + ", ".join(f"q{round(100 * q):02d} = {v:.0f} m" for q, v in zip(_QUANTILES, q_all))
        + ". Bootstrap sds treat draws as independent; for MCMC draws scale by "
        "sqrt(n/ESS)."
        + (" n > pool rows resample the pool with replacement." if pool < 4000 else "")
    )
    fig = _pareto(
        "posterior_draws: MC error of forecast R_max quantiles",
        {
            "max rel. sd of q05/q50/q95": (
                [r["ms"] for r in rows],
                [r["max_rel_sd"] for r in rows],
                [str(r["draws"]) for r in rows],
            )
        },
        "time to compute [ms]",
        "Monte-Carlo relative sd",
    )
    ctx.fig(fig, "posterior_draws")


# --------------------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown"


def _header(quick: bool, out: Path) -> None:
    import jax

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    print("=" * 78)
    print(f"lrfcal bench  {'--quick' if quick else 'full'} mode   {now}")
    print(f"CPU: {_cpu_model()}; cores: {os.cpu_count()} ({usable} usable)")
    print(
        f"jax {jax.__version__}, backend {jax.default_backend()}, "
        f"{jax.device_count()} devices, x64 {jax.config.read('jax_enable_x64')}"
    )
    try:
        load = "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = "load average unknown"
    print(f"output: {out}; {load} (other processes skew the times; ratios less so)")
    print("=" * 78)


def bench_forecast_scale(ctx: _Ctx) -> None:
    """Issue 5's scale targets: P_d for 1000 ranges x 4000 draws (<= 0.1 s warm) and the
    R_max predictive for 4000 draws (<= 10 ms warm), against NumPy/SciPy loops over the
    draws written here (K(24) and Φ by hand; brentq per draw)."""
    import jax
    import jax.numpy as jnp
    from scipy.optimize import brentq
    from scipy.stats import norm

    import lrfcal

    scene = lrfcal.load_scene(_repo_file("models/kruapech2010.toml"))
    dt = ctx.posterior
    n = 4000
    rng = np.random.default_rng(5)
    if dt is not None:
        post = dt["posterior"].to_dataset()
        pool = {k: post[k].values.reshape(-1) for k in ("C", "rho", "cos_phi")}
        pool["alpha_per_km"] = post["alpha_per_km"].sel(condition="haze").values.reshape(-1)
        idx = rng.choice(pool["C"].size, n, replace=pool["C"].size < n)
        d = {k: v[idx] for k, v in pool.items()}
        src = f"reference posterior (condition haze), {pool['C'].size} draws resampled to {n}"
    else:  # same cost, any plausible values
        d = {
            "C": rng.uniform(0.2, 0.8, n),
            "rho": rng.normal(0.21, 0.02, n),
            "cos_phi": rng.uniform(0.3, 0.9, n),
            "alpha_per_km": rng.uniform(0.2, 0.3, n),
        }
        src = f"{n} synthetic draws (no posterior from the sampler section)"
    vals = {k: jnp.asarray(v) for k, v in d.items()}
    rr = jnp.linspace(500.0, 6000.0, 1000)

    @jax.jit
    def pd_fn(v):
        sc = lrfcal.with_params(scene, **{k: x[:, None] for k, x in v.items()})
        return lrfcal.detection_probability(sc, rr)

    @jax.jit
    def rm_fn(v):
        return lrfcal.max_range(lrfcal.with_params(scene, **v)).range_m

    t_pd, t_rm = _median_time(lambda: pd_fn(vals), 7), _median_time(lambda: rm_fn(vals), 7)
    c, rho, al, cp = (np.asarray(d[k]) for k in ("C", "rho", "alpha_per_km", "cos_phi"))
    rn = np.asarray(rr)

    def gain(r, i):  # K(24) in NumPy: the formula a user would write
        x = 2 * 1.15**2 / (0.6e-3 * r) ** 2
        return (
            c[i]
            * 0.85
            * 0.45
            * np.exp(-2 * al[i] * 1e-3 * r)
            * rho[i]
            * cp[i]
            * (0.045**2 / 8)
            / r**2
            * (-np.expm1(-x))
        )

    n_loop = 400 if ctx.quick else 1000
    t0 = time.perf_counter()
    pd_np = [norm.cdf(8 * (0.33e6 * gain(rn, i) / 30e-9 - 1)) for i in range(n_loop)]
    t_pd_np = (time.perf_counter() - t0) * n / n_loop
    t0 = time.perf_counter()
    rm_np = [
        brentq(lambda r, i=i: np.log(0.33e6 * gain(r, i) / 30e-9), 10, 2e4, xtol=1e-10)
        for i in range(n_loop)
    ]
    t_rm_np = (time.perf_counter() - t0) * n / n_loop
    err_pd = float(np.max(np.abs(np.asarray(pd_fn(vals))[:n_loop] - np.asarray(pd_np))))
    err_rm = float(np.max(np.abs(np.asarray(rm_fn(vals))[:n_loop] / np.asarray(rm_np) - 1)))
    rows = [
        {
            "quantity": "P_d, 1000 ranges x 4000 draws",
            "lrfcal_ms": 1e3 * t_pd,
            "numpy_loop_ms": 1e3 * t_pd_np,
            "speedup": t_pd_np / t_pd,
            "target_ms": 100.0,
            "met": t_pd <= 0.1,
            "max_abs_error": err_pd,
        },
        {
            "quantity": "R_max, 4000 draws",
            "lrfcal_ms": 1e3 * t_rm,
            "numpy_loop_ms": 1e3 * t_rm_np,
            "speedup": t_rm_np / t_rm,
            "target_ms": 10.0,
            "met": t_rm <= 0.01,
            "max_abs_error": err_rm,
        },
    ]
    ctx.csv("forecast_scale", rows)
    _print_table(
        "forecast_scale",
        f"warm jitted forecasts on {src}, float64 (median of 7); baseline = NumPy/SciPy "
        f"loop over draws (timed on {n_loop}, scaled to {n}); error vs that loop (P_d: "
        "absolute; R_max: relative, brentq xtol 1e-10)",
        [
            ("quantity", "quantity", ""),
            ("lrfcal_ms", "lrfcal ms", ".2f"),
            ("numpy_loop_ms", "loop ms", ".0f"),
            ("speedup", "x loop", ".0f"),
            ("target_ms", "target ms", ".0f"),
            ("met", "met", ""),
            ("max_abs_error", "error", ".1e"),
        ],
        rows,
    )


SECTIONS: tuple[tuple[str, Callable[[_Ctx], None]], ...] = (
    ("forward", bench_forward),
    ("newton_steps", bench_root),
    ("ellipse_nodes", bench_ellipse),
    ("fading_nodes", bench_fading),
    ("sampler", bench_sampler),
    ("posterior_draws", bench_draws),
    ("forecast_scale", bench_forecast_scale),
)


def run_bench(quick: bool, out: Path, sections: Sequence[str] | None = None) -> list[Path]:
    """Run the benchmark sections, print one table per knob, write CSVs and plots.

    Args:
        quick: smaller sizes (about 2 minutes on 2 cores) instead of the full run.
        out: folder for ``<knob>.csv`` and ``<knob>_pareto.png``.
        sections: names from :data:`SECTIONS` to run (default: all).

    Returns:
        the files written.

    Raises:
        BenchError: after all sections ran, if any of them failed.
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = _Ctx(quick=quick, out=out)
    _header(quick, out)
    t_all = time.perf_counter()
    failed: list[tuple[str, BaseException]] = []
    for name, fn in SECTIONS:
        if sections is not None and name not in sections:
            continue
        t0 = time.perf_counter()
        try:
            fn(ctx)
        except Exception as e:  # noqa: BLE001 - reported, then re-raised at the end
            print(f"\n== [{name}] FAILED: {type(e).__name__}: {e}")
            traceback.print_exc()
            failed.append((name, e))
        print(f"({name}: {time.perf_counter() - t0:.1f} s)")
    for note in ctx.notes:
        print(f"note: {note}")
    print(f"\nwrote {len(ctx.written)} files to {out}: " + ", ".join(p.name for p in ctx.written))
    print(f"total {time.perf_counter() - t_all:.1f} s")
    if failed:
        names = ", ".join(n for n, _ in failed)
        raise BenchError(f"benchmark sections failed: {names}") from failed[0][1]
    return ctx.written
