"""A validated forecast request: scene, overrides, knobs and posterior draws.

:func:`make_plan` turns a :func:`lrfcal.forecast` call into a :class:`Plan` (host arrays
of the draws, the sweep, the knob values, the devices and the chunk size);
:func:`shard` puts one chunk's draw axis over the devices. The forecast passes
(:mod:`lrfcal.forecasting.kernels`) and the availability tool
(:mod:`lrfcal.decisions.availability`) both run from a Plan.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from lrfcal.counts import DEFAULT_NEWTON_STEPS, MAX_NEWTON_STEPS
from lrfcal.errors import ForecastError, SceneError
from lrfcal.physics.beam import GaussianBeam
from lrfcal.physics.target import EllipseTarget
from lrfcal.scene import fields as schema
from lrfcal.scene.parameters import PHYSICAL_PARAMETERS
from lrfcal.scene.parse import parse_scene
from lrfcal.scene.scene import Scene, resolve_field, validate_override
from lrfcal.scene.scene import with_params as _with_params

__all__ = [
    "Plan",
    "check_group",
    "check_request",
    "forecast_knobs",
    "int_knob",
    "make_plan",
    "overridden_params",
    "pad_draws",
    "posterior_draws",
    "scene_from_posterior",
    "shard",
    "sweep_overrides",
]


def scene_from_posterior(posterior) -> Scene:
    import tomllib

    text = posterior.attrs["scene_toml"]
    return parse_scene(tomllib.loads(text), posterior.attrs.get("scene_path", "<posterior>"), text)


def check_group(posterior, group: dict[str, str] | None, where: str = "group") -> dict[str, str]:
    """Validate a group choice against the posterior's group columns and labels.

    Every key must be a group column of the calibration data; every label one of that
    column's labels, or ``"new"`` (where a parameter per that column is partially
    pooled). Raises :class:`ForecastError` naming ``where`` and the bad entry.
    """
    group = {str(k): str(v) for k, v in dict(group or {}).items()}
    known = json.loads(posterior.attrs.get("group_labels", "{}"))
    priors = json.loads(posterior.attrs.get("priors_json", "{}"))
    for col, lab in group.items():
        if col not in known:
            cols = ", ".join(known) or "none"
            raise ForecastError(f"{where} {col}={lab}: unknown group column (known: {cols})")
        labels = [str(x) for x in known[col]]
        pooled = any(p.get("per") == col and p.get("pool") == "partial" for p in priors.values())
        if lab == "new" and pooled:
            continue
        if lab not in labels:
            hint = ", or new" if pooled else ""
            why = "no parameter per " + col + " is partially pooled" if lab == "new" else ""
            raise ForecastError(
                f"{where} {col}={lab}: "
                + (why if why else f"unknown {col} label")
                + f" (known: {', '.join(labels)}{hint})"
            )
    return group


def posterior_draws(
    posterior,
    group: dict[str, str] | None = None,
    *,
    max_draws: int | None = None,
    seed: int = 0,
    skip=(),
) -> dict[str, np.ndarray]:
    """Flat draws {name: (S,)} of C, rho, alpha_per_km, cos_phi, sigma_obs.

    A per-group parameter needs its group chosen (``group={"condition": "haze"}``); a
    partially pooled one may take ``"new"``: fresh draws from the population.
    """
    post = posterior["posterior"].to_dataset()
    free = json.loads(posterior.attrs.get("free_parameters", "[]"))
    priors = json.loads(posterior.attrs.get("priors_json", "{}"))
    group = check_group(posterior, group)
    rng = np.random.default_rng(seed)
    out = {}
    n = post.sizes["chain"] * post.sizes["draw"]
    for name in [*free, "sigma_obs"]:
        if name not in post.data_vars or name in skip:
            continue
        da = post[name]
        dims = [d for d in da.dims if d not in ("chain", "draw")]
        if not dims:
            out[name] = da.values.reshape(n)
            continue
        dim = dims[0]
        labels = [str(x) for x in da.coords[dim].values]
        if dim not in group:
            # α is also replaced by an extinction or visibility override (skip)
            atm = name == "alpha_per_km"
            raise ForecastError(
                f"{name} is per {dim} ({', '.join(labels)}): choose one with "
                f"group {dim}=<label>"
                + (" or new" if priors.get(name, {}).get("pool") else "")
                + (", or set visibility_km=V or extinction_per_km=X" if atm else "")
                + f" (command line: --group {dim}=<label>"
                + (", --visibility-km V or --extinction-per-km X" if atm else "")
                + ")"
            )
        lab = group[dim]
        if lab == "new":
            if priors.get(name, {}).get("pool") != "partial":
                raise ForecastError(f'{name}: a new {dim} needs partial pooling (pool = "partial")')
            centre = post[f"{name}_pop"].values.reshape(n)
            tau = post[f"{name}_tau"].values.reshape(n)
            from lrfcal.inference.model import population_link
            from lrfcal.inference.priors import parse_priors

            pr = parse_priors({name: {"dist": priors[name]["family"], **priors[name]["args"]}})[
                name
            ]
            fwd, inv = population_link(pr)
            z = rng.standard_normal(n)
            out[name] = np.asarray(inv(fwd(jnp.asarray(centre)) + tau * z))
        else:
            if lab not in labels:
                raise ForecastError(f"{name}: unknown {dim} {lab!r} (known: {', '.join(labels)})")
            out[name] = da.sel({dim: da.coords[dim].values[labels.index(lab)]}).values.reshape(n)
    if max_draws is not None and n > max_draws:
        idx = rng.choice(n, max_draws, replace=False)
        out = {k: v[idx] for k, v in out.items()}
    return out


def sweep_overrides(scene: Scene, overrides: dict):
    """Validate overrides; return (names, grids, scalars): each grid a 1-D float array
    (a list adds a sweep dimension), scalars {key: float} (no dimension)."""
    names, grids, scalars = [], [], {}
    for key, val in overrides.items():
        try:
            resolve_field(key)
        except SceneError as e:
            raise ForecastError(str(e)) from None
        try:
            raw = np.asarray(val, float)
        except (TypeError, ValueError):
            raise ForecastError(f"{key}: expected a number or a list of numbers") from None
        arr = np.atleast_1d(raw)
        if arr.ndim != 1 or arr.size == 0:
            raise ForecastError(f"{key}: expected a number or a list of numbers")
        for v in arr:
            try:
                validate_override(scene, key, float(v), "override")
            except SceneError as e:
                raise ForecastError(str(e)) from None
        if raw.ndim == 0:
            scalars[key] = float(raw)
            continue
        if np.unique(arr).size != arr.size:
            raise ForecastError(f"{key}: repeated values in the sweep")
        names.append(key)
        grids.append(arr)
    return names, grids, scalars


def overridden_params(keys) -> tuple[str, ...]:
    """Calibrated parameters that overrides replace (their draws are not used), in
    :data:`PHYSICAL_PARAMETERS` order: each field's parameter in the scene schema
    (:data:`lrfcal.scene.fields.PARAMETER_FIELDS`: an extinction or a visibility for α,
    an incidence angle or cosine for cos φ, ...)."""
    set_by = {schema.PARAMETER_FIELDS.get(resolve_field(k)) for k in keys}
    return tuple(k for k in PHYSICAL_PARAMETERS if k in set_by)


# ---------------------------------------------------------------------------- knobs
def _has_ellipse_quadrature(scene: Scene) -> bool:
    """The scene's F is the ellipse quadrature (an ellipse or a tilted circle, Gaussian
    beam, ``ellipse_method = "quadrature"``): the one place ``ellipse_nodes`` acts."""
    target = scene.target
    return (
        isinstance(target, EllipseTarget)
        and target.method == "quadrature"
        and isinstance(scene.beam, GaussianBeam)
    )


def _node_bounds(key: str) -> tuple[int, int]:
    """(lo, hi) of a node-count field of the scene schema (one bound for file and knob)."""
    b = schema.field(key).bounds
    return int(b.lo), int(b.hi)


def int_knob(name: str, value, lo: int, hi: int | None = None) -> int:
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool)
    if not ok or value < lo or (hi is not None and value > hi):
        top = f" and <= {hi}" if hi is not None else ""
        raise ForecastError(f"{name}: expected an integer >= {lo}{top}, got {value!r}")
    return int(value)


def forecast_knobs(
    scene: Scene,
    posterior=None,
    *,
    newton_steps=None,
    ellipse_nodes=None,
    fading_nodes=None,
    dtype=None,
):
    """(scene with the node overrides, knob values) for a forecast; a knob that does not
    apply to the scene (nodes of an effect it does not have) is a ForecastError.

    ``newton_steps`` defaults to the posterior's ``attrs["newton_steps"]`` (the value
    the calibration used), else the solver default; ``dtype`` to float64 under x64."""
    cfg, changes = scene.config, {}
    if ellipse_nodes is not None:
        if not _has_ellipse_quadrature(scene):
            raise ForecastError(
                f"ellipse_nodes: scene {cfg.name} has no ellipse quadrature (target "
                f"{cfg.shape}, beam {cfg.beam}, ellipse_method {cfg.ellipse_method})"
            )
        changes["ellipse_nodes"] = int_knob(
            "ellipse_nodes", ellipse_nodes, *_node_bounds("target.ellipse_nodes")
        )
    if fading_nodes is not None:
        if cfg.fading is None:
            raise ForecastError(f"fading_nodes: scene {cfg.name} has no [receiver.fading]")
        changes["fading_nodes"] = int_knob(
            "fading_nodes", fading_nodes, *_node_bounds("receiver.fading.nodes")
        )
    if changes:
        scene = Scene(scene.params, dataclasses.replace(cfg, **changes), scene.source)
    if newton_steps is None:
        attrs = getattr(posterior, "attrs", None) or {}
        newton_steps = int(attrs.get("newton_steps", DEFAULT_NEWTON_STEPS))
    steps = int_knob("newton_steps", newton_steps, 1, MAX_NEWTON_STEPS)
    if dtype is None:
        name = "float64" if jax.config.jax_enable_x64 else "float32"
    else:
        try:
            name = np.dtype(dtype).name
        except TypeError:
            name = str(dtype)
    if name not in ("float32", "float64"):
        raise ForecastError(f"dtype: expected float32 or float64, got {dtype!r}")
    if name == "float64" and not jax.config.jax_enable_x64:
        raise ForecastError(
            'dtype float64 needs x64: jax.config.update("jax_enable_x64", True) first'
        )
    cfg = scene.config
    knobs = {
        "newton_steps": steps,
        "dtype": name,
        "ellipse_nodes": cfg.ellipse_nodes if _has_ellipse_quadrature(scene) else "n/a",
        "fading_nodes": cfg.fading_nodes if cfg.fading is not None else "n/a",
    }
    return scene, knobs


def shard(x, devices):
    """``x`` with its last (draw) axis sharded over ``devices`` (as is when it does not divide)."""
    if len(devices) <= 1 or x.shape[-1] % len(devices):
        return x
    mesh = Mesh(np.asarray(devices), ("draw",))
    spec = PartitionSpec(*([None] * (x.ndim - 1)), "draw")
    return jax.device_put(x, NamedSharding(mesh, spec))


# ---------------------------------------------------------------------------- the plan
@dataclasses.dataclass
class Plan:
    """A validated forecast request: the scene, the sweep and the draws (host arrays)."""

    scene: Scene
    names: list
    grids: list
    scalars: dict
    draws: dict
    overridden: tuple
    knobs: dict
    devices: list
    chunk: int
    noise: bool

    @property
    def shape(self) -> tuple:
        return tuple(g.size for g in self.grids)

    @property
    def n(self) -> int:
        return next(iter(self.draws.values())).shape[0]

    def chunks(self, size: int | None = None):
        """(start, stop, pad) of every chunk of ``size`` draws (default ``self.chunk``)."""
        size = size or self.chunk
        for start in range(0, self.n, size):
            stop = min(start + size, self.n)
            yield start, stop, size - (stop - start)

    def sweep_values(self) -> dict:
        """Swept fields as arrays that broadcast against a trailing draw axis."""
        out, k = {}, len(self.shape)
        for i, (name, g) in enumerate(zip(self.names, self.grids, strict=True)):
            idx = [1] * (k + 1)
            idx[i] = g.size
            out[name] = g.reshape(idx)
        return out

    def chunk_scene(self, vals: dict) -> Scene:
        """The scene for one chunk: draws ``vals`` {name: (..., chunk)} and the sweep, in
        the forecast's dtype, draw axes sharded over the devices."""
        dt = self.knobs["dtype"]
        cast = {k: shard(jnp.asarray(v, dt), self.devices) for k, v in vals.items()}
        s = _with_params(self.scene, **cast)
        sweep = self.sweep_values()
        if sweep:
            s = _with_params(s, **{k: jnp.asarray(v, dt) for k, v in sweep.items()})
        return s


def check_request(p, credibility, ranges_m):
    if not 0.0 < credibility < 1.0:
        raise ForecastError(f"credibility must be in (0, 1), got {credibility}")
    if p is not None and not 0.0 < p < 1.0:
        raise ForecastError(f"p must be in (0, 1), got {p}")
    if ranges_m is None:
        return None
    r = np.asarray(ranges_m, float)
    if r.ndim != 1 or r.size == 0 or np.any(r <= 0) or np.any(np.diff(r) <= 0):
        raise ForecastError("ranges must be positive and strictly increasing")
    return r


def make_plan(
    posterior,
    scene,
    overrides,
    *,
    group,
    max_draws,
    seed,
    chunk,
    devices,
    knobs,
    extra_fields=(),
) -> Plan:
    """Validate a forecast request and draw the posterior: a :class:`Plan`.

    ``extra_fields``: scene fields that the caller sets per condition itself (a
    climatology's columns); the calibrated parameters they replace are not drawn.
    """
    scene = scene_from_posterior(posterior) if scene is None else scene
    scene, knob_values = forecast_knobs(scene, posterior, **knobs)
    names, grids, scalars = sweep_overrides(scene, overrides)
    overridden = overridden_params([*names, *scalars, *extra_fields])
    if scalars:
        scene = _with_params(scene, **scalars)
    scene = scene.astype(knob_values["dtype"])
    if max_draws is not None:
        int_knob("max_draws", max_draws, 1)
    draws = posterior_draws(posterior, group, max_draws=max_draws, seed=seed, skip=overridden)
    if not draws:
        raise ForecastError("the posterior has no draws of any parameter to forecast from")
    devices = list(devices) if devices is not None else jax.devices()
    n = next(iter(draws.values())).shape[0]
    chunk = max(len(devices), (min(chunk, n) // len(devices)) * len(devices))
    noise = "threshold_factor" in scene.params
    knob_values["max_draws"] = "all" if max_draws is None else int(max_draws)
    return Plan(scene, names, grids, scalars, draws, overridden, knob_values, devices, chunk, noise)


def pad_draws(x, start, stop, pad, mode="edge"):
    """``x[..., start:stop]`` padded on the last (draw) axis by ``pad`` (a fixed chunk)."""
    return np.pad(x[..., start:stop], [(0, 0)] * (x.ndim - 1) + [(0, pad)], mode=mode)
