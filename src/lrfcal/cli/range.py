"""``lrfcal range``: R_max, regime, closed forms and R at P_d for one scene (``--json``:
the same numbers as one JSON object, :func:`lrfcal.report.range.range_data`)."""

from __future__ import annotations

from lrfcal.cli.common import positive, scene_with_atmosphere, setup_jax
from lrfcal.counts import DEFAULT_NEWTON_STEPS
from lrfcal.errors import UserError

__all__ = ["PATHS", "add_parser", "run"]

PATHS = (("scene",), (), None, ())


def run(args) -> int:
    if args.pd is not None and not 0.0 < args.pd < 1.0:
        raise UserError(f"--pd: must be in (0, 1), got {args.pd}")
    if args.newton_steps is not None:
        from lrfcal.physics.rmax import check_newton_steps

        try:
            check_newton_steps(args.newton_steps)
        except ValueError as e:
            raise UserError(f"--{e}".replace("newton_steps", "newton-steps", 1)) from None
    setup_jax()

    from lrfcal.report.range import atmosphere_set, format_range, range_data

    scene = scene_with_atmosphere(args)
    data = range_data(scene, args.pd, newton_steps=args.newton_steps)
    for flag in ("extinction_per_km", "visibility_km"):
        if getattr(args, flag) is not None:
            data = atmosphere_set(data, scene, flag, getattr(args, flag))
    if args.json:
        import json

        print(json.dumps(data, indent=2, allow_nan=False))
    else:
        print(format_range(data))
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("range", help="R_max, regime, closed forms and R at P_d for a scene")
    p.add_argument("scene", help="scene .toml file")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--extinction-per-km",
        type=positive("--extinction-per-km"),
        help="set the scene's atmospheric extinction [1/km] (the scene needs [atmosphere])",
    )
    g.add_argument(
        "--visibility-km",
        type=positive("--visibility-km"),
        help="set the scene's extinction from this visibility [km] (its visibility "
        "model, else Kim's; the scene needs [atmosphere])",
    )
    p.add_argument("--pd", type=float, default=None, help="also R where P_d = p")
    p.add_argument(
        "--json",
        action="store_true",
        help="one JSON object on stdout (ranges in m; a range that is not finite is null)",
    )
    p.add_argument(
        "--newton-steps",
        type=int,
        help=f"R_max solver steps (default: the solver's, {DEFAULT_NEWTON_STEPS})",
    )
    p.set_defaults(func=run)
