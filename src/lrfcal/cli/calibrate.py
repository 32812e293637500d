"""``lrfcal calibrate``: posterior over C, rho, alpha, cos phi from observations."""

from __future__ import annotations

import sys

from lrfcal.cli.common import (
    NO_PROGRESS,
    add_cluster_options,
    cluster_where,
    int_at_least,
    progress_on,
    seed_arg,
    setup_jax,
)
from lrfcal.counts import DEFAULT_NEWTON_STEPS
from lrfcal.errors import UserError

#: NUTS chains without --chains: host devices to start (lrfcal.calibrate runs as many)
DEFAULT_CHAINS = 4

#: the summary table ``calibrate --by`` writes beside the units' posterior files
FLEET_SUMMARY = "fleet_summary.csv"


def PATHS(args) -> tuple:  # noqa: N802 - the command modules' PATHS (cli/paths.py)
    """One posterior file; with ``--by``, a folder of them and the fleet summary."""
    if getattr(args, "by", None):
        return (("scene", "data", "priors"), (), "out", (FLEET_SUMMARY,))
    return (("scene", "data", "priors"), (("out", (".nc",)),), None, ())


def run(args) -> int:
    chains = args.chains
    if chains is not None and args.sampler != "nuts":
        raise UserError(f"--chains: the {args.sampler} sampler has no chains")
    if args.walkers is not None and args.sampler != "emcee":
        raise UserError("--walkers: only the emcee sampler has walkers")
    from lrfcal.inference.calibrate import MAX_CHAINS  # before one device per chain

    if chains is not None and chains > MAX_CHAINS:
        raise UserError(f"--chains: at most {MAX_CHAINS}, got {chains}")
    fleet_only = {
        "--workers": args.workers,
        "--scheduler": args.scheduler,
        "--batch-size": args.batch_size,
    }
    used = [name for name, value in fleet_only.items() if value is not None]
    if args.by is None and used:
        raise UserError(f"{used[0]}: only with --by (a fleet of units)")
    setup_jax(devices=(chains or DEFAULT_CHAINS) if args.sampler == "nuts" else 1)
    if args.by is not None:
        return run_fleet(args)
    import lrfcal
    from lrfcal.inference.calibrate import calibrate
    from lrfcal.inference.diagnostics import format_report
    from lrfcal.inference.observations import load_observations
    from lrfcal.inference.posterior import write_posterior
    from lrfcal.inference.priors import load_priors, scene_priors

    scene = lrfcal.load_scene(args.scene)
    obs = load_observations(args.data)
    priors = load_priors(args.priors) if args.priors else scene_priors(scene)
    print(
        f"calibrating {scene.name} on {obs.path}: {obs.counts()}; sampler {args.sampler}, "
        f"likelihood {args.likelihood}",
        file=sys.stderr,
    )
    _note_unused_groups(obs, priors)
    dt = calibrate(scene, obs, priors, progress=progress_on(args), **_sampler_options(args))
    write_posterior(dt, args.out)
    print(format_report(dt))
    print(f"\nwrote {args.out}")
    import json

    if args.strict and not json.loads(dt.attrs["gate"])["passed"]:
        print("error: diagnostics gate failed (--strict)", file=sys.stderr)
        return 1
    return 0


def _note_unused_groups(obs, priors) -> None:
    """One stderr line per group column (other than ``condition``) with several labels
    that no prior is given per: its rows are calibrated together, as one system, which a
    fleet table passed without ``--by`` is not meant to be."""
    per = {p.per for p in (priors or {}).values()}
    for col, (_codes, labels) in obs.groups.items():
        if col != "condition" and col not in per and len(labels) > 1:
            print(
                f"note: {obs.path}: column {col!r} ({len(labels)} labels) is in no prior: "
                f"its rows are calibrated together as one system (--by {col} calibrates "
                "each label on its own; a prior with per = "
                f'"{col}" gives each its own value)',
                file=sys.stderr,
            )


def _sampler_options(args) -> dict:
    """The sampler keywords of ``lrfcal.calibrate`` / ``calibrate_many`` from the flags."""
    kw = {"walkers": args.walkers} if args.sampler == "emcee" else {}
    return dict(
        sampler=args.sampler,
        likelihood=args.likelihood,
        robust=args.robust,
        chains=args.chains,
        draws=args.draws,
        warmup=args.warmup,
        seed=args.seed,
        newton_steps=DEFAULT_NEWTON_STEPS if args.newton_steps is None else args.newton_steps,
        pointwise_draws=args.pointwise_draws,
        **kw,
    )


def run_fleet(args) -> int:
    """``calibrate --by COLUMN``: one posterior per unit in the --out folder, and the
    fleet summary table; exit 1 when a unit did not calibrate (or, with --strict, failed
    the gate)."""
    from pathlib import Path

    import lrfcal
    from lrfcal.inference.fleet import calibrate_many, fleet_summary, write_fleet_summary
    from lrfcal.inference.observations import split_observations
    from lrfcal.inference.posterior import write_posterior
    from lrfcal.inference.priors import load_priors, scene_priors

    scene = lrfcal.load_scene(args.scene)
    priors = load_priors(args.priors) if args.priors else scene_priors(scene)
    out = Path(args.out)
    units = split_observations(args.data, by=args.by)  # a bad --by column: before any work
    files: dict[str, str] = {}
    for unit in units:
        name = f"{safe_name(unit)}.nc"
        if name in files:
            raise UserError(
                f"--by {args.by}: units {files[name]!r} and {unit!r} would both be written "
                f"to {out / name}; give them labels that differ in letters, digits, - _ or ."
            )
        files[name] = unit
    where = cluster_where(args)
    print(f"calibrating {scene.name} on {args.data} by {args.by} {where}", file=sys.stderr)
    results = calibrate_many(
        scene,
        units,
        priors,
        client=args.scheduler,
        workers=args.workers,
        by=args.by,
        batch_size=args.batch_size,
        progress=progress_on(args),
        **_sampler_options(args),
    )
    rows = fleet_summary(results)
    for unit, res in results.items():
        if not isinstance(res, Exception):
            write_posterior(res, out / f"{safe_name(unit)}.nc")
    write_fleet_summary(rows, out / FLEET_SUMMARY)
    bad = [r for r in rows if r["error"]]
    failed = [r for r in rows if r["gate"].startswith("failed")]
    for r in bad:
        print(f"error: unit {r['unit']}: {r['error']}", file=sys.stderr)
    print(
        f"{len(rows) - len(bad)} of {len(rows)} units calibrated ({len(failed)} failed the "
        f"gate); wrote {out / FLEET_SUMMARY}"
    )
    return 1 if bad or (args.strict and failed) else 0


def safe_name(unit: str) -> str:
    """A unit label as a file name: letters, digits, ``-``, ``_`` and ``.`` kept, any
    other character ``_`` (``line 3/a`` -> ``line_3_a``)."""
    import re

    name = re.sub(r"[^A-Za-z0-9._-]", "_", unit)
    return "_" + name if name.startswith(".") or not name else name


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="posterior over C, rho, alpha, cos phi from data")
    p.add_argument("scene", help="scene .toml file")
    p.add_argument("data", help="observations .csv file")
    p.add_argument(
        "--priors", help="priors .toml file (default: the scene's [priors], else lrfcal's)"
    )
    p.add_argument(
        "--sampler",
        choices=("nuts", "emcee", "map"),
        default="nuts",
        help="NUTS (numpyro), emcee's ensemble, or the MAP with a Laplace approximation",
    )
    p.add_argument(
        "--likelihood",
        choices=("range", "signal"),
        default="range",
        help="point rows: range (exact, a root solve per row) or signal (linearised in "
        "the received signal, cheaper)",
    )
    p.add_argument("--robust", action="store_true", help="Student-t point likelihood")
    p.add_argument(
        "--chains",
        type=int_at_least(1),
        default=None,
        help=f"NUTS chains (default {DEFAULT_CHAINS})",
    )
    p.add_argument(
        "--walkers", type=int_at_least(1), default=None, help="emcee walkers (default 4·dim)"
    )
    p.add_argument("--draws", type=int_at_least(1), default=1000, help="draws per chain")
    p.add_argument("--warmup", type=int_at_least(0), default=500, help="warmup steps per chain")
    p.add_argument("--seed", type=seed_arg(), default=0, help="0 <= seed < 2**32")
    p.add_argument(
        "--newton-steps",
        type=int,
        default=None,
        help="Newton steps of the R_max solve in the likelihood (default: lrfcal's, "
        f"{DEFAULT_NEWTON_STEPS}; recorded in the posterior, forecasts reuse it)",
    )
    p.add_argument(
        "--pointwise-draws",
        type=int_at_least(1),
        default=None,
        help="draws per chain kept in the per-row groups (default: all while rows x draws "
        "<= 4e6, else evenly thinned)",
    )
    p.add_argument("--strict", action="store_true", help="non-zero exit if the gate fails")
    p.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    p.add_argument(
        "--by",
        default=None,
        metavar="COLUMN",
        help="a fleet: calibrate each unit (the rows of one label of this group column, "
        "e.g. unit) on its own; --out is then a folder of UNIT.nc files and "
        f"{FLEET_SUMMARY}",
    )
    p.add_argument(
        "--batch-size",
        type=int_at_least(1),
        default=None,
        help="with --by: units run side by side in one vmapped program (default: 1 on a "
        "CPU, where that is fastest, 8 on an accelerator)",
    )
    add_cluster_options(p, "with --by: run the batches")
    p.add_argument(
        "--out",
        required=True,
        help="posterior .nc file (written atomically); with --by, a folder",
    )
    p.set_defaults(func=run)
