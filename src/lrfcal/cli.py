"""The ``lrfcal`` command line. A user's mistake gives one line naming the file, field or
row, and exit status 2; no traceback."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from lrfcal._io import bundled_file

EXIT_USER = 2


class UserError(Exception):
    pass


def _setup_jax(devices: int = 1) -> None:
    # Before the JAX backend starts: host devices for parallel chains, and float64.
    if devices > 1:
        import numpyro

        numpyro.set_host_device_count(devices)
    import jax

    jax.config.update("jax_enable_x64", True)


_repo_file = bundled_file


def _positive(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (v >= 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text}")
        return v

    return conv


def _scene_with_atmosphere(args):
    import lrfcal

    scene = lrfcal.load_scene(args.scene)
    if getattr(args, "extinction_per_km", None) is not None:
        scene = lrfcal.with_params(scene, alpha_per_km=args.extinction_per_km)
    if getattr(args, "visibility_km", None) is not None:
        if args.visibility_km <= 0:
            raise UserError(f"--visibility-km: must be positive, got {args.visibility_km}")
        scene = lrfcal.with_params(scene, visibility_km=args.visibility_km)
    return scene


# ------------------------------------------------------------------------------ range
def cmd_range(args) -> int:
    if args.pd is not None and not 0.0 < args.pd < 1.0:
        raise UserError(f"--pd: must be in (0, 1), got {args.pd}")
    _setup_jax()

    scene = _scene_with_atmosphere(args)
    print(range_report(scene, args.pd))
    return 0


def range_report(scene, pd: float | None = None) -> str:
    import numpy as np

    import lrfcal
    from lrfcal.rmax import Status

    r = lrfcal.max_range(scene)
    rm, st = float(r.range_m), int(r.status)
    rx = float(lrfcal.crossover_range(scene))
    lines = [f"scene {scene.name}: effects {', '.join(scene.effects)}"]
    lines.append(f"  R_max            {rm:10.1f} m   ({Status(st).message})")
    if np.isfinite(rx):
        where = (
            "overfilled (beam larger than target)"
            if rm > rx
            else "underfilled (target larger than beam)"
        )
        lines.append(
            f"  regime           {where}; crossover √B = {rx:.1f} m, "
            f"V(7) R_OF = {float(lrfcal.overfill_range(scene)):.1f} m"
        )
    else:
        lines.append("  regime           extended target: always underfilled")
    for regime in ("underfilled", "overfilled"):
        if regime == "overfilled" and not np.isfinite(rx):
            continue
        cf = lrfcal.max_range_closed_form(scene, regime)
        ok = "valid" if bool(cf.valid) else "NOT valid here"
        ex = " (exact for this scene)" if cf.exact and bool(cf.valid) else ""
        lines.append(f"  closed form {regime[:5]}. {float(cf.range_m):10.1f} m   {ok}{ex}")
    if pd is not None:
        if "threshold_factor" not in scene.params:
            lines.append("  R at P_d         (needs receiver.threshold_factor)")
        else:
            rp = lrfcal.range_at_probability(scene, pd)
            lines.append(
                f"  R at P_d = {pd:<5g} {float(rp.range_m):10.1f} m   "
                f"({Status(int(rp.status)).message})"
            )
    return "\n".join(lines)


# ------------------------------------------------------------------------------ calibrate
def scene_priors(scene):
    """The [priors] table of a scene file, parsed, or None."""
    import tomllib

    from lrfcal.inference.priors import parse_priors

    doc = tomllib.loads(scene.source) if scene.source else {}
    if "priors" not in doc:
        return None
    return parse_priors(doc["priors"], scene.config.source_path)


def cmd_calibrate(args) -> int:
    if args.chains < 1 or args.draws < 1 or args.warmup < 0:
        raise UserError("--chains and --draws must be >= 1, --warmup >= 0")
    _setup_jax(devices=max(args.chains, 1) if args.sampler == "nuts" else 1)
    import lrfcal
    from lrfcal.data import load_observations
    from lrfcal.inference.calibrate import calibrate, write_posterior
    from lrfcal.inference.diagnostics import format_report
    from lrfcal.inference.priors import load_priors

    scene = lrfcal.load_scene(args.scene)
    obs = load_observations(args.data)
    priors = load_priors(args.priors) if args.priors else scene_priors(scene)
    print(
        f"calibrating {scene.name} on {obs.path}: {obs.counts()}; sampler {args.sampler}, "
        f"likelihood {args.likelihood}",
        file=sys.stderr,
    )
    kw = {}
    if args.sampler == "nuts":
        kw["chains"] = args.chains
    dt = calibrate(
        scene,
        obs,
        priors,
        sampler=args.sampler,
        likelihood=args.likelihood,
        robust=args.robust,
        draws=args.draws,
        warmup=args.warmup,
        seed=args.seed,
        progress=not args.no_progress,
        **kw,
    )
    write_posterior(dt, args.out)
    print(format_report(dt))
    print(f"\nwrote {args.out}")
    import json

    if args.strict and not json.loads(dt.attrs["gate"])["passed"]:
        print("error: diagnostics gate failed (--strict)", file=sys.stderr)
        return 1
    return 0


# ------------------------------------------------------------------------------ simulate
def cmd_simulate(args) -> int:
    _setup_jax()
    import lrfcal
    from lrfcal.simulate import parse_conditions, simulate, write_csv_atomic, write_truth

    if args.n < 0 or (args.n == 0 and not (args.trials or args.censored)):
        raise UserError(f"--n: must be >= 1 (or 0 with --trials/--censored), got {args.n}")
    scene = lrfcal.load_scene(args.scene)
    truth = {}
    for item in args.set or []:
        if "=" not in item:
            raise UserError(f"--set: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            truth[k.strip()] = float(v)
        except ValueError:
            raise UserError(f"--set {k}: not a number: {v!r}") from None
    try:
        conds = parse_conditions(args.conditions) if args.conditions else None
    except ValueError as e:
        raise UserError(str(e)) from None
    trials = _float_list("--trials", args.trials.split(","), positive=True) if args.trials else None
    rows, tr = simulate(
        scene,
        args.n,
        seed=args.seed,
        sigma_obs=args.sigma_obs,
        conditions=conds,
        censored=args.censored,
        trials=trials,
        shots=args.shots,
        truth=truth,
    )
    out = Path(args.out)
    write_csv_atomic(
        rows,
        out,
        f"Simulated by lrfcal simulate {args.scene} --n {args.n} "
        f"--seed {args.seed}; truth in {out.name}.truth.json",
    )
    write_truth(tr, out.with_name(out.name + ".truth.json"))
    print(f"wrote {len(rows)} rows to {out} and the truth to {out.name}.truth.json")
    return 0


# ------------------------------------------------------------------------------ demo
def cmd_demo(args) -> int:
    _setup_jax(devices=4)
    import jax.numpy as jnp
    import numpy as np

    import lrfcal

    print("=" * 78)
    print("Kruapech & Widjaja (2010) Table 1, recomputed with K(21)/K(25)")
    print("=" * 78)
    k = lrfcal.load_scene(_repo_file("models/kruapech2010.toml"))
    rng = jnp.array([500.0, 1000.0, 2000.0, 3000.0, 4000.0])
    p_det = np.asarray(lrfcal.received_signal(k, rng))
    c = np.asarray(lrfcal.operational_coefficient(k, rng))
    printed_p = [1.214e-5, 2.745e-6, 4.726e-7, 1.141e-7, 3.469e-8]
    printed_c = [0.0025, 0.01, 0.06, 0.26, 0.87]
    print(f"{'R (km)':>8} {'P_det (W)':>12} {'K printed':>11} {'C':>9} {'K printed':>10}")
    for i in range(5):
        print(
            f"{rng[i] / 1e3:8.1f} {p_det[i]:12.4e} {printed_p[i]:11.3e} {c[i]:9.4f} "
            f"{printed_c[i]:10.4g}"
        )
    print("(K prints C = 0.87 at 4 km; 30 nW / 3.469e-8 W = 0.865: a rounding erratum.)\n")

    for path in sorted(_repo_file("models").glob("*.toml")):
        if path.name.endswith("_priors.toml"):
            continue
        s = lrfcal.load_scene(path)
        unit = "J" if s.config.signal == "energy" else "W"
        print("-" * 78)
        print(range_report(s, 0.9 if "threshold_factor" in s.params else None))
        ranges = jnp.array([250.0, 500.0, 1000.0, 2000.0, 3000.0, 5000.0, 8000.0, 12000.0])
        sig = np.asarray(lrfcal.received_signal(s, ranges))
        th = float(lrfcal.threshold(s))
        print(f"  received signal vs range (threshold {th:.3e} {unit}):")
        for r, v in zip(np.asarray(ranges), sig, strict=True):
            mark = "detected" if v >= th else "below threshold"
            print(f"    {r / 1e3:6.2f} km  {v:11.4e} {unit}  {mark}")
    print("=" * 78)
    print("Calibration of reference problem (a): data/ref_a_kruapech_visibility.csv")
    print("=" * 78)
    from lrfcal.data import load_observations
    from lrfcal.inference.calibrate import calibrate, write_posterior
    from lrfcal.inference.diagnostics import format_report
    from lrfcal.inference.priors import load_priors

    obs = load_observations(_repo_file("data/ref_a_kruapech_visibility.csv"))
    pri = load_priors(_repo_file("models/kruapech2010_priors.toml"))
    dt = calibrate(
        k, obs, pri, chains=4, draws=1000, warmup=500, seed=0, progress=not args.no_progress
    )
    out = Path(args.out)
    write_posterior(dt, out / "ref_a_posterior.nc")
    print(format_report(dt))
    print(f"\nposterior written to {out / 'ref_a_posterior.nc'}")
    from lrfcal.forecast import demo_forecast

    demo_forecast(dt, k, out)
    return 0


# ------------------------------------------------------------------------------ report
def cmd_report(args) -> int:
    from lrfcal.report import ReportError, render_report

    post = Path(args.posterior)
    if not post.exists():
        raise UserError(f"{post}: no such posterior file")
    for flag, val in (("--scene", args.scene), ("--data", args.data), ("--priors", args.priors)):
        if val and not Path(val).exists():
            raise UserError(f"{flag}: {val}: no such file")
    if not str(args.out).endswith((".html", ".htm")):
        raise UserError(f"--out: {args.out}: expected an .html file")
    print(f"running the calibration-report notebook on {post} ...", file=sys.stderr)
    try:
        render_report(
            post.resolve(),
            args.out,
            scene_path=args.scene,
            data_path=args.data,
            priors_path=args.priors,
            timeout=args.timeout,
        )
    except ReportError as e:
        print(f"error: report notebook: {e}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}")
    return 0


# ------------------------------------------------------------------------------ sbc
def cmd_sbc(args) -> int:
    if args.n_sims < 1:
        raise UserError(f"--n-sims: must be >= 1, got {args.n_sims}")
    _setup_jax()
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


# ------------------------------------------------------------------------------ bench
def cmd_bench(args) -> int:
    _setup_jax(devices=4)
    from lrfcal.bench import run_bench

    run_bench(quick=args.quick, out=Path(args.out))
    return 0


# ------------------------------------------------------------------------------ forecast
def _float_list(flag: str, values, positive: bool = False) -> list[float]:
    out = []
    for text in values:
        try:
            v = float(text)
        except ValueError:
            raise UserError(f"{flag}: not a number: {text!r}") from None
        if not math.isfinite(v):
            raise UserError(f"{flag}: must be finite, got {text}")
        if positive and not v > 0:
            raise UserError(f"{flag}: must be positive, got {text}")
        if not v >= 0:
            raise UserError(f"{flag}: must be >= 0, got {text}")
        if v in out:
            raise UserError(f"{flag}: value {text} given twice")
        out.append(v)
    return out


def _ranges_km(text: str):
    import numpy as np

    parts = text.split(":")
    if len(parts) != 3:
        raise UserError(f"--ranges-km: expected A:B:STEP in km, got {text!r}")
    try:
        a, b, step = (float(x) for x in parts)
    except ValueError:
        raise UserError(f"--ranges-km: not a number in {text!r} (want A:B:STEP in km)") from None
    if not all(math.isfinite(x) for x in (a, b, step)):
        raise UserError(f"--ranges-km: must be finite, got {text!r}")
    if not a > 0:
        raise UserError(f"--ranges-km: start must be positive, got {parts[0]}")
    if not a < b:
        raise UserError(f"--ranges-km: start {parts[0]} must be below end {parts[1]}")
    if not step > 0:
        raise UserError(f"--ranges-km: step must be positive, got {parts[2]}")
    n = int(math.floor((b - a) / step + 1e-9)) + 1
    if n > 10000:
        raise UserError(f"--ranges-km: {n} ranges is too many (at most 10000); use a larger step")
    return (a + step * np.arange(n)) * 1e3


def cmd_forecast(args) -> int:
    _setup_jax()
    import lrfcal
    from lrfcal.forecast import (
        ForecastError,
        check_group,
        format_forecast,
        suggest_ranges,
        write_forecast,
    )
    from lrfcal.forecast import forecast as run_forecast

    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in (".csv", ".nc"):
        raise UserError(f"--out: unknown suffix {out.suffix or '(none)'!r} (use .csv or .nc)")
    if args.plot:
        from matplotlib.figure import Figure

        kinds = Figure().canvas.get_supported_filetypes()
        suffix = Path(args.plot).suffix.lower().lstrip(".")
        if suffix not in kinds:
            raise UserError(
                f"--plot: unknown suffix {Path(args.plot).suffix or '(none)'!r} "
                f"(use one of {', '.join('.' + k for k in sorted(kinds))})"
            )
    if not 0.0 < args.pd < 1.0:
        raise UserError(f"--pd: must be in (0, 1), got {args.pd:g}")
    if not 0.0 < args.credibility < 1.0:
        raise UserError(f"--credibility: must be in (0, 1), got {args.credibility:g}")
    req = args.required_km
    if req is not None and not (req > 0 and math.isfinite(req)):
        raise UserError(f"--required-km: must be positive, got {args.required_km:g}")
    overrides = {}
    if args.extinction_per_km is not None:
        v = _float_list("--extinction-per-km", args.extinction_per_km)
        overrides["extinction_per_km"] = v[0] if len(v) == 1 else v
    if args.visibility_km is not None:
        v = _float_list("--visibility-km", args.visibility_km, positive=True)
        overrides["visibility_km"] = v[0] if len(v) == 1 else v
    group = {}
    for item in args.group or []:
        col, sep, lab = item.partition("=")
        if not sep or not col.strip() or not lab.strip():
            raise UserError(f"--group: expected COL=LABEL, got {item!r}")
        group[col.strip()] = lab.strip()
    ranges = _ranges_km(args.ranges_km) if args.ranges_km is not None else None
    try:
        posterior = lrfcal.read_posterior(args.posterior)
    except ValueError as e:  # not a posterior file (FileNotFoundError passes through)
        raise UserError(str(e)) from None
    try:
        check_group(posterior, group, where="--group")
    except ForecastError as e:
        raise UserError(str(e)) from None
    scene = lrfcal.load_scene(args.scene) if args.scene else None
    if ranges is None:
        ranges = suggest_ranges(posterior, scene, group, **overrides)
    ds = run_forecast(
        posterior,
        scene,
        ranges,
        p=args.pd,
        credibility=args.credibility,
        required_range_m=None if args.required_km is None else args.required_km * 1e3,
        group=group,
        **overrides,
    )
    print(format_forecast(ds))
    if out is not None:
        write_forecast(ds, out)
        print(f"\nwrote {out}")
    if args.plot:
        from lrfcal.plots import plot_forecast_summary, save_figure

        save_figure(plot_forecast_summary(ds), args.plot)
        print(f"wrote {args.plot}")
    return 0


# ------------------------------------------------------------------------------ main
class _Parser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one line on stderr (exit 2), like every other
    user error; ``lrfcal CMD -h`` still shows the full usage."""

    def error(self, message):
        self.exit(EXIT_USER, f"error: {self.prog}: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="lrfcal", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("range", help="R_max, regime, closed forms and R at P_d for a scene")
    p.add_argument("scene")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--extinction-per-km", type=_positive("--extinction-per-km"))
    g.add_argument("--visibility-km", type=_positive("--visibility-km"))
    p.add_argument("--pd", type=float, default=None, help="also R where P_d = p")
    p.set_defaults(func=cmd_range)

    p = sub.add_parser("calibrate", help="posterior over C, rho, alpha, cos phi from data")
    p.add_argument("scene")
    p.add_argument("data")
    p.add_argument("--priors")
    p.add_argument("--sampler", choices=("nuts", "emcee", "map"), default="nuts")
    p.add_argument("--likelihood", choices=("range", "signal"), default="range")
    p.add_argument("--robust", action="store_true", help="Student-t point likelihood")
    p.add_argument("--chains", type=int, default=4)
    p.add_argument("--draws", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--strict", action="store_true", help="non-zero exit if the gate fails")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("simulate", help="synthetic observations from known parameters")
    p.add_argument("scene")
    p.add_argument("--n", type=int, required=True, help="point rows per condition")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conditions", help="name:extinction_per_km,... (one group each)")
    p.add_argument("--censored", type=int, default=0, help="censored rows per condition")
    p.add_argument("--trials", help="comma-separated ranges [m] for detection trials")
    p.add_argument("--shots", type=int, default=50)
    p.add_argument("--sigma-obs", type=float, default=0.05)
    p.add_argument("--set", action="append", help="true value, e.g. C=0.3 (repeatable)")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("demo", help="the main job on bundled data")
    p.add_argument("--out", default="out")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("bench", help="accuracy-vs-time tables")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="bench-results")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("report", help="calibration report (HTML) from a posterior")
    p.add_argument("posterior")
    p.add_argument("--out", required=True, help="REPORT.html (written atomically)")
    p.add_argument("--scene", help="scene file (default: the text stored in the posterior)")
    p.add_argument("--data", help="data file (default: the path stored in the posterior)")
    p.add_argument("--priors", help="priors file, for the reproducibility hashes")
    p.add_argument("--timeout", type=int, default=900, help="per-cell time limit [s]")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("sbc", help="simulation-based calibration of the sampler")
    p.add_argument("scene")
    p.add_argument("--n-sims", type=int, required=True)
    p.add_argument("--priors")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--draws", type=int, default=100)
    p.add_argument("--out", default="sbc-results")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_sbc)

    p = sub.add_parser("forecast", help="R_max and P_d forecasts from a posterior")
    p.add_argument("posterior", help="posterior .nc from lrfcal calibrate")
    p.add_argument("--scene", help="forecast this scene (default: the calibrated one)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--extinction-per-km", nargs="+", metavar="X", help="one or a sweep")
    g.add_argument("--visibility-km", nargs="+", metavar="V", help="one or a sweep")
    p.add_argument("--ranges-km", metavar="A:B:STEP", help="ranges for P_d (km)")
    p.add_argument("--pd", type=float, default=0.9, help="R where P_d = p (default 0.9)")
    p.add_argument("--credibility", type=float, default=0.95)
    p.add_argument("--required-km", type=float, help="also P(R_max > R)")
    p.add_argument("--group", nargs="+", metavar="COL=LABEL", help="label or new per column")
    p.add_argument("--out", help="F.csv (tidy table) or F.nc (the whole Dataset)")
    p.add_argument("--plot", help="summary figure, e.g. F.png")
    p.set_defaults(func=cmd_forecast)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    from lrfcal.data import ObservationError
    from lrfcal.forecast import ForecastError
    from lrfcal.inference.model import CalibrationError
    from lrfcal.inference.priors import PriorError
    from lrfcal.scene import SceneError

    try:
        return args.func(args)
    except (
        UserError,
        SceneError,
        ObservationError,
        PriorError,
        CalibrationError,
        ForecastError,
        FileNotFoundError,
    ) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER


if __name__ == "__main__":
    sys.exit(main())
