"""Fleet calibration: many units (one production line's rangefinders, each with its own
trials) calibrated with the same scene, priors and sampler settings.

:func:`calibrate_many` pads each unit's rows to bucket sizes
(:func:`lrfcal.inference.model.bucket_size`), so units whose row counts share a bucket
share one :class:`~lrfcal.inference.model.Spec` and every compiled program; the units of
one spec are cut into batches of ``batch_size``, and a NUTS batch of more than one
unit runs as one program vmapped over its units
(:func:`lrfcal.inference.samplers.nuts.run_nuts_batch`; on a CPU the default batch is
1, each unit run as :func:`lrfcal.calibrate` runs it: see :func:`default_batch`). With no
``client`` every batch runs in this process; with a dask.distributed ``Client`` (the
``lrfcal[distributed]`` extra) the batches are spread over its workers, and each
worker returns its units' DataTrees. The batches do not depend on the client, so the
same seed gives the same numbers either way.

A unit whose data are bad (an :class:`~lrfcal.errors.LrfcalError` while reading,
building or sampling it) gets that one-line error and leaves the others alone.
:func:`fleet_summary` turns the results into one row per unit (median and 90 %
equal-tailed interval of C, the gate verdict, the error), :func:`write_fleet_summary`
writes them as a CSV.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from lrfcal._io import atomic_text
from lrfcal.cluster import dask_client, distributed_module
from lrfcal.counts import DEFAULT_NEWTON_STEPS
from lrfcal.errors import (
    LrfcalError,
    ObservationError,
    OptionError,
    SamplerError,
)
from lrfcal.inference.calibrate import check_options, run_sampler, warn_if_map_start_failed
from lrfcal.inference.model import build_problem
from lrfcal.inference.observations import Observations, load_observations, split_observations
from lrfcal.inference.posterior import assemble
from lrfcal.inference.priors import as_priors
from lrfcal.inference.samplers.nuts import run_nuts_batch
from lrfcal.scene.scene import Scene

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "calibrate_many",
    "fleet_summary",
    "write_fleet_summary",
    "SUMMARY_COLUMNS",
    "DEFAULT_BATCH",
    "default_batch",
]

#: Units per batch on an accelerator: one vmapped NUTS program runs this many units side
#: by side. A batch holds batch × chains × (warmup + draws) states in memory, and a dask
#: cluster gets at least as many tasks as it has workers once a fleet has
#: ``workers × batch`` units. Not measured on an accelerator (none was at hand).
DEFAULT_BATCH = 8


def default_batch() -> int:
    """The ``batch_size`` that ``None`` means: 1 on a CPU, where a unit runs alone (the
    program a ``calibrate`` call runs, shared by every unit of a row bucket), and
    :data:`DEFAULT_BATCH` on an accelerator. On 2 CPU cores a vmapped batch of 8 ran at
    0.45-0.64× the units per second of one unit at a time (``python -m benchmarks
    --knob fleet``): the batch's units wait for its longest trajectory in lockstep
    (1.34× the leapfrog steps) and a vmapped step costs more than a lone one."""
    import jax

    return 1 if jax.default_backend() == "cpu" else DEFAULT_BATCH


#: What the dask extra is for, in its missing-extra message.
NEEDED_BY = "fleet calibration on a dask cluster"
#: The fleet summary's columns: C's median and 90 % equal-tailed interval (the interval
#: of the calibration report), the gate verdict (``passed`` or ``failed: ...``).
SUMMARY_COLUMNS = ("unit", "n_rows", "C_median", "C_q05", "C_q95", "gate", "error")


def _units(observations_by_unit, by: str) -> dict[str, Observations | LrfcalError]:
    """Unit label -> its observations (or the error that reading them raised)."""
    if not isinstance(observations_by_unit, Mapping):
        return dict(split_observations(observations_by_unit, by))
    out: dict[str, Observations | LrfcalError] = {}
    for unit, source in observations_by_unit.items():
        if isinstance(source, LrfcalError):  # a unit split_observations could not read
            out[str(unit)] = source
            continue
        try:
            obs = source if isinstance(source, Observations) else load_observations(source)
        except LrfcalError as e:
            out[str(unit)] = e
            continue
        # one label per unit: a group that would only make every unit's spec its own
        groups = {c: g for c, g in obs.groups.items() if c != by}
        out[str(unit)] = dataclasses.replace(obs, groups=groups)
    if not out:
        raise ObservationError("calibrate_many: no units")
    return out


def _problem(scene, obs, priors, opts):
    return build_problem(
        scene,
        obs,
        priors,
        likelihood=opts["likelihood"],
        robust=opts["robust"],
        newton_steps=opts["newton_steps"],
        pad_rows=True,
    )


def _fit_batch(scene: Scene, batch: list, width: int, priors, opts: dict) -> list:
    """[(unit, DataTree or LrfcalError)] for one batch of [(unit, Observations)] of one
    spec (runs in this process or on a dask worker). A NUTS batch runs ``width`` units
    (the last unit repeated to fill a short batch, its copies' draws dropped), so every
    batch of a spec is the same compiled program."""
    import jax

    jax.config.update("jax_enable_x64", True)  # as every lrfcal command (a no-op if set)
    problems = [(unit, _problem(scene, obs, priors, opts)) for unit, obs in batch]
    results: list = []
    if opts["sampler"] == "nuts" and width > 1:  # a batch of 1 runs as calibrate does
        filled = [p for _, p in problems] + [problems[-1][1]] * (width - len(problems))
        try:
            results = run_nuts_batch(
                filled,
                chains=4 if opts["chains"] is None else opts["chains"],
                warmup=opts["warmup"],
                draws=opts["draws"],
                seed=opts["seed"],
                **opts["sampler_kw"],
            )
        except SamplerError as e:
            raise OptionError(str(e)) from None
    out = []
    for i, (unit, problem) in enumerate(problems):
        try:
            res = (
                results[i]
                if results
                else run_sampler(
                    problem,
                    opts["sampler"],
                    opts["chains"],
                    opts["draws"],
                    opts["warmup"],
                    opts["seed"],
                    False,
                    opts["laplace_draws"],
                    opts["sampler_kw"],
                )
            )
            warn_if_map_start_failed(res)
            dt = assemble(
                problem,
                res,
                seed=opts["seed"],
                prior_draws=opts["prior_draws"],
                pointwise_draws=opts["pointwise_draws"],
            )
            out.append((unit, dt))
        except OptionError:
            raise
        except LrfcalError as e:
            out.append((unit, e))
    return out


def calibrate_many(
    scene: Scene,
    observations_by_unit: Mapping[str, Any] | str | Path | pd.DataFrame | xr.Dataset,
    priors=None,
    *,
    client=None,
    workers: int | None = None,
    by: str = "unit",
    batch_size: int | None = None,
    progress: bool = True,
    sampler: str = "nuts",
    likelihood: str = "range",
    robust: bool = False,
    chains: int | None = None,
    draws: int = 1000,
    warmup: int = 500,
    seed: int = 0,
    prior_draws: int = 1000,
    laplace_draws: int = 1000,
    newton_steps: int = DEFAULT_NEWTON_STEPS,
    pointwise_draws: int | None = None,
    **sampler_kw,
) -> dict[str, xr.DataTree | LrfcalError]:
    """Calibrate every unit of a fleet (see the module docstring).

    Args:
        scene: the system, shared by every unit.
        observations_by_unit: unit label -> observations (an
            :class:`~lrfcal.inference.observations.Observations`, or what
            :func:`~lrfcal.inference.observations.load_observations` reads, or the
            error that reading them gave, as ``split_observations`` returns it), or one
            table of every unit's rows, split by its column ``by``
            (:func:`~lrfcal.inference.observations.split_observations`). Either way a
            unit's own ``by`` column is no group of its fit (one label per unit).
        priors: as :func:`lrfcal.calibrate` takes them, shared by every unit.
        client: a dask.distributed ``Client`` or a scheduler address
            (``"tcp://host:8786"``): the batches run on its workers. None (default) and
            no ``workers``: everything runs in this process.
        workers: instead of ``client``, start a local cluster of that many worker
            processes for this call (:func:`lrfcal.cluster.dask_client`).
        by: the group column that names the unit, when one table is given.
        batch_size: units per batch; None (default): :func:`default_batch` (1 on a CPU,
            :data:`DEFAULT_BATCH` on an accelerator). A batch of 1 runs each unit
            as :func:`lrfcal.calibrate` does.
        progress: a bar over the units on a terminal.
        sampler, likelihood, ... sampler_kw: as :func:`lrfcal.calibrate`, the same for
            every unit; every unit gets ``seed`` (its posterior is the one a
            :func:`lrfcal.calibrate` call with that seed gives, up to round-off of the
            batched program).

    Returns:
        unit -> its DataTree, or the LrfcalError that stopped it, in the units' order.

    Raises:
        OptionError: a bad option, before anything is compiled.
        ObservationError: a table that cannot be split at all (no ``by`` column).
    """
    check_options(
        sampler, likelihood, chains, draws, warmup, prior_draws, laplace_draws, sampler_kw
    )
    if batch_size is None:
        batch_size = default_batch()
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise OptionError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    priors = as_priors(priors)
    opts = {
        "sampler": sampler,
        "likelihood": likelihood,
        "robust": bool(robust),
        "chains": chains,
        "draws": draws,
        "warmup": warmup,
        "seed": int(seed),
        "prior_draws": prior_draws,
        "laplace_draws": laplace_draws,
        "newton_steps": newton_steps,
        "pointwise_draws": pointwise_draws,
        "sampler_kw": dict(sampler_kw),
    }
    units = _units(observations_by_unit, by)
    results: dict[str, xr.DataTree | LrfcalError] = {}
    by_spec: dict = {}
    for unit, obs in units.items():
        if isinstance(obs, LrfcalError):
            results[unit] = obs
            continue
        try:
            spec = _problem(scene, obs, priors, opts).spec
        except LrfcalError as e:
            results[unit] = e
            continue
        by_spec.setdefault(spec, []).append((unit, obs))
    batches = [
        (group[i : i + batch_size], min(batch_size, len(group)))
        for group in by_spec.values()
        for i in range(0, len(group), batch_size)
    ]
    with dask_client(client, workers, needed_by=NEEDED_BY) as dc:
        bar = _bar(progress, len(units), len(results))
        try:
            for done in _run_batches(scene, batches, priors, opts, dc):
                results.update(done)
                if bar is not None:
                    bar.update(len(done))
        finally:
            if bar is not None:
                bar.close()
    return {unit: results[unit] for unit in units}


def _run_batches(scene, batches, priors, opts, client):
    """Yield each batch's [(unit, result)] as it finishes."""
    if client is None:
        for batch, width in batches:
            yield _fit_batch(scene, batch, width, priors, opts)
        return
    dd = distributed_module(NEEDED_BY)
    futures = [
        client.submit(_fit_batch, scene, b, width, priors, opts, pure=False) for b, width in batches
    ]
    for future in dd.as_completed(futures):
        yield future.result()


def _bar(progress: bool, total: int, done: int):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, desc="units", file=sys.stderr, leave=False)


def _n_rows(unit_result) -> int | None:
    if isinstance(unit_result, xr.DataTree) and "observed_data" in unit_result.children:
        od = unit_result["observed_data"]
        return int(sum(od.sizes.get(k, 0) for k in ("point", "censored", "trial")))
    return None


def fleet_summary(results: Mapping[str, xr.DataTree | LrfcalError]) -> list[dict]:
    """One row per unit (:data:`SUMMARY_COLUMNS`): its rows, C's median and 90 %
    equal-tailed interval (empty when C has no prior or is per group), the gate verdict,
    and the one-line error of a unit that did not calibrate (its other cells empty)."""
    rows = []
    for unit, res in results.items():
        row = dict.fromkeys(SUMMARY_COLUMNS, "")
        row["unit"] = unit
        if isinstance(res, BaseException):
            row["error"] = str(res).splitlines()[0] if str(res) else type(res).__name__
            rows.append(row)
            continue
        row["n_rows"] = _n_rows(res)
        post = res["posterior"]
        if "C" in post.data_vars and post["C"].ndim == 2:
            c = np.asarray(post["C"].values).ravel()
            row["C_q05"], row["C_median"], row["C_q95"] = (
                float(q) for q in np.quantile(c, [0.05, 0.5, 0.95])
            )
        g = json.loads(res.attrs["gate"])
        row["gate"] = "passed" if g["passed"] else "failed: " + "; ".join(g["failures"])
        rows.append(row)
    return rows


def write_fleet_summary(rows: list[dict], path: str | Path) -> Path:
    """Write :func:`fleet_summary`'s rows as a CSV, atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row[k] is None else row[k]) for k in SUMMARY_COLUMNS})
    return atomic_text(path, buf.getvalue())
