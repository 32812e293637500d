"""Forecast scale benchmark (issue 5): P_d for 1000 ranges x 4000 draws and R_max for
4000 draws, warm, float64, against a NumPy/SciPy loop in the same process.

Run after `make demo` (it reads out/ref_a_posterior.nc):
    .venv/bin/python benchmarks/forecast_scale.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq
from scipy.stats import norm

jax.config.update("jax_enable_x64", True)
import lrfcal  # noqa: E402
from lrfcal.forecast import posterior_draws  # noqa: E402


def median_time(f, *a, n=20):
    jax.block_until_ready(f(*a))
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main():
    dt = lrfcal.read_posterior("out/ref_a_posterior.nc")
    s = lrfcal.load_scene("models/kruapech2010.toml")
    d = posterior_draws(dt, {"condition": "haze"})
    vals = {k: jnp.asarray(v) for k, v in d.items() if k != "sigma_obs"}
    rr = jnp.linspace(500.0, 6000.0, 1000)

    def pd(v):
        sc = lrfcal.with_params(s, **{k: x[:, None] for k, x in v.items()})
        return lrfcal.detection_probability(sc, rr)

    pd_fn = jax.jit(pd)
    rm_fn = jax.jit(lambda v: lrfcal.max_range(lrfcal.with_params(s, **v)).range_m)
    tp, tr = median_time(pd_fn, vals), median_time(rm_fn, vals)

    c, rho, al, cp = (np.asarray(d[k]) for k in ("C", "rho", "alpha_per_km", "cos_phi"))
    rn = np.asarray(rr)

    def gain(r, i):  # K(24), written out in NumPy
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

    n_loop = 400
    t0 = time.perf_counter()
    for i in range(n_loop):
        norm.cdf(8 * (0.33e6 * gain(rn, i) / 30e-9 - 1))
    tpn = (time.perf_counter() - t0) * len(c) / n_loop
    t0 = time.perf_counter()
    for i in range(n_loop):
        brentq(lambda r, i=i: np.log(0.33e6 * gain(r, i) / 30e-9), 10, 2e4, xtol=1e-10)
    trn = (time.perf_counter() - t0) * len(c) / n_loop
    print(
        f"P_d 1000 ranges x {len(c)} draws: lrfcal {tp * 1e3:.1f} ms, NumPy loop "
        f"{tpn * 1e3:.0f} ms ({tpn / tp:.0f}x)"
    )
    print(
        f"R_max {len(c)} draws: lrfcal {tr * 1e3:.2f} ms, NumPy + brentq loop "
        f"{trn * 1e3:.0f} ms ({trn / tr:.0f}x)"
    )


if __name__ == "__main__":
    main()
