"""Where one gradient of the log density goes: µs per gradient on reference problem (a)'s
model at 27, 300 and 3000 point rows, split into stages by ablation, beside the plain
numpyro + optimistix peer's gradient on the same rows (benchmarks.reference.NumpyroPeer),
timed in the same process.

    PYTHONPATH=src python -m benchmarks.gradient_profile [--rows 27,300,3000]

Rows: ``simulate(kruapech2010, n/3 per condition, seed=1)`` with problem (a)'s truth
and conditions, written as CSV (the peer reads the file; lrfcal reads the same file).

Stages (each a jitted program, timed by :func:`benchmarks.timing.median_time` at one
fixed point, the unconstrained start, the least median over :data:`ROUNDS` rounds;
every program is the previous one plus a stage, so a stage's time is a difference, and
XLA fuses each program on its own: a difference within the noise can be negative):

* ``ridge``: the unconstrained point -> the model's parameters (the ridge map, its
  Jacobian and the priors: the model's latent sites, the rows' sites left out by XLA);
* ``scene``: + the per-row scenes (``observation_model.row_scene``);
* ``bracket``: + the closed-form bracket of every row's root (``"fast"`` W0);
* ``lambertw``: the same with the exact Lambert W (``bracket="lambertw"``), shown as the
  extra cost of exact W0 calls (not part of the default gradient);
* ``newton``: + the default number of safeguarded Newton steps (``_solve_log_range``);
* ``likelihood``: the whole log density (forward);
* ``tangent``: the whole gradient less the forward log density (the implicit tangent
  of the roots and the backward pass of every stage).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "models/kruapech2010.toml"
PRIORS = ROOT / "models/kruapech2010_priors.toml"
CONDITIONS = [("clear", 0.05), ("haze", 0.25), ("mist", 0.8)]
TRUTH = {"C": 0.3, "rho": 0.21, "cos_phi": 0.5}
#: Rounds over all the programs; each program's time is its least median over them.
ROUNDS = 3


def _rows_csv(n: int, folder: Path) -> Path:
    import lrfcal
    from lrfcal.inference.simulate import simulate, write_csv_atomic

    rows, _ = simulate(
        lrfcal.load_scene(SCENE),
        n // 3,
        seed=1,
        sigma_obs=0.05,
        conditions=CONDITIONS,
        truth=TRUTH,
    )
    path = folder / f"rows_{n}.csv"
    write_csv_atomic(rows, path)
    return path


def profile(n: int, folder: Path) -> dict:
    import jax
    import jax.numpy as jnp

    import lrfcal
    from lrfcal.inference import observation_model as observation
    from lrfcal.inference.model import build_problem
    from lrfcal.inference.samplers.core import density
    from lrfcal.physics.link import log_required_gain
    from lrfcal.physics.rmax import _bracket, _solve_log_range

    from .reference import NumpyroPeer
    from .timing import median_time

    path = _rows_csv(n, folder)
    problem = build_problem(
        lrfcal.load_scene(SCENE), lrfcal.load_observations(path), lrfcal.load_priors(PRIORS)
    )
    spec, data = problem.spec, problem.data
    d = density(spec, data)
    x = d.x0
    steps = spec.newton_steps

    def params(xx):
        c = d.constrain_v(xx[None], data)
        return {k: v[0] for k, v in c.items()}

    def scene(xx):
        return observation.row_scene(spec, data["scene"], data["point"], params(xx))

    def total(tree):
        return sum(jnp.sum(jnp.asarray(v, float)) for v in jax.tree.leaves(tree))

    def bracket(xx, method):
        s = scene(xx)
        return total(_bracket(s, log_required_gain(s), method))

    def solve(xx):
        return total(_solve_log_range(scene(xx), 0.0, steps, "fast"))

    programs = {
        "ridge": lambda xx: total(params(xx)),
        "scene": lambda xx: total(scene(xx).params),
        "bracket": lambda xx: bracket(xx, "fast"),
        "lambertw": lambda xx: bracket(xx, "lambertw"),
        "newton": solve,
        "likelihood": lambda xx: d.logp(xx, data),
        "gradient": jax.grad(lambda xx: d.logp(xx, data)),
    }
    compiled = {k: jax.jit(f) for k, f in programs.items()}
    jitted = {k: (lambda f=f: f(x)) for k, f in compiled.items()}
    peer = NumpyroPeer(SCENE, path, PRIORS, newton_steps=steps)
    peer_grad = jax.jit(jax.grad(peer._log_density))
    x_peer = jnp.zeros(peer.ndim)
    jitted["peer_gradient"] = lambda: peer_grad(x_peer)
    # rounds over all programs, the least median of each: on a shared machine a burst of
    # load hits one round of one program, not all rounds
    t = {k: math.inf for k in jitted}
    for _ in range(ROUNDS):
        for k, f in jitted.items():
            t[k] = min(t[k], median_time(f, budget_s=1.0))
    stages = {
        "ridge": t["ridge"],
        "scene": t["scene"] - t["ridge"],
        "bracket": t["bracket"] - t["scene"],
        "newton": t["newton"] - t["bracket"],
        "likelihood": t["likelihood"] - t["newton"],
        "tangent": t["gradient"] - t["likelihood"],
    }
    return {"rows": n, "t": t, "stages": stages, "lambertw_extra": t["lambertw"] - t["bracket"]}


def main(argv=None) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="27,300,3000")
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()}, jax {jax.__version__}, {jax.devices()[0]}")
    head = (
        "| rows | gradient µs | peer µs | peer / lrfcal | "
        + " | ".join(["ridge", "scene", "bracket", "newton", "likelihood", "tangent"])
        + " | exact W0 extra µs |"
    )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(v) for v in args.rows.split(",")):
            r = profile(n, Path(tmp))
            g = r["t"]["gradient"]
            shares = " | ".join(f"{1e6 * v:.0f} ({v / g:.0%})" for v in r["stages"].values())
            print(
                f"| {n} | {1e6 * g:.0f} | {1e6 * r['t']['peer_gradient']:.0f} | "
                f"{r['t']['peer_gradient'] / g:.2f} | {shares} | {1e6 * r['lambertw_extra']:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
