"""Find the knob modules, run them, print one table per knob, write CSVs and figures.

A knob module is any ``benchmarks/<name>.py`` that defines ``KNOB`` (the CSV name),
``TITLE`` (one line: what is measured against what) and ``run(ctx) -> list[Row]``;
``ORDER`` (an int, default 50) sorts them. Adding a knob means adding one such file.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib
import os
import pkgutil
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .schema import Row, read_rows, write_rows

__all__ = ["Context", "BenchError", "knob_modules", "run", "main", "SIZES"]

REPO = Path(__file__).resolve().parents[1]
SIZES = ("tiny", "quick", "full")  # tiny: for the tests (seconds per knob)


class BenchError(RuntimeError):
    """One or more knobs failed (their tracebacks were printed)."""


@dataclasses.dataclass
class Context:
    """What a knob's ``run`` gets: the size, the repository, a shared posterior."""

    size: str = "quick"
    out: Path = Path("bench-results")
    notes: list[str] = dataclasses.field(default_factory=list)
    cache: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def quick(self) -> bool:
        return self.size != "full"

    def pick(self, tiny, quick, full):
        """The value for this run's size."""
        return {"tiny": tiny, "quick": quick, "full": full}[self.size]

    def file(self, rel: str) -> Path:
        return REPO / rel

    def note(self, text: str) -> None:
        self.notes.append(text)

    def posterior(self):
        """Reference problem (a)'s NUTS posterior (seed 0; full run: 4x1000 draws),
        computed once per run and shared with the sampler knob."""
        from . import _problem

        run = _problem.calibrate(self, "shared posterior", seed=0, **_problem.nuts_size(self))
        return run["dt"]


def knob_modules() -> list:
    """Every module of this folder that defines KNOB, sorted by (ORDER, KNOB)."""
    mods = []
    for info in pkgutil.iter_modules([str(Path(__file__).parent)]):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__package__}.{info.name}")
        if hasattr(mod, "KNOB") and hasattr(mod, "run"):
            mods.append(mod)
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 50), m.KNOB))


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "*" if v else ""
    if isinstance(v, float):
        return "-" if v != v else f"{v:.3g}"
    return str(v)


def print_table(mod, rows: Sequence[Row]) -> None:
    cols = [
        ("series", "series"),
        ("setting", "setting"),
        ("default", "dflt"),
        ("seconds_per_item", "s/item"),
        ("x_baseline", "x baseline"),
        ("error", "error"),
    ]
    cells = []
    for r in rows:
        d = dataclasses.asdict(r)
        b = r.baseline_seconds_per_item
        d["x_baseline"] = b / r.seconds_per_item if r.baseline and r.seconds_per_item else None
        cells.append([_fmt(d[k]) if d[k] is not None else "-" for k, _ in cols])
    widths = [max([len(h)] + [len(c[i]) for c in cells]) for i, (_, h) in enumerate(cols)]
    print(f"\n== [{mod.KNOB}] {mod.TITLE}")
    items = sorted({r.item for r in rows})
    metrics = sorted({r.error_metric for r in rows})
    refs = sorted({r.reference for r in rows})
    bases = sorted({r.baseline for r in rows if r.baseline})
    print(f"   item: {'; '.join(items)}.  error: {'; '.join(metrics)} vs {'; '.join(refs)}")
    if bases:
        print(f"   baseline (x baseline = its s/item over ours): {'; '.join(bases)}")
    print("  ".join(h.rjust(w) for (_, h), w in zip(cols, widths)))
    print("  ".join("-" * w for w in widths))
    for c in cells:
        print("  ".join(x.rjust(w) for x, w in zip(c, widths)))


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown"


def _header(size: str, out: Path) -> None:
    import jax

    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    try:
        load = "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = "load average unknown"
    print("=" * 78)
    print(f"lrfcal bench  size {size}   {now}")
    print(f"CPU: {_cpu_model()}; {os.cpu_count()} cores; {load}")
    print(
        f"jax {jax.__version__}, backend {jax.default_backend()}, "
        f"{jax.device_count()} devices, x64 {jax.config.read('jax_enable_x64')}; output {out}"
    )
    print("=" * 78)


def run(
    size: str = "quick", out: Path | str = "bench-results", knobs: Sequence[str] | None = None
) -> list[Path]:
    """Run the knobs (all, or those named), write ``out/<knob>.csv`` and
    ``out/<knob>_pareto.png``; return the files. Raises BenchError after all ran if any
    failed. Turn on float64 (and host devices) before JAX starts: ``main`` does."""
    import jax
    import matplotlib

    matplotlib.use("Agg")  # files only; before pyplot is imported
    from .pareto import pareto_figure

    if size not in SIZES:
        raise ValueError(f"size must be one of {SIZES}, got {size!r}")
    jax.config.update("jax_enable_x64", True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    mods = knob_modules()
    if knobs:
        unknown = set(knobs) - {m.KNOB for m in mods}
        if unknown:
            raise ValueError(f"unknown knob(s) {sorted(unknown)}; known: {[m.KNOB for m in mods]}")
        mods = [m for m in mods if m.KNOB in knobs]
    ctx = Context(size=size, out=out)
    _header(size, out)
    written: list[Path] = []
    failed = []
    t_all = time.perf_counter()
    for mod in mods:
        t0 = time.perf_counter()
        try:
            rows = mod.run(ctx)
            path = write_rows(out, mod.KNOB, rows)
            written.append(path)
            print_table(mod, rows)
            import matplotlib.pyplot as plt

            fig = pareto_figure(read_rows(path))
            png = out / f"{mod.KNOB}_pareto.png"
            fig.savefig(png, dpi=110)
            plt.close(fig)
            written.append(png)
        except Exception as e:  # noqa: BLE001 - reported, then raised at the end
            print(f"\n== [{mod.KNOB}] FAILED: {type(e).__name__}: {e}")
            traceback.print_exc()
            failed.append(mod.KNOB)
        print(f"({mod.KNOB}: {time.perf_counter() - t0:.1f} s)", flush=True)
    for n in ctx.notes:
        print(f"note: {n}")
    print(f"\nwrote {len(written)} files to {out}; total {time.perf_counter() - t_all:.1f} s")
    if failed:
        raise BenchError(f"benchmark knobs failed: {', '.join(failed)}")
    return written


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes (CI, ~1 min)")
    ap.add_argument("--tiny", action="store_true", help="smallest sizes (the tests)")
    ap.add_argument("--out", default="bench-results")
    ap.add_argument("--knob", action="append", help="run only this knob (repeatable)")
    args = ap.parse_args(argv)
    size = "tiny" if args.tiny else "quick" if args.quick else "full"
    if "jax" not in sys.modules:  # parallel NUTS chains on CPU need host devices
        flags = os.environ.get("XLA_FLAGS", "")
        if "host_platform_device_count" not in flags:
            n = min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 4)
            os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}"
    try:
        run(size, args.out, args.knob)
    except BenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
