"""A warm ``lrfcal.calibrate`` on reference problem (a), split into sampling
(``run_nuts``) and building the output (``posterior.assemble``: predictive draws,
pointwise log-likelihood, the gate, the DataTree), both timed in the same process.

    PYTHONPATH=src python -m benchmarks.calibrate_split [--calls 4] [--profile]

The first call compiles; the others are warm. ``--profile`` prints cProfile's top
entries of the last output step.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    import lrfcal
    from lrfcal.inference.model import build_problem
    from lrfcal.inference.posterior import assemble
    from lrfcal.inference.samplers.nuts import run_nuts

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=4)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()}")
    problem = build_problem(
        lrfcal.load_scene(ROOT / "models/kruapech2010.toml"),
        lrfcal.load_observations(ROOT / "data/ref_a_kruapech_visibility.csv"),
        lrfcal.load_priors(ROOT / "models/kruapech2010_priors.toml"),
    )
    prof = None
    for i in range(args.calls):
        t0 = time.perf_counter()
        res = run_nuts(problem, seed=i, progress=False)
        t1 = time.perf_counter()
        if args.profile and i == args.calls - 1:
            prof = cProfile.Profile()
            prof.enable()
        assemble(problem, res, seed=i, prior_draws=1000, pointwise_draws=None)
        t2 = time.perf_counter()
        warm = "compile" if i == 0 else "warm"
        print(
            f"call {i} ({warm}): sampling {t1 - t0:.3f} s, output {t2 - t1:.3f} s, "
            f"output share {(t2 - t1) / (t2 - t0):.1%}",
            flush=True,
        )
    if prof is not None:
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(25)
        print(out.getvalue())


if __name__ == "__main__":
    main()
