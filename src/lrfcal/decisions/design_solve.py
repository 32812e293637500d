r"""The numerical core of :func:`lrfcal.decisions.design.design`: the compiled kernel
(g, dg/dx and the per-draw quantity for a batch of design points), the grid that finds
the sense and the crossings, and safeguarded Newton that refines them.

g is log Q − log b for a range requirement and Q − b for P_d, Q the (1 − c) quantile of
the per-draw quantity over the posterior draws (NumPy's linear rule, so dg/dx is the
interpolated gradient of the two order statistics).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from lrfcal.forecast import ForecastError
from lrfcal.inference.observation import (
    detection_probability_reported,
    log_reported_max_range,
    reported_range_at_probability,
)
from lrfcal.scene import Scene, with_params

__all__ = ["DesignError", "design_kernel", "design_axis", "classify", "refine", "solve_rows"]


class DesignError(ForecastError):
    """A design request that cannot be answered as posed (bad variable, bounds, field)."""


def _per_draw(scene: Scene, sigma, kind: str, level: float, newton_steps: int):
    if kind == "range_at_pd":
        return reported_range_at_probability(scene, level, sigma=sigma, newton_steps=newton_steps)
    if kind == "max_range":
        return jnp.exp(log_reported_max_range(scene, newton_steps=newton_steps)[0])
    return detection_probability_reported(scene, level)


@functools.partial(
    jax.jit, static_argnames=("fields", "logs", "kind", "level", "newton_steps", "has_sigma")
)
def design_kernel(
    scene, draws, sigma, coords, bound, q, *, fields, logs, kind, level, newton_steps, has_sigma
):
    """g, dg/d(last coordinate) and the per-draw quantity for a batch of design points.

    Args:
        scene: the scene with the conditions set.
        draws: ``{name: (S,)}`` posterior draws.
        sigma: (S,) ``sigma_obs`` per draw (used where ``has_sigma``).
        coords: (B, k) one row per point, column j the coordinate of ``fields[j]``
            (log x where ``logs[j]``).
        bound: the requirement's bound [m or 1].
        q: the quantile level 1 − c.

    Returns:
        g (B,), dg/dt (B,) and the per-draw quantity (B, S) [m or 1].
    """

    def g_of(last):
        cols = [coords[:, j] for j in range(len(fields) - 1)] + [last]
        vals = {f: (jnp.exp(c) if lg else c)[:, None] for f, c, lg in zip(fields, cols, logs)}
        s = with_params(scene, **{k: v[None, :] for k, v in draws.items()}, **vals)
        per = _per_draw(s, sigma[None, :] if has_sigma else None, kind, level, newton_steps)
        per = jnp.broadcast_to(per, (coords.shape[0], sigma.shape[0]))
        big_q = jnp.quantile(per, q, axis=-1)
        g = jnp.log(big_q) - jnp.log(bound) if kind != "pd_at_range" else big_q - bound
        return jnp.sum(g), (g, per)

    dg, (g, per) = jax.grad(g_of, has_aux=True)(coords[:, -1])
    return g, dg, per


def design_axis(lo: float, hi: float, n: int) -> tuple[bool, np.ndarray]:
    """(log axis?, n grid coordinates): log-spaced when lo > 0 (coordinates are log x)."""
    if lo > 0:
        return True, np.linspace(math.log(lo), math.log(hi), n)
    return False, np.linspace(lo, hi, n)


def refine(evaluate, a, b, ga, gb, *, xtol: float, max_iter: int) -> np.ndarray:
    """Roots of g in the brackets [a, b] (arrays, g(a)·g(b) ≤ 0): safeguarded Newton,
    all brackets in one batch; bisection where a Newton step leaves its bracket.

    ``evaluate(t)`` returns (g, dg/dt, ...) at the points t (one per bracket)."""
    t = np.where(gb != ga, a - ga * (b - a) / np.where(gb != ga, gb - ga, 1.0), 0.5 * (a + b))
    for _ in range(max_iter):
        g, dg, _ = evaluate(t)
        left = np.sign(g) == np.sign(ga)
        a, ga = np.where(left, t, a), np.where(left, g, ga)
        b, gb = np.where(left, b, t), np.where(left, gb, g)
        with np.errstate(divide="ignore", invalid="ignore"):
            new = t - g / dg
        bad = ~np.isfinite(new) | (new <= np.minimum(a, b)) | (new >= np.maximum(a, b))
        new = np.where(bad, 0.5 * (a + b), new)
        done = (np.abs(new - t) <= xtol * (1.0 + np.abs(t))) | (g == 0)
        t = np.where(g == 0, t, new)
        if done.all():
            break
    return t


def classify(g: np.ndarray, rtol: float = 1e-12):
    """Per row of grid values g (B, n): sense (+1 increasing, −1 decreasing, 0 neither)
    and the indices i of sign changes between grid points i and i + 1."""
    d = np.diff(g, axis=-1)
    flat = np.abs(d) <= rtol * (1.0 + np.abs(g[..., 1:]))
    up, down = np.all((d > 0) | flat, axis=-1), np.all((d < 0) | flat, axis=-1)
    sense = np.where(up & ~down, 1, np.where(down & ~up, -1, 0))
    crossings = [np.flatnonzero((row[:-1] >= 0) != (row[1:] >= 0)) for row in g]
    return sense, crossings


def _status(g_grid, grid, sense, crossings):
    """Per row: status, the answer coordinate where it is a bound, and the brackets."""
    rows = g_grid.shape[0]
    t = np.full(rows, np.nan)
    status = np.empty(rows, object)
    brackets = []  # (row, i)
    for r in range(rows):
        cr = crossings[r]
        if sense[r] == 0:
            status[r] = "not_monotone"
            brackets += [(r, i) for i in cr]
        elif cr.size:
            status[r] = "root"
            brackets.append((r, cr[0]))
        elif g_grid[r, 0] >= 0:  # met everywhere: the cheapest end
            status[r], t[r] = "met_everywhere", grid[0] if sense[r] > 0 else grid[-1]
        else:  # met nowhere: the best end
            status[r], t[r] = "not_met", grid[-1] if sense[r] > 0 else grid[0]
    return status, t, brackets


def solve_rows(evaluate, fixed: np.ndarray, grid: np.ndarray, *, xtol: float, max_iter: int):
    """The 1-D answer in the last variable for every row of ``fixed`` (B, k−1).

    Returns the grid g (B, n), the answer coordinate t (B,) (NaN where none), the status
    per row, the sense per row and the refined crossings per row."""
    n, rows = grid.size, fixed.shape[0]
    coords = np.concatenate([np.repeat(fixed, n, axis=0), np.tile(grid, rows)[:, None]], 1)
    g_grid = evaluate(coords)[0].reshape(rows, n)
    if not np.all(np.isfinite(g_grid)):
        raise DesignError("the requirement's quantity is not finite at some design values")
    sense, crossings = classify(g_grid)
    status, t, brackets = _status(g_grid, grid, sense, crossings)
    roots = {}
    if brackets:
        rr = np.array([r for r, _ in brackets])
        ii = np.array([i for _, i in brackets])
        fix = fixed[rr]

        def one(tt):
            return evaluate(np.concatenate([fix, tt[:, None]], axis=1))

        found = refine(
            one,
            grid[ii],
            grid[ii + 1],
            g_grid[rr, ii],
            g_grid[rr, ii + 1],
            xtol=xtol,
            max_iter=max_iter,
        )
        for r, v in zip(rr, found, strict=True):
            roots.setdefault(int(r), []).append(float(v))
    for r in range(rows):
        if status[r] == "root":
            t[r] = roots[r][0]
    return g_grid, t, status, sense, [roots.get(r, []) for r in range(rows)]
