"""Scenes: what is simulated, and with which numbers.

A :class:`Scene` is an immutable pytree with two parts:

* ``params``: a dict of numeric leaves **in SI units** (``divergence_rad``,
  ``extinction_per_m``, ...). These may be JAX arrays of any broadcastable shape, so
  one Scene can stand for a whole batch of parameter draws.
* ``config``: a hashable, static :class:`SceneConfig` naming the *structure*: beam
  profile, target shape, which optional effects exist. The physics branches on it in
  Python, so an absent effect is never traced.

Scenes are read from TOML (the contract in DESIGN.md) by :func:`load_scene`, which
validates every key and converts units once. :func:`with_params` returns a new Scene
with some numbers replaced, by mission name (``C``, ``rho``, ``alpha_per_km``,
``cos_phi``) or by dotted file name (``"transmitter.divergence_half_angle_mrad"``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from lrfcal import schema
from lrfcal.scene_check import bounds_error, check_limit
from lrfcal.scene_parse import parse_scene
from lrfcal.scene_types import (
    COMPOSITE_MEAN_COSINE,
    FlatTopOverlapWarning,
    Scene,
    SceneConfig,
    SceneError,
)
from lrfcal.schema import FIELDS, LIMITS, MAX_LENGTH_M, PARAM_ALIASES, SHORT_NAMES

__all__ = [
    "Scene",
    "SceneConfig",
    "SceneError",
    "FlatTopOverlapWarning",
    "load_scene",
    "parse_scene",
    "with_params",
    "resolve_field",
    "validate_override",
    "check_limit",
    "FIELDS",
    "PARAM_ALIASES",
    "SHORT_NAMES",
    "LIMITS",
    "MAX_LENGTH_M",
    "MAX_HALF_ANGLE_MRAD",
    "COMPOSITE_MEAN_COSINE",
]

#: The half-angle limit [mrad] (90°), from the field table.
MAX_HALF_ANGLE_MRAD = LIMITS["transmitter.divergence_half_angle_mrad"][0]


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene TOML file (DESIGN.md, Contract).

    Raises:
        SceneError: one line naming the file and the offending key.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SceneError(f"{path}: cannot read scene file ({e.strerror})") from None
    try:
        text = raw.decode("utf-8")  # TOML is UTF-8, whatever the locale says
    except UnicodeDecodeError as e:
        raise SceneError(f"{path}: not valid TOML (not UTF-8 at byte {e.start})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML ({e})") from None
    return parse_scene(doc, str(path), text)


def resolve_field(key: str) -> str:
    """Map a mission name, dotted file name or short name to a dotted file name."""
    if key in PARAM_ALIASES:
        return PARAM_ALIASES[key]
    if key in FIELDS or key == "target.incidence_deg":
        return key
    if key in SHORT_NAMES:
        return SHORT_NAMES[key]
    raise SceneError(
        f"unknown scene field {key!r} (use a mission name C, rho, alpha_per_km, "
        f"cos_phi or a dotted name such as 'target.reflectance')"
    )


def with_params(scene: Scene, **values) -> Scene:
    """Return a new Scene with some numeric fields replaced.

    Keys are mission names (``C``, ``rho``, ``alpha_per_km``, ``cos_phi``), dotted file
    names in file units (``"transmitter.divergence_half_angle_mrad"``,
    ``"target.incidence_deg"``) or unambiguous short names (``extinction_per_km``,
    ``visibility_km``). Values may be JAX arrays; every physics function broadcasts over
    them and differentiates through them. Setting an extinction or a visibility on a
    scene without ``[atmosphere]`` adds the atmosphere effect (a structural change, so
    jitted callers retrace once).
    """
    params = dict(scene.params)
    cfg = scene.config
    for key, val in values.items():
        field = resolve_field(key)
        internal = schema.field(field).si_key
        if field == "target.incidence_deg":  # cos φ from the angle (not a factor)
            params[internal] = schema.to_si(field, val, jnp)
            continue
        unit_kind = _SIGNAL_UNIT.get(field)
        if unit_kind is not None and unit_kind != cfg.signal:
            sig = "pulse_energy_J" if cfg.signal == "energy" else "peak_power_W"
            raise SceneError(
                f"{cfg.source_path}: {field}: unit does not match the transmitter's {sig}"
            )
        if internal not in params and field not in _ADDABLE:
            raise SceneError(
                f"{cfg.source_path}: {field}: this scene has no such field "
                f"(effects: {', '.join(cfg.effects)})"
            )
        v = schema.to_si(field, val)
        if not hasattr(v, "dtype"):
            v = jnp.asarray(v)
        params[internal] = v
        if field == "atmosphere.extinction_per_km":
            params.pop("visibility_m", None)
            cfg = dataclasses.replace(
                cfg, atmosphere="extinction", visibility_model=None, condition=None
            )
        elif field == "atmosphere.visibility_km":
            if "wavelength_m" not in params:
                raise SceneError(
                    f"{cfg.source_path}: transmitter.wavelength_nm: needed for a visibility model"
                )
            params.pop("extinction_per_m", None)
            cfg = dataclasses.replace(
                cfg,
                atmosphere="visibility",
                visibility_model=cfg.visibility_model or "kim",
                condition=None,
            )
    return Scene(params, cfg, scene.source)


_ADDABLE = {"atmosphere.extinction_per_km", "atmosphere.visibility_km"}
# Fields that share an internal name but carry a unit tied to the scene's signal kind.
_SIGNAL_UNIT = {
    "transmitter.pulse_energy_J": "energy",
    "transmitter.peak_power_W": "power",
    "receiver.min_detectable_energy_J": "energy",
    "receiver.min_detectable_power_W": "power",
}


def validate_override(scene: Scene | None, key: str, value: float, where: str) -> None:
    """Range-check one numeric override (a CSV cell, a CLI flag) against the bounds and
    float64 limit the loader uses for the field (:mod:`lrfcal.schema`).

    Args:
        scene: unused (kept for callers); the bounds depend on the field only.
        key: any name :func:`resolve_field` accepts; the message names it as given.
        value: the value in file units.
        where: the file, row and column (or flag) the value came from.

    Raises:
        SceneError: ``"<where>: <key>: ..."``.
    """
    field = resolve_field(key)
    v = float(value)
    if not np.isfinite(v):
        raise SceneError(f"{where}: {key}: must be finite, got {value!r}")
    try:
        check_limit(field, v, where)
    except SceneError as e:  # the message names the cell (where), not a file key
        raise SceneError(str(e).replace(f"{where}: {field}:", f"{where}: {key}:")) from None
    if bounds_error(field, v):
        b = schema.field(field).bounds
        raise SceneError(f"{where}: {key}: value {v:g} out of range {b.text()}")
