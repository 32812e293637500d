"""The diagnostics gate on a reference problem (a) posterior: ``gate(dt)`` as it is
(R-hat and bulk/tail ESS vectorised over entries) against the same gate on
arviz_stats' per-entry array functions (``array_stats.rhat``, ``array_stats.ess``),
timed in one process, calls interleaved.

    PYTHONPATH=src python -m benchmarks.gate_timing [--calls 20]

Prints the load average, the median and fastest call of each, and whether the two
gates return the same dict (they should: the numbers are arviz_stats' bit for bit).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@contextmanager
def arviz_statistics():
    """The gate with arviz_stats' array functions in place of its own R-hat and ESS."""
    from arviz_stats.base import array_stats

    from lrfcal.inference import diagnostics as d

    def peer(a, prob):
        return (
            array_stats.rhat(a, chain_axis=0, draw_axis=1),
            array_stats.ess(a, chain_axis=0, draw_axis=1, method="bulk"),
            array_stats.ess(a, chain_axis=0, draw_axis=1, method="tail", prob=prob),
        )

    saved, d._sampling_statistics = d._sampling_statistics, peer
    try:
        yield
    finally:
        d._sampling_statistics = saved


def main(argv=None) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    import lrfcal
    from lrfcal.inference.diagnostics import gate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20)
    args = ap.parse_args(argv)
    dt = lrfcal.calibrate(
        lrfcal.load_scene(ROOT / "models/kruapech2010.toml"),
        lrfcal.load_observations(ROOT / "data/ref_a_kruapech_visibility.csv"),
        lrfcal.load_priors(ROOT / "models/kruapech2010_priors.toml"),
        progress=False,
    )
    post = dt["posterior"]
    print(f"posterior: {post.sizes['chain']} chains x {post.sizes['draw']} draws")
    print(f"load average before {os.getloadavg()}")
    times = {"arviz_stats": [], "vectorised": []}
    results = {}
    for _ in range(args.calls + 1):  # the first round warms both up and is dropped
        with arviz_statistics():
            t0 = time.perf_counter()
            results["arviz_stats"] = gate(dt)
            times["arviz_stats"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        results["vectorised"] = gate(dt)
        times["vectorised"].append(time.perf_counter() - t0)
    print(f"load average after {os.getloadavg()}")
    for k, v in times.items():
        v = v[1:]
        print(
            f"gate with {k:<11}: median {1e3 * statistics.median(v):.2f} ms, "
            f"fastest {1e3 * min(v):.2f} ms ({len(v)} calls)"
        )
    same = results["arviz_stats"] == results["vectorised"]
    print(f"same gate dict: {same}  checks: {results['vectorised']['checks']}")


if __name__ == "__main__":
    main()
