"""``lrfcal forecast``: R_max and P_d(R) forecasts from a posterior."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from lrfcal.cli.common import (
    NO_PROGRESS,
    STDOUT,
    Activity,
    flag,
    float_list,
    load_posterior_and_scene,
    parse_groups,
    progress_on,
    ranges_km,
    setup_jax,
    stamp_provenance,
    summary_stream,
    write_outputs,
)
from lrfcal.cli.paths import FIGURE
from lrfcal.errors import UserError

#: R_p's detection probability when --pd is not given (without --climatology)
DEFAULT_PD = 0.9
#: --availability when not given (with --climatology)
DEFAULT_AVAILABILITY = (0.9,)

PATHS = (
    ("posterior", "scene", "climatology"),
    (("out", (".csv", ".nc")), ("plot", FIGURE)),
    None,
    (),
)


def _forecast_knobs(args, posterior, scene) -> dict:
    """The cost knobs of ``lrfcal forecast``, checked against the scene before any work
    (a knob for an effect the scene lacks is one line naming the flag)."""
    from lrfcal.errors import ForecastError
    from lrfcal.forecasting.request import forecast_knobs, scene_from_posterior

    knobs = {
        "newton_steps": args.newton_steps,
        "dtype": args.dtype,
        "ellipse_nodes": args.ellipse_nodes,
        "fading_nodes": args.fading_nodes,
    }
    if args.max_draws is not None and args.max_draws < 1:
        raise UserError(f"--max-draws: must be >= 1, got {args.max_draws}")
    try:
        forecast_knobs(scene or scene_from_posterior(posterior), posterior, **knobs)
    except ForecastError as e:
        name, _, rest = str(e).partition(": ")
        raise UserError(f"{flag(name)}: {rest}" if name in knobs else str(e)) from None
    return knobs


def _check_options(args):
    """Check the output paths and the numeric options; the ``--out`` path or None."""
    if args.out == STDOUT:
        return STDOUT
    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in (".csv", ".nc"):
        raise UserError(f"--out: unknown suffix {out.suffix or '(none)'!r} (use .csv or .nc)")
    if not args.climatology and (args.availability or args.climatology_nodes is not None):
        raise UserError("--availability and --climatology-nodes need --climatology")
    if args.pd is not None and not 0.0 < args.pd < 1.0:
        raise UserError(f"--pd: must be in (0, 1), got {args.pd:g}")
    if not 0.0 < args.credibility < 1.0:
        raise UserError(f"--credibility: must be in (0, 1), got {args.credibility:g}")
    req = args.required_km
    if req is not None and not (req > 0 and math.isfinite(req)):
        raise UserError(f"--required-km: must be positive, got {args.required_km:g}")
    return out


def _overrides(args) -> dict:
    """Scene overrides from ``--extinction-per-km`` / ``--visibility-km`` (one or a sweep)."""
    overrides = {}
    if args.extinction_per_km is not None:
        v = float_list("--extinction-per-km", args.extinction_per_km)
        overrides["extinction_per_km"] = v[0] if len(v) == 1 else v
    if args.visibility_km is not None:
        v = float_list("--visibility-km", args.visibility_km, positive=True)
        overrides["visibility_km"] = v[0] if len(v) == 1 else v
    return overrides


def run(args) -> int:
    setup_jax()
    from lrfcal.forecasting.core import forecast as run_forecast
    from lrfcal.forecasting.core import suggest_ranges
    from lrfcal.forecasting.output import format_forecast, write_forecast
    from lrfcal.scene.fields import RANGE_UNITS

    out = _check_options(args)
    overrides = _overrides(args)
    group = parse_groups(args.group)
    ranges = ranges_km(args.ranges_km) if args.ranges_km is not None else None
    posterior, scene = load_posterior_and_scene(args, group)
    knobs = _forecast_knobs(args, posterior, scene)
    if args.climatology:
        return _run_availability(args, posterior, scene, ranges, group, knobs, overrides)
    if ranges is None:
        ranges = suggest_ranges(posterior, scene, group, **overrides)
    with Activity(progress_on(args), "lrfcal forecast: forecasting over the posterior draws"):
        ds = run_forecast(
            posterior,
            scene,
            ranges,
            p=DEFAULT_PD if args.pd is None else args.pd,
            credibility=args.credibility,
            required_range_m=(
                None if args.required_km is None else args.required_km * RANGE_UNITS["km"]
            ),
            group=group,
            max_draws=args.max_draws,
            **knobs,
            **overrides,
        )
    stamp_provenance(ds, posterior, scene, args)
    print(format_forecast(ds), file=summary_stream(args.out))
    from lrfcal.report.figures import plot_forecast_summary

    write_outputs(
        out, lambda o: write_forecast(ds, o), args.plot, lambda: plot_forecast_summary(ds)
    )
    return 0


def _run_availability(args, posterior, scene, ranges, group, knobs, overrides) -> int:
    """``--climatology``: availability over the climatology's conditions."""
    from lrfcal.decisions.availability import (
        availability,
        format_availability,
        plot_availability,
        write_availability,
    )

    levels = args.availability or list(DEFAULT_AVAILABILITY)
    for a in levels:
        if not 0.0 < a < 1.0:
            raise UserError(f"--availability: must be in (0, 1), got {a:g}")
    ds = availability(
        posterior,
        args.climatology,
        scene,
        ranges,
        levels=levels,
        p=args.pd,
        credibility=args.credibility,
        group=group,
        max_draws=args.max_draws,
        nodes=args.climatology_nodes,
        progress=progress_on(args),
        **knobs,
        **overrides,
    )
    stamp_provenance(ds, posterior, scene, args)
    if ds.attrs.get("orientation_caveat"):
        print(f"warning: --climatology: {ds.attrs['orientation_caveat']}", file=sys.stderr)
    print(format_availability(ds), file=summary_stream(args.out))
    write_outputs(
        args.out, lambda o: write_availability(ds, o), args.plot, lambda: plot_availability(ds)
    )
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("forecast", help="R_max and P_d forecasts from a posterior")
    p.add_argument("posterior", help="posterior .nc from lrfcal calibrate")
    p.add_argument("--scene", help="forecast this scene (default: the calibrated one)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--extinction-per-km", nargs="+", metavar="X", help="one or a sweep")
    g.add_argument("--visibility-km", nargs="+", metavar="V", help="one or a sweep")
    p.add_argument("--ranges-km", metavar="A:B:STEP", help="ranges for P_d (km)")
    p.add_argument(
        "--pd",
        type=float,
        help=f"R where P_d = p (default {DEFAULT_PD:g}); with --climatology: the "
        "availability of R_p (default: of R_max)",
    )
    p.add_argument("--credibility", type=float, default=0.95, help="mass of the credible intervals")
    p.add_argument("--required-km", type=float, help="also P(R_max > R)")
    p.add_argument("--group", nargs="+", metavar="COL=LABEL", help="label or new per column")
    p.add_argument(
        "--out", help="F.csv (tidy table) or F.nc (the whole Dataset); - writes the CSV to stdout"
    )
    p.add_argument("--plot", help="summary figure, e.g. F.png")
    p.add_argument("--max-draws", type=int, default=4000, help="posterior draws used")
    p.add_argument(
        "--dtype", choices=("float32", "float64"), help="precision of the kernels (default float64)"
    )
    p.add_argument(
        "--newton-steps", type=int, help="R_max / R_p solver steps (default: the posterior's)"
    )
    p.add_argument("--ellipse-nodes", type=int, help="override [target] ellipse_nodes")
    p.add_argument("--fading-nodes", type=int, help="override [receiver.fading] nodes")
    p.add_argument(
        "--strict",
        action="store_true",
        help="a --scene that is not the calibrated scene, or a posterior that failed its "
        "diagnostics gate, is an error, not a warning",
    )
    p.add_argument(
        "--climatology",
        metavar="FILE|SPEC",
        help="site availability over conditions: a CSV (scene-field columns, optional "
        "weight) or a distribution, e.g. lognormal:visibility_km,median=10,sigma=0.8",
    )
    p.add_argument(
        "--availability",
        type=float,
        nargs="+",
        metavar="A",
        help="with --climatology: the range reached with availability A (default "
        f"{', '.join(f'{a:g}' for a in DEFAULT_AVAILABILITY)})",
    )
    p.add_argument(
        "--climatology-nodes",
        type=int,
        metavar="K",
        help="quantile nodes of a distribution SPEC (default 64; error <= 1/(2K))",
    )
    p.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    p.set_defaults(func=run)
