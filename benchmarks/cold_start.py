"""Cold start: ``lrfcal calibrate`` on reference problem (a) in a fresh process, as a user
runs it (4 chains x 1000 draws + 500 warmup, the CLI defaults), with an empty
persistent compilation cache and with the cache a previous run left.

Time per item = wall seconds of the whole command (Python start, imports, tracing,
compilation, sampling, the DataTree, the netCDF file). No error applies: the two
settings run the same programs and give the same numbers (the test suite checks that
a seed gives the same draws). The tiny size (the tests) runs MAP.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .schema import Row

KNOB = "cold_start"
TITLE = "lrfcal calibrate in a fresh process: empty vs warm persistent compile cache"
ORDER = 70


def _run_cli(ctx, args, cache: Path, out: Path) -> float:
    env = dict(os.environ, LRFCAL_COMPILE_CACHE=str(cache))
    env.pop("XLA_FLAGS", None)  # as a user's shell: the CLI sets its own host devices
    for name in ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"):
        env.pop(name, None)  # a cache JAX was pointed at would win over the one measured
    cmd = [sys.executable, "-m", "lrfcal.cli", "calibrate", *args, "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, capture_output=True, cwd=ctx.file("."))
    return time.perf_counter() - t0


def run(ctx) -> list[Row]:
    chains, draws, warmup = ctx.pick((None, 100, 0), (4, 1000, 500), (4, 1000, 500))
    args = [
        "models/kruapech2010.toml",
        "data/ref_a_kruapech_visibility.csv",
        "--priors",
        "models/kruapech2010_priors.toml",
        "--no-progress",
    ]
    if chains is None:  # tiny (the tests): MAP, to run the code path in seconds
        args += ["--sampler", "map"]
        what = "MAP"
    else:
        args += ["--chains", str(chains), "--draws", str(draws), "--warmup", str(warmup)]
        what = f"NUTS {chains}x{draws}+{warmup}"
    folder = Path(tempfile.mkdtemp(prefix="lrfcal-cold-"))
    cache = folder / "xla"
    runs = [("empty cache", _run_cli(ctx, args, cache, folder / "a.nc"), chains is None)]
    if chains is not None:  # tiny: one process only
        runs.append(("cache kept", _run_cli(ctx, args, cache, folder / "b.nc"), True))
    item = f"lrfcal calibrate, {what}, fresh process"
    rows = []
    for setting, secs, default in runs:
        rows.append(
            Row(
                knob=KNOB,
                setting=setting,
                seconds_per_item=secs,
                items=1,
                error=float("nan"),
                error_metric="none (same programs, same numbers)",
                reference="timing only: the same command, the same draws",
                baseline="",
                baseline_seconds_per_item=float("nan"),
                series="cli",
                default=default,
                item=item,
            )
        )
    ctx.note("cold_start: " + ", ".join(f"{s} {t:.1f} s" for s, t, _ in runs) + f" ({item})")
    return rows
