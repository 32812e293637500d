"""``lrfcal sbc``: simulation-based calibration of the sampler."""

from __future__ import annotations

from pathlib import Path

from lrfcal.cli.common import (
    UserError,
    seed_arg,
    setup_jax,
)

PATHS = (("scene", "priors"), (), "out", ("sbc_ranks.csv", "sbc_summary.json", "sbc_ecdf.png"))


def run(args) -> int:
    if args.n_sims < 1:
        raise UserError(f"--n-sims: must be >= 1, got {args.n_sims}")
    setup_jax()
    from lrfcal.sbc import run_sbc_cli

    return run_sbc_cli(
        args.scene,
        args.n_sims,
        args.priors,
        args.seed,
        Path(args.out),
        args.draws,
        not args.no_progress,
    )


def add_parser(sub) -> None:
    p = sub.add_parser("sbc", help="simulation-based calibration of the sampler")
    p.add_argument("scene")
    p.add_argument("--n-sims", type=int, required=True)
    p.add_argument("--priors")
    p.add_argument("--seed", type=seed_arg(), default=0, help="0 <= seed < 2**32")
    p.add_argument("--draws", type=int, default=100)
    p.add_argument("--out", default="sbc-results")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
