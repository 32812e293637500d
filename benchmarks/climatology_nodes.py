"""Quantile nodes of a named climatology distribution: ``nodes=K`` of
``lognormal:visibility_km,median=10,sigma=0.8`` in ``availability()``.

A distribution is evaluated at K quantile nodes x_k = F⁻¹((k − ½)/K) of weight 1/K; for
R_max monotone in visibility the per-draw A_s(R) is then within 1/(2K) of exact
(lrfcal.decisions.climatology). Error: max over 200 ranges (0.3-10 km) of |Δ A(R)|, the
posterior-mean availability curve, against the same call at a large K (full: 16384, so
the reference itself is within 1/(2·16384) = 3e-5; the same posterior draws). A second
series draws K visibilities at random (plain Monte Carlo, seed 0, weight 1 each) for
the same K: what the quadrature buys. Time: one warm ``availability()`` call; no
independent baseline (the error column is the trade).
"""

from __future__ import annotations

import numpy as np

from .schema import Row
from .timing import median_time

KNOB = "climatology_nodes"
TITLE = "availability over lognormal:visibility_km (median 10, sigma 0.8) by nodes=K vs large K"
ORDER = 93
SPEC = "lognormal:visibility_km,median=10,sigma=0.8"
MEDIAN_KM, SIGMA = 10.0, 0.8


def _monte_carlo(k: int, seed: int = 0):
    from lrfcal.decisions.climatology import Climatology

    v = np.exp(np.log(MEDIAN_KM) + SIGMA * np.random.default_rng(seed).standard_normal(k))
    rows = tuple(f"sample {i + 1}" for i in range(k))
    return Climatology({"visibility_km": v}, np.ones(k), f"monte carlo {SPEC}, {k}", rows)


def run(ctx) -> list[Row]:
    import lrfcal
    from lrfcal.decisions.availability import availability
    from lrfcal.decisions.climatology import DEFAULT_NODES, climatology_from_spec

    dt = ctx.posterior()
    scene = lrfcal.load_scene(ctx.file("models/kruapech2010.toml"))
    n_d = ctx.pick(20, 200, 1000)
    k_ref = ctx.pick(1024, 4096, 16384)
    ks = ctx.pick((8, 64), (8, 32, 64, 256), (8, 16, 32, 64, 128, 256, 1024))
    ranges = np.geomspace(300.0, 10_000.0, 200)

    def call(clim):
        ds = availability(dt, clim, scene, ranges, max_draws=n_d, levels=(0.9,))
        return ds["availability"].values

    ref = call(climatology_from_spec(f"{SPEC},nodes={k_ref}"))
    rows = []
    for series, make in (
        ("quantile nodes", lambda k: climatology_from_spec(f"{SPEC},nodes={k}")),
        ("Monte Carlo samples", _monte_carlo),
    ):
        for k in ks:
            clim = make(k)
            t = median_time(lambda c=clim: call(c), 3)
            err = float(np.max(np.abs(call(clim) - ref)))
            rows.append(
                Row(
                    knob=KNOB,
                    setting=f"nodes={k}" if series == "quantile nodes" else f"{k} samples",
                    seconds_per_item=t,
                    items=1,
                    error=err,
                    error_metric="max over 0.3-10 km of |Δ A(R)|, posterior-mean availability",
                    reference=f"availability() at nodes={k_ref} (itself within 1/(2K))",
                    baseline="",
                    baseline_seconds_per_item=float("nan"),
                    series=series,
                    default=series == "quantile nodes" and k == DEFAULT_NODES,
                    item=f"availability call ({n_d} draws)",
                )
            )
    parts = []
    for r in rows:
        if r.series == "quantile nodes":
            k = int(r.setting.split("=")[1])
            parts.append(f"K={k}: {r.error:.1e} (1/2K = {0.5 / k:.0e})")
    ctx.note("climatology_nodes: max |Δ A| " + ", ".join(parts))
    return rows
