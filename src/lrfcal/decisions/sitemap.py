r"""Site maps: the availability of :mod:`lrfcal.decisions.availability` at many sites.

A *site set* is an xarray Dataset (or a netCDF file of one) with a ``site`` dimension
and a ``time`` dimension:

* one or more climatology fields with dims (site, time), named as the columns of a
  climatology file (``visibility_km``, ``extinction_per_km``, ...; every site has the
  same number of readings, ``time``);
* optionally ``weight`` (site, time): finite and >= 0 (default 1 per reading);
* any coordinates of the ``site`` dimension (``lat``, ``lon``, ``name``, ...), copied
  to the output as they are.

A reading that is NaN in any field is *missing*: its weight is 0 (it counts for
nothing, as a zero-weight climatology row), whatever ``weight`` says. Refused, with one
line naming the site and the field: a NaN or infinite or negative weight, a site with
no reading of positive weight, a reading out of the field's range.

Every site runs the single-site :func:`~lrfcal.decisions.availability.availability`
itself, on that site's climatology (missing readings as zero-weight rows), with the
same posterior draws (one draw subset from ``seed`` for all sites, so the sites are
compared on common draws) and one range grid. No random number depends on the site,
the chunking or the worker, so any layout gives the same bits. A climatology of T
readings gives compiled programs of one shape on the exact path (zero-weight rows stay
in its sorted CDF), so every site of every chunk reuses the program compiled for the
first.

The sites are cut into chunks of ``chunk`` sites. With a ``dask.distributed`` client,
the chunks are computed by ``xarray.apply_ufunc(..., dask="parallelized")`` over the
site-chunked set; without one (and always without the ``lrfcal[distributed]`` extra)
the same block function runs on each chunk in this process, in order. With ``out`` (a
``.zarr`` store) each finished chunk is written as a region of the store, then marked
done in ``chunk_done`` (so a chunk is present whole or recomputed); the store is built
as ``OUT.partial`` and renamed to ``OUT`` when the last chunk is in, and
``resume=True`` continues an ``OUT.partial`` of the same settings, skipping its done
chunks.

The output per site: A(R) on ``range_m`` (posterior mean, credible band, Monte Carlo
standard error), the posterior quantiles of the range reached at each availability
level, the histogram path's error bound (0 on the exact path), the count of readings of
positive weight and their total weight.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import xarray as xr

from lrfcal._io import atomic_netcdf
from lrfcal.cluster import EXTRA, dask_client, distributed_module
from lrfcal.decisions.availability import availability, progress_bar
from lrfcal.decisions.climatology import Climatology
from lrfcal.errors import ClimatologyError, ForecastError, MissingExtraError, SceneError
from lrfcal.forecasting.request import scene_from_posterior
from lrfcal.inference.posterior import as_posterior
from lrfcal.scene.scene import Scene, resolve_field, validate_override

__all__ = [
    "Sites",
    "read_sites",
    "availability_map",
    "require_extras",
    "synthetic_sites",
    "write_synthetic_sites",
    "MAP_CURVES",
    "DEFAULT_CHUNK",
]

#: sites per chunk (one task of the distributed run, one region of the Zarr store)
DEFAULT_CHUNK = 64

#: the per-site A(R) variables (dims site, range_m), as in the single-site output
MAP_CURVES = ("availability", "availability_lo", "availability_hi", "availability_mc_se")

_SCALARS = ("range_at_availability_rel_error_max", "readings", "weight_total")

#: attributes of the single-site output that differ per site (variables of the map)
_PER_SITE_ATTRS = (
    "climatology",
    "conditions",
    "zero_weight_conditions",
    "weight_total",
    "range_at_availability_rel_error_max",
)

#: What the dask extra is for, in its missing-extra message.
NEEDED_BY = "site maps on workers"


@dataclasses.dataclass(frozen=True)
class Sites:
    """A checked site set (module docstring).

    Attributes:
        fields: {field name: (N, T) readings}, missing readings replaced by the site's
            first valid reading (they have weight 0).
        weights: (N, T) weights, 0 where a reading is missing.
        coords: the ``site`` coordinates of the input (a Dataset with dim ``site``).
        source: the file path, or ``"Dataset"``.
        labels: (N,) a label per site for messages (``site 3 (name)``).
    """

    fields: dict[str, np.ndarray]
    weights: np.ndarray
    coords: xr.Dataset
    source: str
    labels: tuple[str, ...]

    @property
    def n(self) -> int:
        return int(self.weights.shape[0])

    @property
    def times(self) -> int:
        return int(self.weights.shape[1])

    def climatology(self, i: int) -> Climatology:
        """Site ``i`` as a single-site climatology (rows ``time k``)."""
        rows = tuple(f"time {k}" for k in range(self.times))
        fields = {k: v[i] for k, v in self.fields.items()}
        return Climatology(fields, self.weights[i], f"{self.source}: {self.labels[i]}", rows)


def _labels(ds: xr.Dataset, n: int) -> tuple[str, ...]:
    names = ds["name"].values if "name" in ds.coords or "name" in ds else None
    if names is not None and names.shape == (n,):
        return tuple(f"site {i} ({v})" for i, v in enumerate(names))
    return tuple(f"site {i}" for i in range(n))


def read_sites(sites: str | Path | xr.Dataset) -> Sites:
    """Read and check a site set (module docstring); ClimatologyError names the site
    and the field."""
    if isinstance(sites, str | Path):
        source = str(sites)
        if not Path(source).is_file():
            raise ClimatologyError(f"{source}: no such site file")
        try:
            ds = xr.load_dataset(source)
        except (OSError, ValueError) as e:
            raise ClimatologyError(f"{source}: not a netCDF site set ({e})") from None
    elif isinstance(sites, xr.Dataset):
        source, ds = "Dataset", sites
    else:
        raise ClimatologyError(f"sites: expected an xarray Dataset or a .nc path, got {sites!r}")
    for dim in ("site", "time"):
        if dim not in ds.dims:
            raise ClimatologyError(f"{source}: no {dim!r} dimension (dims: {', '.join(ds.dims)})")
    n, t = ds.sizes["site"], ds.sizes["time"]
    if n == 0 or t == 0:
        raise ClimatologyError(f"{source}: no sites or no readings ({n} sites x {t} times)")
    fields, weight = {}, None
    for name, var in ds.data_vars.items():
        if "time" not in var.dims:
            continue
        if set(var.dims) != {"site", "time"}:
            raise ClimatologyError(f"{source}: {name}: dims {var.dims}, expected (site, time)")
        vals = np.asarray(var.transpose("site", "time").values, float)
        if name == "weight":
            weight = vals
            continue
        try:
            resolve_field(str(name))
        except SceneError:
            raise ClimatologyError(
                f"{source}: {name}: not a scene field or 'weight' (fields as in a "
                "climatology file, e.g. visibility_km, extinction_per_km)"
            ) from None
        fields[str(name)] = vals
    if not fields:
        raise ClimatologyError(f"{source}: no climatology field with dims (site, time)")
    labels = _labels(ds, n)
    missing = np.zeros((n, t), bool)
    for v in fields.values():
        missing |= np.isnan(v)
    w = np.ones((n, t)) if weight is None else weight
    bad = ~np.isfinite(w) | (w < 0)
    if bad.any():
        i, k = np.argwhere(bad)[0]
        raise ClimatologyError(
            f"{source}: {labels[i]}, field 'weight', time {k}: must be finite and >= 0, "
            f"got {w[i, k]!r}"
        )
    w = np.where(missing, 0.0, w)
    empty = ~np.any(w > 0, axis=1)
    if empty.any():
        i = int(np.argmax(empty))
        raise ClimatologyError(
            f"{source}: {labels[i]}: no reading of positive weight "
            "(every reading missing (NaN) or of weight 0)"
        )
    for name, v in fields.items():
        inf = np.isinf(v)
        if inf.any():
            i, k = np.argwhere(inf)[0]
            raise ClimatologyError(f"{source}: {labels[i]}, field {name!r}, time {k}: infinite")
        first = v[np.arange(n), np.argmax(~missing, axis=1)]
        fields[name] = np.where(missing, first[:, None], v)
    coords = xr.Dataset(coords={k: c for k, c in ds.coords.items() if c.dims == ("site",)})
    return Sites(fields, w, coords, source, labels)


def _check_ranges(sites: Sites, scene: Scene) -> None:
    """Every reading in its field's range: the bounds depend on the field only (an
    interval), so the smallest and the largest reading of each field decide."""
    for name, v in sites.fields.items():
        for flat in (int(np.argmin(v)), int(np.argmax(v))):
            i, k = np.unravel_index(flat, v.shape)
            where = f"{sites.source}: {sites.labels[i]}, time {k}"
            try:
                validate_override(scene, name, float(v[i, k]), where)
            except SceneError as e:
                raise ClimatologyError(str(e)) from None


def _settings(posterior, sites: Sites, options: dict, chunk: int) -> str:
    """The SHA-256 of everything the map depends on: the posterior's draws (or file),
    the readings and weights, the options, the grid and the chunk size (a resumed store
    must match)."""
    h = hashlib.sha256()
    if isinstance(posterior, str | Path):
        h.update(Path(posterior).read_bytes())
    else:
        for name in sorted(posterior["posterior"].data_vars):
            h.update(name.encode())
            h.update(np.ascontiguousarray(posterior["posterior"][name].values).tobytes())
    for name in sorted(sites.fields):
        h.update(name.encode())
        h.update(np.ascontiguousarray(sites.fields[name]).tobytes())
    h.update(np.ascontiguousarray(sites.weights).tobytes())
    opts = {k: v for k, v in options.items() if k != "scene"}
    scene = options.get("scene")
    opts["scene"] = None if scene is None else scene.config.name
    text = json.dumps(
        {"inputs_sha256": h.hexdigest(), "chunk": int(chunk), **opts},
        sort_keys=True,
        default=lambda x: np.asarray(x).tolist(),
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _worker_jax(dtype: str, cache: tuple | None) -> None:
    """In a fresh worker process: float64 if the run uses it, and the caller's
    persistent compile cache (each worker then loads the programs compiled before)."""
    import jax

    if dtype == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    if cache and not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", cache[1])


def _site_block(*arrays, posterior, names, options, source, cache=None):
    """The map of one chunk of sites: ``arrays`` = the fields (n, T) in ``names``
    order, the weights (n, T), the site index (n,). Returns the per-site outputs
    (``MAP_CURVES`` (n, J) ×4, quantiles (n, Q, L), then ``_SCALARS`` (n,) ×3)."""
    _worker_jax(options["dtype"], cache)
    *fields, weights, index = arrays
    post = as_posterior(posterior, ForecastError)
    n = weights.shape[0]
    out = None
    for i in range(n):
        rows = tuple(f"time {k}" for k in range(weights.shape[1]))
        clim = Climatology(
            {k: np.asarray(v[i], float) for k, v in zip(names, fields, strict=True)},
            np.asarray(weights[i], float),
            f"{source}: site {int(index[i])}",
            rows,
        )
        ds = availability(post, clim, **options)
        vals = [ds[k].values for k in MAP_CURVES]
        vals.append(ds["range_at_availability_quantiles"].values)
        vals += [
            ds.attrs["range_at_availability_rel_error_max"],
            np.sum(clim.weights > 0),
            ds.attrs["weight_total"],
        ]
        if out is None:
            out = [np.empty((n, *np.shape(v))) for v in vals]
        for o, v in zip(out, vals, strict=True):
            o[i] = v
    return tuple(out)


def _ufunc(inputs: list[xr.DataArray], kwargs: dict, grid, levels, quantiles, parallel: bool):
    """``xarray.apply_ufunc`` of :func:`_site_block` over the site dimension."""
    sizes = {"range_m": len(grid), "quantile": len(quantiles), "level": len(levels)}
    extra = {}
    if parallel:
        extra = {
            "dask": "parallelized",
            "output_dtypes": [float] * 8,
            "dask_gufunc_kwargs": {"output_sizes": sizes},
        }
    outs = xr.apply_ufunc(
        _site_block,
        *inputs,
        input_core_dims=[["time"]] * (len(inputs) - 1) + [[]],
        output_core_dims=[["range_m"]] * 4 + [["quantile", "level"]] + [[]] * 3,
        kwargs=kwargs,
        **extra,
    )
    names = [*MAP_CURVES, "range_at_availability_quantiles", *_SCALARS]
    coords = {"range_m": grid, "level": np.asarray(levels), "quantile": np.asarray(quantiles)}
    return xr.Dataset(dict(zip(names, outs, strict=True))).assign_coords(coords)


def _units(ds: xr.Dataset) -> xr.Dataset:
    """CF units and long names of the map's variables."""
    meta = {
        "range_m": ("m", "reported range"),
        "availability": ("1", "posterior mean of A(R), the share of time R is reached"),
        "availability_lo": ("1", "lower end of the credible band of A(R)"),
        "availability_hi": ("1", "upper end of the credible band of A(R)"),
        "availability_mc_se": ("1", "Monte Carlo standard error of the mean A(R)"),
        "range_at_availability_quantiles": ("m", "posterior quantiles of the range reached"),
        "range_at_availability_rel_error_max": ("1", "bound on the rel. error of r_a"),
        "readings": ("1", "readings of positive weight"),
        "weight_total": ("1", "total weight of the readings"),
        "level": ("1", "availability level a"),
        "quantile": ("1", "posterior quantile"),
    }
    for k, (u, long) in meta.items():
        if k in ds.variables:
            ds[k].attrs.update({"units": u, "long_name": long})
    return ds


def _grid(post, sites: Sites, options: dict, ranges_m):
    """The output ranges: ``ranges_m``, else the single-site default grid of the pooled
    extreme readings (each site's smallest and largest reading of each field)."""
    if ranges_m is not None:
        return np.asarray(ranges_m, float)
    rows = set()
    for v in sites.fields.values():
        vv = np.where(sites.weights > 0, v, np.nan)
        for pick in (np.nanargmin(vv, axis=1), np.nanargmax(vv, axis=1)):
            rows.update(zip(range(sites.n), pick.tolist(), strict=True))
    rows = sorted(rows)
    ii, kk = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    clim = Climatology(
        {k: v[ii, kk] for k, v in sites.fields.items()},
        np.ones(ii.size),
        f"{sites.source}: extreme readings",
        tuple(f"{sites.labels[i]}, time {k}" for i, k in rows),
    )
    return availability(post, clim, **{**options, "ranges_m": None}).range_m.values


def _compile_cache() -> tuple | None:
    """(folder, min. compile seconds) of this process's persistent compile cache."""
    import jax

    folder = jax.config.jax_compilation_cache_dir
    return (folder, jax.config.jax_persistent_cache_min_compile_time_secs) if folder else None


def require_extras(out: str | Path | None, distributed: bool) -> None:
    """MissingExtraError (naming ``lrfcal[distributed]``) unless the optional modules a
    map run needs are installed: zarr for a ``.zarr`` output, dask.distributed when
    ``distributed`` (a client, a scheduler address or local workers). Callers check it
    before any work (the CLI before it reads the posterior)."""
    if distributed:
        distributed_module(NEEDED_BY)
    if out is not None and Path(out).suffix.lower() == ".zarr":
        try:
            import zarr  # noqa: F401
        except ImportError:
            raise MissingExtraError(EXTRA, ["zarr"], "site maps in .zarr stores") from None


def availability_map(
    posterior,
    sites,
    scene: Scene | None = None,
    ranges_m=None,
    *,
    levels=(0.9,),
    p: float | None = None,
    credibility: float = 0.95,
    quantiles=(0.05, 0.5, 0.95),
    max_draws: int | None = 4000,
    seed: int = 0,
    method: str = "auto",
    chunk: int = DEFAULT_CHUNK,
    client=None,
    workers: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    progress: bool = False,
    newton_steps: int | None = None,
    dtype: str | None = None,
    attrs: dict | None = None,
) -> xr.Dataset:
    """Availability A(R) and the range at each availability level, per site.

    Args:
        posterior: a posterior DataTree or the path of a posterior file (a path is
            what workers read; a DataTree travels in every task).
        sites: a site set (module docstring): a Dataset or a netCDF path.
        scene: as :func:`lrfcal.decisions.availability.availability`, and so are
            ``ranges_m``, ``levels``, ``p``, ``credibility``, ``quantiles``,
            ``max_draws``, ``seed``, ``method``, ``newton_steps`` and ``dtype`` (one
            draw subset and one range grid for all sites; default grid: the
            single-site default of the pooled extreme readings).
        chunk: sites per chunk (a task; a region of the Zarr store).
        client: a ``dask.distributed`` Client or a scheduler address (the
            ``lrfcal[distributed]`` extra). Neither it nor ``workers``: every chunk in
            this process, in order.
        workers: start a LocalCluster of that many processes instead of ``client``.
        out: write the map to a ``.zarr`` store chunk by chunk (``lrfcal[distributed]``
            extra: zarr), or to a ``.nc`` file at the end; None: only return it.
        resume: continue the ``OUT.partial`` store of an interrupted run (same inputs
            and settings), computing only the chunks not marked done.
        progress: a progress bar over the chunks.
        attrs: more attributes of the output (provenance; not part of the settings).

    Returns:
        The map Dataset (dims site, range_m, quantile, level), loaded in memory.
    """
    require_extras(out, client is not None or workers is not None)  # before any work
    sites = read_sites(sites)
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ForecastError(f"chunk: expected an integer >= 1 (sites per chunk), got {chunk!r}")
    out = None if out is None else Path(out)
    suffix = out.suffix.lower() if out is not None else ""
    if out is not None and suffix not in (".zarr", ".nc"):
        raise ForecastError(f"{out}: unknown map suffix {out.suffix!r} (use .zarr or .nc)")
    if resume and suffix != ".zarr":
        raise ForecastError("resume: needs a .zarr output")
    post = as_posterior(posterior, ForecastError)
    base_scene = scene_from_posterior(post) if scene is None else scene
    _check_ranges(sites, base_scene)
    if dtype is None:
        import jax

        dtype = "float64" if jax.config.jax_enable_x64 else "float32"
    options = {
        "scene": scene,
        "levels": tuple(float(x) for x in np.atleast_1d(levels)),
        "p": p,
        "credibility": credibility,
        "quantiles": tuple(float(x) for x in np.atleast_1d(quantiles)),
        "max_draws": max_draws,
        "seed": seed,
        "method": method,
        "newton_steps": newton_steps,
        "dtype": dtype,
    }
    grid = _grid(post, sites, options, ranges_m)
    options["ranges_m"] = grid
    first = availability(post, sites.climatology(0), **options)  # checks the options too
    extra_attrs, attrs = attrs, {k: v for k, v in first.attrs.items() if k not in _PER_SITE_ATTRS}
    attrs.update(
        {
            "sites": sites.source,
            "site_count": sites.n,
            "times_per_site": sites.times,
            "climatology_fields": ", ".join(sites.fields),
            "sites_per_chunk": int(chunk),
            "missing_readings": "NaN in any field: weight 0",
            "map_definition": "per site, lrfcal.decisions.availability.availability on "
            "that site's readings; one draw subset and one range grid for all sites",
        }
    )
    settings = _settings(posterior, sites, options, chunk)
    attrs["map_settings"] = settings
    attrs.update(extra_attrs or {})
    chunks = [(a, min(a + chunk, sites.n)) for a in range(0, sites.n, chunk)]
    template = _template(sites, grid, options, attrs)
    store = _Store(out, template, chunks, settings, resume) if suffix == ".zarr" else None
    todo = [i for i in range(len(chunks)) if store is None or not store.done[i]]
    kwargs = {
        "posterior": str(posterior) if isinstance(posterior, str | Path) else post,
        "names": tuple(sites.fields),
        "options": options,
        "source": sites.source,
        "cache": _compile_cache(),
    }
    results: dict[int, xr.Dataset] = {}
    with dask_client(client, workers, needed_by=NEEDED_BY) as dc:
        bar = progress_bar(progress, len(chunks))
        bar.update(len(chunks) - len(todo))
        try:
            for i, ds in _compute(sites, chunks, todo, kwargs, grid, options, dc):
                if store is not None:
                    store.write(i, ds)
                else:
                    results[i] = ds
                bar.update(1)
        finally:
            bar.close()
    if store is not None:
        return store.finish()
    body = xr.concat([results[i] for i in range(len(chunks))], dim="site")
    ds = _units(template.merge(body, combine_attrs="override"))
    if suffix == ".nc":
        atomic_netcdf(out, ds)
    return ds


def _inputs(sites: Sites, a: int, b: int, parallel_chunk: int | None) -> list[xr.DataArray]:
    arrs = [*(sites.fields[k][a:b] for k in sites.fields), sites.weights[a:b]]
    das = [xr.DataArray(x, dims=("site", "time")) for x in arrs]
    das.append(xr.DataArray(np.arange(a, b), dims=("site",)))
    if parallel_chunk is not None:
        das = [d.chunk({"site": parallel_chunk}) for d in das]
    return das


def _compute(sites: Sites, chunks, todo, kwargs, grid, options, client):
    """(chunk index, its Dataset) for every chunk in ``todo``, as they finish."""
    lv, q = options["levels"], options["quantiles"]
    if client is None:
        for i in todo:
            a, b = chunks[i]
            yield i, _ufunc(_inputs(sites, a, b, None), kwargs, grid, lv, q, parallel=False)
        return
    from distributed import as_completed

    size = chunks[0][1] - chunks[0][0]
    lazy = _ufunc(_inputs(sites, 0, sites.n, size), kwargs, grid, lv, q, parallel=True)
    futures = {}
    for i in todo:
        a, b = chunks[i]
        futures[client.compute(lazy.isel(site=slice(a, b)))] = i
    for fut in as_completed(futures):
        yield futures[fut], fut.result()


def _template(sites: Sites, grid, options: dict, attrs: dict) -> xr.Dataset:
    """The map's coordinates and attributes (variables filled in by the chunks)."""
    coords = {
        "range_m": grid,
        "level": np.asarray(options["levels"]),
        "quantile": np.asarray(options["quantiles"]),
    }
    ds = sites.coords.assign_coords(coords)
    ds = ds.assign_coords(site=np.arange(sites.n)) if "site" not in ds.coords else ds
    ds.attrs.update(attrs)
    return ds


class _Store:
    """A Zarr store ``OUT.partial`` filled chunk by chunk, renamed to ``OUT`` at the
    end (module docstring)."""

    def __init__(self, out: Path, template: xr.Dataset, chunks, settings: str, resume: bool):
        self.out, self.partial = out, out.with_name(out.name + ".partial")
        self.chunks = chunks
        if resume and self.partial.exists():
            have = xr.open_zarr(self.partial, consolidated=False)
            if have.attrs.get("map_settings") != settings:
                raise ForecastError(
                    f"{self.partial}: made with other inputs or settings; cannot resume "
                    "(run without resume to start again)"
                )
            self.done = np.asarray(have["chunk_done"].values, bool)
            return
        if self.partial.exists():
            _remove_store(self.partial)
        self._create(template, settings)
        self.done = np.zeros(len(chunks), bool)

    def _create(self, template: xr.Dataset, settings: str) -> None:
        import dask.array as da

        n, size = template.sizes["site"], self.chunks[0][1] - self.chunks[0][0]
        shapes = {k: (template.sizes["range_m"],) for k in MAP_CURVES}
        shapes["range_at_availability_quantiles"] = (
            template.sizes["quantile"],
            template.sizes["level"],
        )
        dims = {k: ("site", "range_m") for k in MAP_CURVES}
        dims["range_at_availability_quantiles"] = ("site", "quantile", "level")
        ds = template.copy()
        for k in [*shapes, *_SCALARS]:
            shape = (n, *shapes.get(k, ()))
            chunks = (size, *shapes.get(k, ()))
            ds[k] = (dims.get(k, ("site",)), da.full(shape, np.nan, chunks=chunks))
        ds["chunk_done"] = ("chunk", np.zeros(len(self.chunks), np.int8))  # written now
        ds = _units(ds)
        enc = {k: {"chunks": ds[k].data.chunksize} for k in [*shapes, *_SCALARS]}
        enc["chunk_done"] = {"chunks": (1,)}
        ds.to_zarr(
            self.partial, mode="w", compute=False, encoding=enc, consolidated=False, zarr_format=2
        )

    def write(self, i: int, ds: xr.Dataset) -> None:
        """Chunk ``i``'s variables as one region, then its done mark."""
        a, b = self.chunks[i]
        body = ds.drop_vars(list(ds.coords))
        body.to_zarr(self.partial, region={"site": slice(a, b)}, consolidated=False)
        mark = xr.Dataset({"chunk_done": ("chunk", np.ones(1, np.int8))})
        mark.to_zarr(self.partial, region={"chunk": slice(i, i + 1)}, consolidated=False)
        self.done[i] = True

    def finish(self) -> xr.Dataset:
        """Rename the full store to ``OUT`` (an older ``OUT`` store replaced); the map."""
        import zarr

        zarr.consolidate_metadata(str(self.partial))  # readers open it without a search
        if self.out.exists():
            _remove_store(self.out)
        os.replace(self.partial, self.out)
        ds = xr.open_zarr(self.out).load()
        return ds.drop_vars("chunk_done")


def _remove_store(path: Path) -> None:
    """Remove an earlier Zarr store (refusing anything that does not look like one)."""
    if not path.is_dir() or not any((path / f).exists() for f in ("zarr.json", ".zgroup")):
        raise ForecastError(f"{path}: exists and is not a Zarr store; move it away first")
    shutil.rmtree(path)


def synthetic_sites(n_sites: int = 50, n_times: int = 200, seed: int = 20261221) -> xr.Dataset:
    """A SYNTHETIC site set (NOT measured data), for tests, docs and benchmarks.

    Site i has lat ~ U(35, 60), lon ~ U(-10, 30) and a log-normal visibility climatology
    whose median falls with latitude, 25 km − 0.3 km per degree north of 35° (with a
    ±20 % site factor), sd of ln V 0.5 + 0.3·u (u ~ U(0, 1)); readings V_ik clipped to
    [0.2, 60] km; about 1 % of them NaN (missing), weights 1. All from
    ``numpy.random.default_rng(seed)``, in that order.
    """
    rng = np.random.default_rng(seed)
    lat = rng.uniform(35.0, 60.0, n_sites)
    lon = rng.uniform(-10.0, 30.0, n_sites)
    median = (25.0 - 0.3 * (lat - 35.0)) * rng.uniform(0.8, 1.2, n_sites)
    sd = 0.5 + 0.3 * rng.random(n_sites)
    z = rng.standard_normal((n_sites, n_times))
    vis = np.clip(median[:, None] * np.exp(sd[:, None] * z), 0.2, 60.0)
    vis = np.where(rng.random((n_sites, n_times)) < 0.01, np.nan, np.round(vis, 3))
    ds = xr.Dataset(
        {"visibility_km": (("site", "time"), vis, {"units": "km", "long_name": "visibility"})},
        coords={
            "site": np.arange(n_sites),
            "time": np.arange(n_times),
            "lat": ("site", np.round(lat, 4), {"units": "degrees_north"}),
            "lon": ("site", np.round(lon, 4), {"units": "degrees_east"}),
        },
    )
    ds.attrs.update(
        {
            "title": "SYNTHETIC site set, not measured data",
            "source": "lrfcal.decisions.sitemap.synthetic_sites"
            f"(n_sites={n_sites}, n_times={n_times}, seed={seed})",
        }
    )
    return ds


def write_synthetic_sites(path: str | Path, **kwargs) -> Path:
    """Write :func:`synthetic_sites` as netCDF (whole or not at all)."""
    return atomic_netcdf(Path(path), synthetic_sites(**kwargs))
