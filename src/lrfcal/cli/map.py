"""``lrfcal map``: availability at many sites (lrfcal.decisions.sitemap), in this process
or on ``dask.distributed`` workers (``--scheduler`` / ``--workers``, the
``lrfcal[distributed]`` extra), written chunk by chunk to a Zarr store that ``--resume``
continues after an interruption."""

from __future__ import annotations

import sys
from pathlib import Path

from lrfcal.cli.common import (
    NO_PROGRESS,
    add_cluster_options,
    check_gate,
    forecast_provenance,
    load_posterior_and_scene,
    progress_on,
    ranges_km,
    setup_jax,
)
from lrfcal.cli.paths import FIGURE
from lrfcal.errors import UserError

__all__ = ["PATHS", "add_parser", "run"]

#: --out is a folder (a Zarr store) or a file (.nc): its rules are checked in run()
PATHS = (("posterior", "scene", "sites"), (("plot", FIGURE),), None, ())

DEFAULT_AVAILABILITY = (0.9,)


def _check_out(args) -> Path:
    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".zarr", ".nc"):
        raise UserError(f"--out: {out}: expected a .zarr store or a .nc file")
    if args.resume and suffix != ".zarr":
        raise UserError("--resume: needs --out MAP.zarr (a .nc file is written whole at the end)")
    parent = out.absolute().parent
    if not parent.is_dir():
        raise UserError(f"--out: {out}: the folder {parent} does not exist (create it first)")
    if suffix == ".nc" and out.is_dir():
        raise UserError(f"--out: {out}: is a folder; give a file name")
    if suffix == ".zarr" and out.exists() and not out.is_dir():
        raise UserError(f"--out: {out}: is a file, not a Zarr store")
    for name in ("posterior", "sites"):
        if out.absolute() == Path(getattr(args, name)).absolute():
            raise UserError(f"--out: {out} is the input {name} file; refusing to overwrite it")
    return out


def run(args) -> int:
    import numpy as np

    from lrfcal.scene.fields import RANGE_UNITS

    if args.chunk < 1:
        raise UserError(f"--chunk: must be >= 1, got {args.chunk}")
    levels = args.availability or list(DEFAULT_AVAILABILITY)
    for a in levels:
        if not 0.0 < a < 1.0:
            raise UserError(f"--availability: must be in (0, 1), got {a:g}")
    out = _check_out(args)
    setup_jax()
    from lrfcal.decisions.sitemap import availability_map, require_extras

    require_extras(out, args.scheduler is not None or args.workers is not None)  # before reading

    ranges = ranges_km(args.ranges_km) if args.ranges_km is not None else None
    posterior, scene = load_posterior_and_scene(args)
    attrs = {**forecast_provenance(posterior, scene, args.posterior)}
    attrs.update(check_gate(posterior, args.posterior, strict=args.strict))
    ds = availability_map(
        args.posterior,
        args.sites,
        scene,
        ranges,
        levels=levels,
        p=args.pd,
        credibility=args.credibility,
        max_draws=args.max_draws,
        seed=args.seed,
        chunk=args.chunk,
        client=args.scheduler,
        workers=args.workers,
        out=out,
        resume=args.resume,
        progress=progress_on(args),
        attrs=attrs,
    )
    km = RANGE_UNITS["km"]
    q = ds["range_at_availability_quantiles"].sel(quantile=0.5, method="nearest")
    for lev in ds.level.values:
        r = q.sel(level=lev).values / km
        print(
            f"range reached {lev:.0%} of the time (posterior median), over "
            f"{ds.sizes['site']} sites: min {r.min():.2f} km, median {float(np.median(r)):.2f} km, "
            f"max {r.max():.2f} km"
        )
    print(f"wrote {out}", file=sys.stdout)
    if args.plot:
        from lrfcal.report.figures import plot_site_map, save_figure

        save_figure(plot_site_map(ds), args.plot)
        print(f"wrote {args.plot}", file=sys.stdout)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("map", help="availability at many sites (a site map)")
    p.add_argument("posterior", help="posterior .nc from lrfcal calibrate")
    p.add_argument(
        "--plot",
        help="site-map figure, e.g. M.png: the range at the first --availability per site",
    )
    p.add_argument(
        "--sites",
        required=True,
        help="site set .nc: dims site and time, a climatology field per (site, time) "
        "(visibility_km, extinction_per_km, ...), optional weight; NaN = missing reading",
    )
    p.add_argument(
        "--out",
        required=True,
        help="MAP.zarr (written chunk by chunk; --resume continues it) or MAP.nc (at the end)",
    )
    p.add_argument("--scene", help="forecast this scene (default: the calibrated one)")
    p.add_argument(
        "--availability",
        type=float,
        nargs="+",
        metavar="A",
        help="the range reached with availability A "
        f"(default {', '.join(f'{a:g}' for a in DEFAULT_AVAILABILITY)})",
    )
    p.add_argument("--pd", type=float, help="availability of R_p (P_d = p; default: of R_max)")
    p.add_argument("--credibility", type=float, default=0.95, help="mass of the credible band")
    p.add_argument(
        "--ranges-km", metavar="A:B:STEP", help="ranges of A(R) in km (default: 200 log-spaced)"
    )
    p.add_argument("--max-draws", type=int, default=4000, help="posterior draws used")
    p.add_argument("--seed", type=int, default=0, help="which draws (the same for every site)")
    p.add_argument("--chunk", type=int, default=64, help="sites per chunk (task, store region)")
    add_cluster_options(p, "compute the chunks")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the MAP.zarr.partial store of an interrupted run (same inputs)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="a --scene that is not the calibrated scene, or a posterior that failed its "
        "diagnostics gate, is an error, not a warning",
    )
    p.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    p.set_defaults(func=run)
