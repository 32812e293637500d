"""The DataTree of a calibration (:func:`assemble`: every group, provenance, gate and
identifiability) and its netCDF file (:func:`write_posterior`, :func:`read_posterior`);
see :mod:`lrfcal.inference.calibrate` for what the tree holds.

ArviZ and CF conventions:

* ``posterior`` and ``prior`` hold the model's parameters only (C, rho, cos_phi,
  alpha_per_km, sigma_obs, the hyperparameters ``<name>_pop`` and ``<name>_tau`` of a
  partially pooled one) and the derived ``log_identified``; the coordinates the sampler
  moves in and that are no parameter (the ridge coordinates ``ridge_t_*``, the
  non-centred offsets ``<name>_z``) are in ``unconstrained_posterior`` and
  ``unconstrained_prior`` (:func:`is_sampler_coordinate`);
* ``observed_data``, ``posterior_predictive``, ``prior_predictive`` and
  ``log_likelihood`` hold one variable per row kind on the kind's dimension
  (:data:`ROW_VARIABLES`), and ``constant_data`` is on the same dimensions: the
  censored intervals, the trial ranges and shots, and every per-row column of the data
  once per row kind (:func:`row_variable`: ``point__condition``, the group label as a
  string; ``trial__atmosphere__visibility_km``, a scene field);
  :func:`row_table` gathers them back into one table in file order;
* every variable and coordinate with a unit has a CF ``units`` attribute (UDUNITS
  spelling: ``m``, ``km-1``, ``1`` for a dimensionless number) and a ``long_name``
  (:func:`describe`).

:func:`read_posterior` converts files of earlier layouts on reading (:func:`row_layout`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import arviz_base as az
import jax
import numpy as np
import xarray as xr

from lrfcal._io import atomic_netcdf, set_cf_attributes
from lrfcal.inference.diagnostics import gate, identifiability
from lrfcal.inference.model import (
    SHEAR_COORDINATE,
    SHEAR_PARAMETER,
    Problem,
    identified_dim,
    pooled_coordinate,
)
from lrfcal.inference.observations import (
    KIND_CENSORED,
    KIND_NAMES,
    KIND_POINT,
    KIND_TRIAL,
    Observations,
)
from lrfcal.inference.pointwise import (
    POINTWISE_BUDGET,
    pointwise,
    pointwise_draw_index,
    prior_program,
    replicate,
)
from lrfcal.scene import fields as schema
from lrfcal.scene.parameters import PARAMETERS
from lrfcal.version import __version__

__all__ = [
    "ROW_VARIABLES",
    "assemble",
    "row_layout",
    "site_dims",
    "write_posterior",
    "read_posterior",
    "as_posterior",
]

#: The variable of each row kind (its dimension) in ``observed_data``,
#: ``posterior_predictive`` and ``log_likelihood``: one name per kind in all three groups,
#: and observed_data holds nothing else, so arviz pairs them (LOO, LOO-PIT,
#: ``plot_ppc_dist``). A censored row's observed ``censored_range_m`` is the geometric
#: midpoint sqrt(lo·hi) of its interval, for predictive checks only: its likelihood is
#: P(lo ≤ R ≤ hi), with the interval in ``constant_data`` (``range_lo_m``, ``range_hi_m``),
#: beside the trial rows' ``range_m`` and ``shots``.
ROW_VARIABLES = {"point": "max_range_m", "censored": "censored_range_m", "trial": "detections"}
CENSORED_MIDPOINT_NOTE = (
    "geometric midpoint sqrt(range_lo_m * range_hi_m) of the censored interval, for "
    "predictive checks; the likelihood uses the interval"
)


#: Where the sampler coordinates of ``posterior`` and ``prior`` go (ArviZ schema groups).
UNCONSTRAINED_GROUPS = {"posterior": "unconstrained_posterior", "prior": "unconstrained_prior"}


def is_sampler_coordinate(name: str) -> bool:
    """Whether a site is a coordinate of the sampler and no model parameter: a ridge
    coordinate ``ridge_t_*``, or the non-centred offset ``<parameter>_z`` or the group log
    product ``<parameter>_w`` of a partially pooled parameter
    (:func:`lrfcal.inference.model.pooled_coordinate`; the parameter itself is in
    ``posterior``)."""
    return name.startswith("ridge_t_") or (name[-2:] in ("_z", "_w") and name[:-2] in PARAMETERS)


def row_variable(kind: str, key: str) -> str:
    """The ``constant_data`` variable of a per-row data column for the rows of ``kind``
    (``point``, ``censored``, ``trial``): ``key`` is a group column (``condition``) or a
    dotted scene field with ``__`` for the dot (``atmosphere__visibility_km``)."""
    return f"{kind}__{key}"


def site_dims(problem: Problem) -> tuple[dict, dict]:
    """dims and coords for every posterior site (group coordinates named after columns)."""
    dims, coords = {}, {}
    for name in problem.free:
        pr = problem.priors[name]
        if pr.per:
            labels = list(problem.obs.groups[pr.per][1])
            coords[pr.per] = labels
            dims[name] = [pr.per]
            if pr.pool:
                dims[pooled_coordinate(problem.spec, name)] = [pr.per]
    dim = identified_dim(problem.spec)
    if dim is not None:
        dims["log_identified"] = [dim]
    return dims, coords


def _flat(draws: dict) -> dict:
    return {k: v.reshape((-1,) + v.shape[2:]) for k, v in draws.items()}


def _unflat(flat: dict, chains: int) -> dict:
    return {k: v.reshape((chains, -1) + v.shape[1:]) for k, v in flat.items()}


def _pointwise_groups(problem: Problem, post: dict, prior: dict, idx, seed: int) -> dict:
    """posterior_predictive, log_likelihood and prior_predictive for the kept draws."""
    chains = next(iter(post.values())).shape[0]
    thin = {k: v[:, idx] for k, v in post.items()}
    pred, ll = pointwise(problem, _flat(thin))
    sig = _flat(thin).get("sigma_obs")
    pp = _unflat(replicate(problem, pred, sig, seed + 1), chains)
    loglik = _unflat({ROW_VARIABLES[k]: v for k, v in ll.items()}, chains)
    n_prior = next(iter(prior.values())).shape[1]
    pidx = pointwise_draw_index(n_prior, problem.obs.n, 1, None)
    pthin = {k: v[:, pidx] for k, v in prior.items()}
    ppred, _ = pointwise(problem, _flat(pthin))
    prior_pp = _unflat(replicate(problem, ppred, _flat(pthin).get("sigma_obs"), seed + 3), 1)
    return {
        "posterior_predictive": (pp, idx),
        "log_likelihood": (loglik, idx),
        "prior_predictive": (prior_pp, pidx),
    }


def _observed_and_constant(obs: Observations) -> tuple[dict, dict, dict]:
    pt, ce, tr = obs.rows(KIND_POINT), obs.rows(KIND_CENSORED), obs.rows(KIND_TRIAL)
    ddims = {
        "max_range_m": ["point"],
        "model_max_range_m": ["point"],
        "censored_range_m": ["censored"],
        "detections": ["trial"],
        "p_detect": ["trial"],
        "range_lo_m": ["censored"],
        "range_hi_m": ["censored"],
        "range_m": ["trial"],
        "shots": ["trial"],
    }
    observed = {}
    if pt.size:
        observed["max_range_m"] = obs.max_range_m[pt]
    if ce.size:
        observed["censored_range_m"] = np.sqrt(obs.range_lo_m[ce] * obs.range_hi_m[ce])
    if tr.size:
        observed["detections"] = obs.detections[tr].astype(int)
    const = {}
    if ce.size:  # the interval of each censored row: what its likelihood uses
        const["range_lo_m"] = obs.range_lo_m[ce]
        const["range_hi_m"] = obs.range_hi_m[ce]
    if tr.size:
        const["range_m"] = obs.range_m[tr]
        const["shots"] = obs.shots[tr].astype(int)
    for kind, idx in zip(KIND_NAMES, (pt, ce, tr), strict=True):
        if not idx.size:
            continue
        for col, (codes, labels) in obs.groups.items():
            key = row_variable(kind, col)
            const[key] = np.asarray([str(x) for x in labels], dtype=str)[codes[idx]]
            ddims[key] = [kind]
        for field, vals in obs.overrides.items():
            key = row_variable(kind, field.replace(".", "__"))
            const[key] = np.asarray(vals, float)[idx]
            ddims[key] = [kind]
    return observed, const, ddims


def _split_sampler_coordinates(draws: dict) -> tuple[dict, dict]:
    """(model parameters, sampler coordinates) of a dict of draws."""
    inner = {k: v for k, v in draws.items() if is_sampler_coordinate(k)}
    return {k: v for k, v in draws.items() if k not in inner}, inner


def _attrs(problem: Problem, res, seed: int, idx) -> dict:
    from lrfcal.scene.provenance import absolute_path, scene_sha256

    obs = problem.obs
    group_labels = {c: list(labels) for c, (_codes, labels) in obs.groups.items()}
    m = res.extra if res.settings["sampler"] == "map" else res.extra.get("map")
    attrs = {
        "lrfcal_version": __version__,
        "scene_toml": problem.scene.source,
        "scene_name": problem.scene.config.name,
        "scene_path": problem.scene.config.source_path,
        "scene_sha256": scene_sha256(problem.scene),
        "data_path": obs.path,
        "data_path_absolute": absolute_path(obs.path),
        "data_sha256": obs.sha256,
        "priors_toml": "\n".join(p.to_toml() for p in problem.priors.values()),
        "priors_json": json.dumps(
            {
                k: {
                    "family": p.family,
                    "args": dict(p.args),
                    "per": p.per,
                    "pool": p.pool,
                    "pool_scale": p.pool_scale,
                }
                for k, p in problem.priors.items()
            }
        ),
        "free_parameters": json.dumps(list(problem.free)),
        "group_labels": json.dumps(group_labels),
        "seed": int(seed),
        "likelihood": problem.likelihood,
        "robust": int(problem.robust),
        "newton_steps": int(problem.newton_steps),
        "sampler_settings": json.dumps(res.settings),
        "sampling_seconds": float(res.seconds),
        "pointwise_draws": int(len(idx)),
        "pointwise_rule": (
            f"per-row groups keep {len(idx)} evenly spaced draws per chain "
            f"(budget {POINTWISE_BUDGET} values per variable)"
        ),
    }
    pooled = {
        name: (
            f"group log product ({name}_w)"
            if pooled_coordinate(problem.spec, name).endswith("_w")
            else f"non-centred offset ({name}_z)"
        )
        for name, pr in problem.priors.items()
        if pr.pool == "partial"
    }
    if pooled:
        attrs["pooled_parameterisation"] = json.dumps(pooled)
    if m is not None:
        info = {"converged": bool(m["converged"]), "steps": int(m["steps"])}
        for key in ("laplace_positive_definite", "noise_power", "shear_dkappa_dalpha"):
            if key in m:  # the Laplace check; the ridge coordinates fitted at the MAP
                info[key] = m[key]
        attrs["map_start"] = json.dumps(info)
    if res.settings["sampler"] == "emcee":
        attrs["emcee_ess"] = json.dumps([float(x) for x in res.extra["ess_autocorr"]])
        attrs["emcee_autocorr_time"] = json.dumps([float(x) for x in res.extra["autocorr_time"]])
    return attrs


def assemble(
    problem: Problem, res, *, seed: int, prior_draws: int, pointwise_draws: int | None = None
) -> xr.DataTree:
    """The DataTree of a sampler result (all groups, provenance, gate, identifiability)."""
    obs, spec = problem.obs, problem.spec
    post = dict(res.draws)
    chains, n_draws = next(iter(post.values())).shape[:2]
    prior = prior_program(spec, int(prior_draws))(jax.random.PRNGKey(seed + 2), problem.data)
    prior = {k: np.asarray(v)[None] for k, v in prior.items()}
    if spec.padded and identified_dim(spec) == "obs":  # the rows of the data, no padding
        post["log_identified"] = np.asarray(post["log_identified"])[..., : obs.n]
        prior["log_identified"] = prior["log_identified"][..., : obs.n]
    idx = pointwise_draw_index(n_draws, obs.n, chains, pointwise_draws)
    thinned = _pointwise_groups(problem, post, prior, idx, seed)
    dims, coords = site_dims(problem)
    pt, ce, tr = obs.rows(KIND_POINT), obs.rows(KIND_CENSORED), obs.rows(KIND_TRIAL)
    coords |= {
        "point": pt.tolist(),
        "censored": ce.tolist(),
        "trial": tr.tolist(),
        "obs": list(range(obs.n)),
    }
    observed, const, ddims = _observed_and_constant(obs)
    ddims = dict(dims) | ddims
    post, post_inner = _split_sampler_coordinates(post)
    prior, prior_inner = _split_sampler_coordinates(prior)
    groups = {"posterior": post, "prior": prior, "observed_data": observed, "constant_data": const}
    for name, inner in (("posterior", post_inner), ("prior", prior_inner)):
        if inner:
            groups[UNCONSTRAINED_GROUPS[name]] = inner
    if res.stats:
        groups["sample_stats"] = res.stats
    attrs = _attrs(problem, res, seed, idx)
    labels = json.loads(attrs["group_labels"])
    datasets = {}
    for name, values in groups.items():
        datasets[name] = _dataset(name, values, ddims, coords)
    for name, (values, draw_idx) in thinned.items():
        if values:
            ds = _dataset(name, values, ddims, coords)
            datasets[name] = ds.assign_coords(draw=np.asarray(draw_idx))
    dt = xr.DataTree.from_dict({k: _described(k, ds, labels, False) for k, ds in datasets.items()})
    dt.attrs.update(attrs)
    dt.attrs["gate"] = json.dumps(gate(dt))
    dt.attrs["identifiability"] = json.dumps(identifiability(dt))
    return dt


# ------------------------------------------------------------------ CF attributes
#: (units, long_name) of the model's parameters and of ``log_identified``
#: (``posterior`` and ``prior``; UDUNITS spelling, ``1`` for a dimensionless number).
PARAMETER_ATTRS = {
    "C": ("1", "operational coefficient C (Kruapech and Widjaja 2010, eq. 25)"),
    "rho": ("1", "diffuse reflectance of the target"),
    "cos_phi": ("1", "cosine of the incidence angle on the target"),
    "alpha_per_km": ("km-1", "atmospheric extinction coefficient"),
    "sigma_obs": ("1", "standard deviation of ln(observed range / model range)"),
    "log_identified": ("1", "ln(C * rho * cos_phi), the product the range data identify"),
}
#: (units, long_name) per row variable in observed_data and the predictive groups.
ROW_ATTRS = {
    "max_range_m": ("m", "maximum range of a point row"),
    "model_max_range_m": ("m", "model maximum range of a point row, without the scatter"),
    "censored_range_m": ("m", "range of a censored row"),
    "detections": ("1", "detections in the shots of a trial row"),
    "p_detect": ("1", "single-shot detection probability at the range of a trial row"),
}
#: (units, long_name) per row variable in log_likelihood: a log density of ln R (point
#: rows), a log probability (censored and trial rows): dimensionless.
LOG_LIKELIHOOD_ATTRS = {
    "max_range_m": ("1", "log likelihood of a point row (density of ln of its range)"),
    "censored_range_m": ("1", "log probability that a censored row's range is in its interval"),
    "detections": ("1", "log binomial probability of the detections of a trial row"),
}
#: (units, long_name) of the fixed variables of constant_data.
CONSTANT_ATTRS = {
    "range_lo_m": ("m", "lower end of the range interval of a censored row"),
    "range_hi_m": ("m", "upper end of the range interval of a censored row"),
    "range_m": ("m", "range of a trial row"),
    "shots": ("1", "shots fired in a trial row"),
}


def _parameter_attrs(name: str) -> tuple[str, str] | None:
    if name in PARAMETER_ATTRS:
        return PARAMETER_ATTRS[name]
    base, _, tail = name.rpartition("_")
    if base in PARAMETER_ATTRS and tail == "pop":
        return PARAMETER_ATTRS[base][0], f"population centre of {base}"
    if base in PARAMETER_ATTRS and tail == "tau":
        return "1", f"population scale of {base} (on its log or logit scale)"
    if base in PARAMETER_ATTRS and tail == "z":
        return "1", f"standardised offset of {base} from its population centre"
    if base in PARAMETER_ATTRS and tail == "w":
        return "1", f"ln(C * rho * cos_phi) of each group of {base}, less a fixed offset"
    if name == "ridge_t_log_product":
        return "1", "ridge coordinate of ln(C * rho * cos_phi) (unconstrained)"
    if name == SHEAR_COORDINATE:
        return "1", f"coordinate of {SHEAR_PARAMETER} on the sheared ridge's scale (unconstrained)"
    if name.startswith("ridge_t_"):
        return "1", f"ridge coordinate of {name[8:]} at fixed product (unconstrained)"
    return None


def _constant_attrs(name: str, labels: dict) -> tuple[str | None, str] | None:
    if name in CONSTANT_ATTRS:
        return CONSTANT_ATTRS[name]
    kind, sep, key = name.partition("__")
    if not sep or kind not in KIND_NAMES:
        return None
    if key in labels:
        return None, f"{key} of a {kind} row (group label)"
    try:
        units, long_name = schema.field_units(key.replace("__", "."))
    except KeyError:  # a field this version does not know: no attributes
        return None
    return units, f"{long_name} (a {kind} row)"


def _variable_attrs(group: str, name: str, labels: dict) -> tuple[str | None, str] | None:
    if group == "log_likelihood":
        return LOG_LIKELIHOOD_ATTRS.get(name)
    if group in ("observed_data", "posterior_predictive", "prior_predictive"):
        return ROW_ATTRS.get(name)
    if group == "constant_data":
        return _constant_attrs(name, labels)
    if group in ("posterior", "prior", *UNCONSTRAINED_GROUPS.values()):
        return _parameter_attrs(name)
    return None


def _coordinate_attrs(name: str, labels: dict) -> tuple[str | None, str] | None:
    if name in KIND_NAMES:
        return None, f"row of the data file ({name} rows; 0-based position among the rows)"
    if name == "obs":
        return None, "row of the data file (0-based position among the rows)"
    if name in labels:
        return None, f"{name} (group label from the data column {name})"
    return None


#: The sampling dimensions of every group but the ``*_data`` ones.
SAMPLE_DIMS = ("chain", "draw")


def _dataset(group: str, values: dict, dims: dict, coords: dict) -> xr.Dataset:
    """One group as arviz's ``from_dict`` makes it: the same dimension names (a dimension
    without a name is ``<variable>_dim_<i>``), coordinates (``coords``, else 0, 1, ...)
    and attributes (``arviz_base.make_attrs``), built from plain variables (arviz
    copies ``coords`` and builds one DataArray per variable: 2.3 ms a group here)."""
    sample = [] if "data" in group else list(SAMPLE_DIMS)
    variables, used = {}, {}
    for name, ary in values.items():
        ary = np.asarray(ary)
        given = list(dims.get(name, []))
        var_dims = [d for d in sample if d not in given] + given
        if "log_likelihood" in group:  # as arviz's skip_event_dims
            var_dims = var_dims[: ary.ndim]
            for i, (dim, size) in enumerate(zip(var_dims, ary.shape, strict=False)):
                if dim in coords and size != len(coords[dim]):
                    var_dims = var_dims[:i]
                    break
        missing = 0
        for i, size in enumerate(ary.shape):
            if i >= len(var_dims):
                var_dims.append(f"{name}_dim_{missing}")
                missing += 1
            dim = var_dims[i]
            used.setdefault(dim, coords[dim] if dim in coords else np.arange(size))
        variables[name] = xr.Variable(var_dims, ary)
    attrs = az.make_attrs(sample_dims=sample)
    return xr.Dataset(variables, coords={d: used[d] for d in used}, attrs=attrs)


def _described(group: str, ds: xr.Dataset, labels: dict, copy: bool = True) -> xr.Dataset:
    """One group with the CF attributes of :func:`describe` (a copy unless ``copy`` is
    False: a dataset :func:`assemble` has just made is given its attributes in place)."""
    ds = ds.copy() if copy else ds
    set_cf_attributes(
        ds,
        lambda name, coord: (
            _coordinate_attrs(name, labels) if coord else _variable_attrs(group, name, labels)
        ),
    )
    if group == "observed_data" and "censored_range_m" in ds.data_vars:
        ds["censored_range_m"].attrs["description"] = CENSORED_MIDPOINT_NOTE
    return ds


def describe(dt: xr.DataTree) -> xr.DataTree:
    """``dt`` with CF attributes: ``units`` (UDUNITS spelling) on every variable and
    coordinate with a unit, ``long_name`` on each, and the note on the observed
    ``censored_range_m`` (its geometric midpoint). The groups are new datasets: the
    input's variables keep their attributes."""
    labels = json.loads(dt.attrs.get("group_labels", "{}"))
    for group in list(dt.children):
        dt[group] = xr.DataTree(_described(group, dt[group].to_dataset(), labels))
    return dt


# ------------------------------------------------------------------ per-row table
def row_table(dt: xr.DataTree) -> xr.Dataset:
    """Every row of the calibration data in file order (dimension ``obs``, the row's
    0-based position): ``row_kind`` (0 point, 1 censored, 2 trial) and each per-row
    column of ``constant_data`` (:func:`row_variable`) gathered from the row kinds
    under its own name (``condition``, ``atmosphere__visibility_km``)."""
    od = dt["observed_data"] if "observed_data" in dt.children else None
    const = dt["constant_data"].to_dataset() if "constant_data" in dt.children else xr.Dataset()
    rows = {}
    for kind in KIND_NAMES:
        if od is not None and od.sizes.get(kind, 0):
            rows[kind] = np.asarray(od[kind].values, int)
    ids = np.sort(np.concatenate([*rows.values(), np.zeros(0, int)]))
    pos = {kind: np.searchsorted(ids, r) for kind, r in rows.items()}
    out = xr.Dataset(coords={"obs": ids})
    kinds = np.zeros(ids.size, np.int32)
    for kind, p in pos.items():
        kinds[p] = KIND_NAMES.index(kind)
    out["row_kind"] = ("obs", kinds)
    keys = []
    for name in const.data_vars:
        kind, sep, key = str(name).partition("__")
        if sep and kind in KIND_NAMES and key not in keys:
            keys.append(key)
    for key in keys:
        parts = {k: const[row_variable(k, key)] for k in pos if row_variable(k, key) in const}
        is_text = any(v.dtype.kind in "OUS" for v in parts.values())
        col = np.full(ids.size, "" if is_text else np.nan, object if is_text else float)
        for kind, v in parts.items():
            col[pos[kind]] = v.values
        out[key] = ("obs", col.astype(str) if is_text else col)
    return out


# ------------------------------------------------------------------ earlier layouts
def _censored_layout(dt: xr.DataTree) -> xr.DataTree:
    """The censored log likelihood as a variable, the interval in constant_data."""
    if "log_likelihood" in dt.children:
        ll = dt["log_likelihood"].to_dataset()
        if "censored" in ll.coords and ll["censored"].dims != ("censored",):
            var = ll["censored"].variable
            ll = ll.drop_vars("censored")
            ll["censored_range_m"] = var
            od = dt["observed_data"] if "observed_data" in dt.children else None
            if od is not None and "censored" in od.coords:
                ll = ll.assign_coords(censored=od.coords["censored"].values)
            dt = dt.copy()
            dt["log_likelihood"] = xr.DataTree(ll)
    if "observed_data" in dt.children and "range_lo_m" in dt["observed_data"].data_vars:
        od = dt["observed_data"].to_dataset()
        bounds = od[["range_lo_m", "range_hi_m"]]
        od = od.drop_vars(["range_lo_m", "range_hi_m"])
        if "censored_range_m" not in od.data_vars:
            od["censored_range_m"] = np.sqrt(bounds["range_lo_m"] * bounds["range_hi_m"])
        const = dt["constant_data"].to_dataset() if "constant_data" in dt.children else None
        const = bounds if const is None else const.merge(bounds.drop_attrs())
        dt = dt.copy()
        dt["observed_data"] = xr.DataTree(od)
        dt["constant_data"] = xr.DataTree(const)
    return dt


def _row_kinds_of(dt: xr.DataTree, const: xr.Dataset) -> np.ndarray:
    """The kind of every row (file order): ``row_kind``, else the row dimensions'
    coordinates in observed_data."""
    if "row_kind" in const.data_vars:
        return np.asarray(const["row_kind"].values, int)
    return np.asarray(row_table(dt)["row_kind"].values, int)


def _constant_on_row_dims(dt: xr.DataTree) -> xr.DataTree:
    """constant_data on the row kinds' dimensions: a layout with one dimension ``obs``
    for all rows (``row_kind``, integer codes ``<column>_code``, scene fields) becomes
    one variable per row kind (:func:`row_variable`), the codes turned into labels."""
    if "constant_data" not in dt.children:
        return dt
    const = dt["constant_data"].to_dataset()
    on_obs = [str(v) for v in const.data_vars if "obs" in const[v].dims]
    if not on_obs:
        return dt
    labels = json.loads(dt.attrs.get("group_labels", "{}"))
    kinds = _row_kinds_of(dt, const)
    out = const.drop_vars(on_obs)
    if "obs" in out.coords:
        out = out.drop_vars("obs")
    rows = np.asarray(const["obs"].values, int) if "obs" in const.coords else np.arange(kinds.size)
    for k, kind in enumerate(KIND_NAMES):
        idx = np.flatnonzero(kinds == k)
        if not idx.size:
            continue
        for name in on_obs:
            if name == "row_kind":
                continue
            values = np.asarray(const[name].values)[idx]
            key = name
            if name.endswith("_code") and name[:-5] in labels:
                key = name[:-5]
                values = np.asarray([str(x) for x in labels[key]], dtype=str)[values.astype(int)]
            out[row_variable(kind, key)] = xr.DataArray(
                values, dims=[kind], coords={kind: rows[idx]}
            )
    dt = dt.copy()
    dt["constant_data"] = xr.DataTree(out)
    return dt


def _sampler_coordinates_apart(dt: xr.DataTree) -> xr.DataTree:
    """Sampler coordinates held in posterior or prior (:func:`is_sampler_coordinate`)
    moved to :data:`UNCONSTRAINED_GROUPS`."""
    for group, target in UNCONSTRAINED_GROUPS.items():
        if group not in dt.children:
            continue
        ds = dt[group].to_dataset()
        names = [str(v) for v in ds.data_vars if is_sampler_coordinate(str(v))]
        if not names:
            continue
        inner = ds[names]
        if target in dt.children:
            inner = dt[target].to_dataset().merge(inner)
        dt = dt.copy()
        dt[group] = xr.DataTree(ds.drop_vars(names))
        dt[target] = xr.DataTree(inner)
    return dt


def row_layout(dt: xr.DataTree) -> xr.DataTree:
    """``dt`` in the layout :func:`assemble` writes, from the layouts of earlier files:

    * a censored log likelihood stored under its dimension's own name ``censored``
      (which xarray keeps as a coordinate, not a data variable, so arviz and
      :mod:`lrfcal.decisions.compare` do not see it) becomes the data variable
      ``censored_range_m``; a censored interval (``range_lo_m``, ``range_hi_m``) held in
      observed_data moves to constant_data, and the observed ``censored_range_m`` is
      added from it;
    * constant_data on one dimension ``obs`` (``row_kind``, ``<column>_code``, scene
      fields) moves to the row kinds' dimensions, the codes to their labels;
    * ridge coordinates and non-centred offsets in posterior or prior move to
      ``unconstrained_posterior`` and ``unconstrained_prior``;

    and the tree gets its CF attributes (:func:`describe`). A tree already in this
    layout is returned as is."""
    new = _sampler_coordinates_apart(_constant_on_row_dims(_censored_layout(dt)))
    return dt if new is dt else describe(new)


def write_posterior(dt: xr.DataTree, path: str | Path) -> Path:
    """Write the DataTree to netCDF atomically: a temporary file beside it, then rename."""
    return atomic_netcdf(path, dt)  # built in memory: a full disk is one error


def read_posterior(path: str | Path) -> xr.DataTree:
    """Open a posterior written by :func:`write_posterior` (loaded into memory)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such posterior file")
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, not a posterior file (.nc)")
    try:
        # load and close: a file replaced later must not be served from xarray's cache
        with xr.open_datatree(path, engine="h5netcdf") as handle:
            dt = handle.load()
    except Exception as e:  # noqa: BLE001 - any reader failure is a bad file for the user
        raise ValueError(
            f"{path}: not a readable lrfcal posterior ({type(e).__name__}: {e})"
        ) from None
    if "scene_toml" not in dt.attrs:
        raise ValueError(f"{path}: not an lrfcal posterior (no scene_toml attribute)")
    return row_layout(dt)


def as_posterior(posterior, error: type[Exception] | None = None) -> xr.DataTree:
    """A posterior argument as a DataTree: a path (``str`` or ``os.PathLike``) is read by
    :func:`read_posterior`; anything else (a DataTree) is returned as it is. A file that
    cannot be read raises ``error`` with the reader's one-line message (None: the
    reader's FileNotFoundError or ValueError)."""
    if not isinstance(posterior, str | os.PathLike):
        return posterior
    try:
        return read_posterior(posterior)
    except (FileNotFoundError, ValueError) as e:
        if error is None:
            raise
        raise error(str(e)) from None
