"""Site maps: sites per second in this process and on 1 and 2 local dask workers.

``availability_map`` (lrfcal.decisions.sitemap) of a SYNTHETIC site set made on the fly
by ``synthetic_sites`` (the generator of the bundled data/sites_synthetic.nc): quick and
full 1000 sites × 200 readings (tiny: 12 × 40, in-process only: a LocalCluster takes
longer to start than the tiny budget), reference problem (a)'s posterior, 64 sites per
chunk. Series "sites": in-process (the default, and the baseline of every row, so
``baseline_seconds_per_item / seconds_per_item`` is the throughput ratio against
in-process) and a ``LocalCluster(n_workers=N, processes=True, threads_per_worker=1)``
for N = 1, 2, each worker warmed (its programs compiled) before the timed run. Error:
max |ΔA(R)| of the map against the in-process map (0: the same bits). Series "8760
hours": the in-process cost per site of an hourly year (8760 readings), for the cost
model in docs/decisions.md. The notes give the per-chunk cost, the scheduler overhead
per task (a no-op task's round trip) and the cluster start-up time.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from .schema import Row

KNOB = "sites"
TITLE = "site maps: sites per second in-process vs 1 and 2 local dask workers"
ORDER = 94
CHUNK = 64


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _cluster_rows(ctx, path, sites, draws, base, t_in, n_sites) -> list[Row]:
    import distributed

    from lrfcal.decisions.sitemap import availability_map, synthetic_sites

    warm = synthetic_sites(4, sites.sizes["time"], seed=1)
    rows = []
    for n in (1, 2):
        t_start, cluster = _timed(
            lambda n=n: distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
        )
        client = distributed.Client(cluster)
        try:
            import jax

            x64 = jax.config.jax_enable_x64

            def warm_up(x64=x64):  # runs in each worker: its programs compiled
                import jax

                jax.config.update("jax_enable_x64", x64)
                availability_map(path, warm, max_draws=draws, chunk=CHUNK)

            client.run(warm_up)
            client.gather([client.submit(int, i, pure=False) for i in range(100)])  # warm
            t_tasks = []
            for _ in range(3):
                t0 = time.perf_counter()
                client.gather([client.submit(int, i, pure=False) for i in range(100)])
                t_tasks.append((time.perf_counter() - t0) / 100)
            overhead = statistics.median(t_tasks)
            t0 = time.perf_counter()
            m = availability_map(path, sites, max_draws=draws, chunk=CHUNK, client=client)
            t = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
        err = float(np.max(np.abs(m["availability"].values - base["availability"].values)))
        ctx.note(
            f"sites: {n} worker(s): {n_sites / t:.1f} sites/s ({t_in / t:.2f}x in-process), "
            f"cluster start {t_start:.1f} s, scheduler overhead {overhead * 1e3:.2f} ms/task "
            "(no-op round trip, submitted 100 at a time)"
        )
        rows.append(
            Row(
                KNOB,
                f"{n} worker{'s' if n > 1 else ''}",
                t / n_sites,
                n_sites,
                err,
                "max |dA(R)| vs the in-process map",
                "in-process availability_map, same seed",
                "in-process",
                t_in / n_sites,
                series="sites",
                item="site",
            )
        )
    return rows


def run(ctx) -> list[Row]:
    import tempfile
    from pathlib import Path

    import lrfcal

    sizes = ctx.pick((12, 40, 20, 2), (1000, 200, 200, 16), (1000, 200, 1000, 64))
    with tempfile.TemporaryDirectory(prefix="lrfcal-sites-") as folder:
        path = Path(folder) / "posterior.nc"
        lrfcal.write_posterior(ctx.posterior(), path)  # the workers read the file
        return measure(ctx, path, *sizes, clusters=ctx.size != "tiny")


def measure(ctx, path, n_sites: int, n_t: int, draws: int, n_year: int, clusters: bool):
    """The rows: ``n_sites`` × ``n_t`` readings, ``draws`` posterior draws (the
    posterior file ``path``), ``n_year`` sites of 8760 readings; the cluster rows if
    ``clusters``."""
    from lrfcal.decisions.sitemap import availability_map, synthetic_sites

    sites = synthetic_sites(n_sites, n_t)
    availability_map(path, sites.isel(site=slice(0, 2)), max_draws=draws, chunk=CHUNK)  # compile
    t_in, base = _timed(lambda: availability_map(path, sites, max_draws=draws, chunk=CHUNK))
    chunks = -(-n_sites // CHUNK)
    ctx.note(
        f"sites: in-process {n_sites / t_in:.1f} sites/s ({n_sites} sites x {n_t} readings, "
        f"{base.attrs['draws']} draws), {t_in / chunks:.3f} s per chunk of {CHUNK}"
    )
    rows = [
        Row(
            KNOB,
            "in-process",
            t_in / n_sites,
            n_sites,
            0.0,
            "max |dA(R)| vs the in-process map",
            "in-process availability_map, same seed",
            "in-process",
            t_in / n_sites,
            series="sites",
            default=True,
            item="site",
        )
    ]
    year = synthetic_sites(n_year, 8760, seed=2)
    availability_map(path, year.isel(site=[0]), max_draws=draws)  # compile T = 8760
    t_y, _ = _timed(lambda: availability_map(path, year, max_draws=draws, chunk=CHUNK))
    n_y = year.sizes["site"]
    ctx.note(f"sites: 8760 hourly readings: {t_y / n_y * 1e3:.1f} ms per site in-process")
    rows.append(
        Row(
            KNOB,
            "in-process, 8760 readings",
            t_y / n_y,
            n_y,
            float("nan"),
            "n/a (the cost of an hourly year per site)",
            "none: a cost row, no accuracy compared",
            series="8760 hours",
            item="site",
        )
    )
    if clusters:
        rows += _cluster_rows(ctx, path, sites, draws, base, t_in, n_sites)
    return rows
