"""``lrfcal range``: R_max, regime, closed forms and R at P_d for one scene."""

from __future__ import annotations

from lrfcal.cli.common import (
    UserError,
    positive,
    scene_with_atmosphere,
    setup_jax,
)
from lrfcal.range_report import range_report

__all__ = ["PATHS", "add_parser", "range_report", "run"]

PATHS = (("scene",), (), None, ())


def run(args) -> int:
    if args.pd is not None and not 0.0 < args.pd < 1.0:
        raise UserError(f"--pd: must be in (0, 1), got {args.pd}")
    if args.newton_steps is not None and args.newton_steps < 1:
        raise UserError(f"--newton-steps: must be >= 1, got {args.newton_steps}")
    setup_jax()

    scene = scene_with_atmosphere(args)
    print(range_report(scene, args.pd, newton_steps=args.newton_steps))
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("range", help="R_max, regime, closed forms and R at P_d for a scene")
    p.add_argument("scene")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--extinction-per-km", type=positive("--extinction-per-km"))
    g.add_argument("--visibility-km", type=positive("--visibility-km"))
    p.add_argument("--pd", type=float, default=None, help="also R where P_d = p")
    p.add_argument("--newton-steps", type=int, help="R_max solver steps (default: the solver's, 6)")
    p.set_defaults(func=run)
