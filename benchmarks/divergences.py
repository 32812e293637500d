"""Divergent transitions of NUTS at its defaults (4 chains, 500 + 1000, dense mass,
target_accept 0.9, MAP start) on the bundled calibration problems and on new data of
reference problem (c)'s shape, per seed; where the sampler shears the ridge by α
(``lrfcal.inference.model.sheared``), also the same runs in the unsheared coordinates
(the data without ``ridge_shear``), side by side.

    PYTHONPATH=src python -m benchmarks.divergences [--seeds 10] [--problems ref_c,...]

Problems: ``ref_a``, ``ref_b``, ``table1``, ``ref_c`` with their bundled priors;
``ref_c_alpha_free`` (its rows under the scene's default priors: α free);
``new_c`` and ``new_c_alpha_free`` (trial rows at (c)'s ranges and shots, simulated
with ``lrfcal.simulate`` at seed 100 + s from (c)'s true values). Prints a markdown
table and the load average.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

PROBLEMS = ("ref_a", "ref_b", "table1", "ref_c", "ref_c_alpha_free", "new_c", "new_c_alpha_free")


def _problem(name: str, seed: int):
    """The Problem (``build_problem``) of ``name`` for seed ``seed``."""
    import pandas as pd

    import lrfcal
    from lrfcal.examples import load
    from lrfcal.inference.model import build_problem
    from lrfcal.inference.simulate import simulate

    base = name.removesuffix("_alpha_free")
    ex = load("ref_c" if base == "new_c" else base)
    priors = None if name.endswith("_alpha_free") else ex.priors
    obs = ex.observations
    if base == "new_c":
        table = pd.read_csv(ex.paths["data"], comment="#")
        truth = {k: v for k, v in (ex.truth or {}).items() if k in ("C", "rho", "cos_phi")}
        rows, _ = simulate(
            ex.scene,
            0,
            seed=100 + seed,
            trials=[float(r) for r in table["range_m"]],
            shots=int(table["shots"].iloc[0]),
            truth=truth,
        )
        obs = lrfcal.load_observations(pd.DataFrame(rows))
    return build_problem(ex.scene, obs, priors, pad_rows=True)


def main(argv=None) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    from lrfcal.inference.samplers.nuts import run_nuts

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--problems", default=",".join(PROBLEMS))
    args = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()}")
    print("| problem | sheared | divergences per seed (sum) | unsheared coordinates (sum) |")
    print("|---|---|---|---|")
    for name in args.problems.split(","):
        counts: dict[str, list[int]] = {"on": [], "off": []}
        sheared = False
        t0 = time.perf_counter()
        for s in range(args.seeds):
            p = _problem(name, s)
            sheared = "ridge_shear" in p.data
            runs = {"on": p}
            if sheared:
                plain = {k: v for k, v in p.data.items() if k != "ridge_shear"}
                runs["off"] = dataclasses.replace(p, data=plain)
            for key, prob in runs.items():
                res = run_nuts(prob, seed=s, progress=False)
                counts[key].append(int(res.stats["diverging"].sum()))
        on = f"{', '.join(map(str, counts['on']))} ({sum(counts['on'])})"
        off = f"{', '.join(map(str, counts['off']))} ({sum(counts['off'])})" if sheared else "-"
        secs = time.perf_counter() - t0
        print(f"| {name} | {'yes' if sheared else 'no'} | {on} | {off} |  <!-- {secs:.0f} s -->")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
