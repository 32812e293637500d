"""Scenes: what is simulated, and with which numbers.

A :class:`Scene` is an immutable pytree with two parts:

* ``params``: a dict of numeric leaves **in SI units** (``divergence_rad``,
  ``extinction_per_m``, ...). These may be JAX arrays of any broadcastable shape, so
  one Scene can stand for a whole batch of parameter draws.
* ``config``: a hashable, static :class:`SceneConfig` naming the *structure*: beam
  profile, target shape, which optional effects exist. The physics branches on it in
  Python, so an absent effect is never traced.

Scenes are read from TOML (the contract in DESIGN.md) by
:func:`~lrfcal.scene.parse.load_scene`, which validates every key and converts units
once. :func:`with_params` returns a new Scene with some numbers replaced, by mission
name (``C``, ``rho``, ``alpha_per_km``, ``cos_phi``) or by dotted file name
(``"transmitter.divergence_half_angle_mrad"``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from lrfcal.errors import SceneError
from lrfcal.physics.atmosphere import (
    Atmosphere,
    Refraction,
    atmosphere_component,
    refraction_component,
)
from lrfcal.physics.beam import FlatTopBeam, GaussianBeam, beam_component
from lrfcal.physics.fading import GammaFading, LognormalFading, fading_component
from lrfcal.physics.orientation import SpecularHighlight, specular_component
from lrfcal.physics.receiver import (
    Photodetector,
    Radiometry,
    SolarBackground,
    Threshold,
    background_component,
    photodetector_component,
    radiometry_component,
    threshold_component,
)
from lrfcal.physics.target import (
    SolidFraction,
    Target,
    solid_fraction_component,
    target_component,
)
from lrfcal.scene import fields as schema
from lrfcal.scene.check import bounds_error, check_limit
from lrfcal.scene.fields import LIMITS, OVERRIDABLE, PARAM_ALIASES, SHORT_NAMES

__all__ = [
    "Scene",
    "SceneConfig",
    "COMPOSITE_MEAN_COSINE",
    "with_params",
    "resolve_field",
    "validate_override",
    "MAX_HALF_ANGLE_MRAD",
]


COMPOSITE_MEAN_COSINE = 2.0 / math.pi  # V, "Target Shape": uniform incidence on [0, π/2]


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Static structure of a scene (hashable; changing it retraces)."""

    name: str = "scene"
    radiometry: str = "lambertian"  # "lambertian" D²/4R² | "hemispherical" D²/8R² (K)
    signal: str = "energy"  # "energy" [J] | "power" [W]
    beam: str = "gaussian"  # "gaussian" | "flat_top"
    flat_top_cap: bool = True  # False reproduces K(12) (no min(1, ·))
    flat_top_overlap: str = "exact"  # exact (disc ∩ target area) | capped (min(1, A/πw²))
    waist: bool = False
    jitter: bool = False
    jitter_mode: str = "widen"  # widen (w_eff² = w² + 4σ²R²) | random_offset (P_d spread)
    jitter_nodes: int = 16  # random_offset: Gauss-Legendre nodes per panel and axis
    beam_expander: float | None = None  # magnification M: θ = θ_laser/M (K §3)
    pulse_width_ns: float | None = None  # peak power P = E/τ from pulse_energy_J (K §3)
    shape: str = "extended"  # extended | circle | ellipse | rectangle
    ellipse_method: str = "quadrature"  # quadrature | equal_area
    ellipse_nodes: int = 16  # n: 2n midpoints (far rule) and 2n Gauss-Hermite nodes (near)
    incidence: str = "angle"  # angle | cosine | composite
    tilt_shrinks_target: bool = True
    specular: bool = False
    solid_fraction: bool = False
    atmosphere: str | None = None  # None | how the file gave σ: "extinction" | "visibility"
    visibility_model: str | None = None  # kim | kruse (the file's; None: the schema default)
    condition: str | None = None  # Voxtel Table 2 name, when given so
    refraction: bool = False
    refractive_index_model: str | None = None  # None (a constant) | ciddor | edlen
    refractive_index_kind: str | None = None  # None (a constant) | group | phase
    weather_indices: tuple[float, float] | None = None  # (phase n, group n_g) of the weather
    threshold: str = "min_signal"  # min_signal | nei | nep
    background: bool = False
    receiver_currents: bool = False  # responsivity_A_W given
    dark_current: bool = False
    fading: str | None = None  # None | lognormal | gamma
    fading_nodes: int = 16
    speckle_modes: int = 1  # gamma fading: M (static, it sets the Laguerre weight)
    source_path: str = "<memory>"

    @property
    def effects(self) -> tuple[str, ...]:
        """Names of the components this scene simulates, in link-budget order."""
        out = [f"beam:{self.beam}", f"radiometry:{self.radiometry}"]
        if self.waist:
            out.append("beam_waist")
        if self.beam_expander is not None:
            out.append(f"beam_expander({self.beam_expander:g}x)")
        if self.pulse_width_ns is not None:
            out.append(f"peak_power_from_pulse({self.pulse_width_ns:g} ns)")
        if self.jitter:
            out.append(
                "pointing_jitter"
                if self.jitter_mode == "widen"
                else f"pointing_jitter:random_offset({self.jitter_nodes} nodes)"
            )
        shape = self.shape
        if shape == "ellipse":
            shape += f"({self.ellipse_method}"
            shape += f",{self.ellipse_nodes} nodes)" if self.ellipse_method == "quadrature" else ")"
        out.append(f"target:{shape}")
        if self.beam == "flat_top" and self.shape != "extended":
            out.append(f"flat_top_overlap:{self.flat_top_overlap}")
        if self.shape != "extended" and self.tilt_shrinks_target:
            out.append("tilt_foreshortening")
        out.append("composite_mean_cosine" if self.incidence == "composite" else "orientation")
        if self.specular:
            out.append("phong_highlight")
        if self.solid_fraction:
            out.append("solid_fraction")
        if self.atmosphere == "extinction":
            out.append(
                "atmosphere:extinction"
                + (f"(condition={self.condition})" if self.condition else "")
            )
        elif self.atmosphere == "visibility":
            out.append(f"atmosphere:visibility({self.visibility_model})")
        if self.refraction:
            model, kind = self.refractive_index_model, self.refractive_index_kind
            out.append("refractive_index" + (f"({model},{kind})" if model else ""))
        out.append(f"threshold:{self.threshold}")
        if self.background:
            out.append("solar_background")
        if self.receiver_currents:
            out.append("receiver_currents" + ("(dark current)" if self.dark_current else ""))
        if self.fading:
            out.append(f"fading:{self.fading}({self.fading_nodes} nodes)")
        return tuple(out)


class Scene(eqx.Module):
    """An LRF, a target and the air between them. Immutable pytree.

    Attributes:
        params: numeric fields in SI units, keyed by internal name (see
            :data:`lrfcal.scene.fields.SCHEMA`). Leaves may be arrays; physics broadcasts over them.
        config: the static structure (:class:`SceneConfig`).
        beam, target, atmosphere, specular, refraction, fading, solid_fraction,
            radiometry, threshold, background, photodetector: the effect
            components the config names, as small equinox Modules (None where absent)
            built on access from ``params``. Never stored: the leaves, the jit cache key and
            :func:`lrfcal.scene.scene.with_params` stay those of ``params``.
        source: the TOML text the scene was read from (kept for provenance).
    """

    params: dict[str, Any]
    config: SceneConfig = eqx.field(static=True)
    source: str = eqx.field(static=True, default="")

    @property
    def effects(self) -> tuple[str, ...]:
        """The components this scene simulates; anything absent is never traced."""
        return self.config.effects

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def beam(self) -> GaussianBeam | FlatTopBeam:
        """The beam component (:mod:`lrfcal.physics.beam`), built from ``params`` and
        ``config``: its leaves are this scene's arrays, so it broadcasts and traces
        with them, and the Scene's pytree structure is unchanged."""
        return beam_component(self.params, self.config)

    @property
    def target(self) -> Target:
        """The target component (:mod:`lrfcal.physics.target`), built like :attr:`beam`."""
        return target_component(self.params, self.config)

    @property
    def atmosphere(self) -> Atmosphere | None:
        """The atmosphere component (:mod:`lrfcal.physics.atmosphere`, one leaf σ
        whatever form the file gave it in); None if absent."""
        return atmosphere_component(self.params, self.config)

    @property
    def specular(self) -> SpecularHighlight | None:
        """The target's Phong highlight (:mod:`lrfcal.physics.orientation`); None if absent."""
        return specular_component(self.params, self.config)

    @property
    def refraction(self) -> Refraction | None:
        """The refractive-index bias of reported ranges; None if the scene has none."""
        return refraction_component(self.params, self.config)

    @property
    def fading(self) -> LognormalFading | GammaFading | None:
        """The signal fading law (:mod:`lrfcal.physics.fading`); None if absent."""
        return fading_component(self.params, self.config)

    @property
    def solid_fraction(self) -> SolidFraction | None:
        """The target's solid fraction (:mod:`lrfcal.physics.target`); None if whole."""
        return solid_fraction_component(self.params, self.config)

    @property
    def radiometry(self) -> Radiometry:
        """The receiver's collection factor Ω(R) (:mod:`lrfcal.physics.receiver`)."""
        return radiometry_component(self.params, self.config)

    @property
    def threshold(self) -> Threshold:
        """The detection threshold (minimum signal, NEI or NEP, with the background
        where there is one; :mod:`lrfcal.physics.receiver`)."""
        return threshold_component(self.params, self.config)

    @property
    def background(self) -> SolarBackground | None:
        """The solar background (:mod:`lrfcal.physics.receiver`); None if absent."""
        return background_component(self.params, self.config)

    @property
    def photodetector(self) -> Photodetector | None:
        """The detector's responsivity and dark current; None without
        ``receiver.responsivity_A_W``."""
        return photodetector_component(self.params, self.config)

    def astype(self, dtype) -> Scene:
        """The same scene with every parameter cast to ``dtype`` (e.g. ``jnp.float32``)."""
        return Scene(
            {k: jnp.asarray(v, dtype) for k, v in self.params.items()}, self.config, self.source
        )

    def __getitem__(self, key: str):
        return self.params[key]


#: The half-angle limit [mrad] (90°), from the field table.
MAX_HALF_ANGLE_MRAD = LIMITS["transmitter.divergence_half_angle_mrad"][0]


def resolve_field(key: str) -> str:
    """Map a mission name, dotted file name or short name to a dotted file name."""
    if key in PARAM_ALIASES:
        return PARAM_ALIASES[key]
    if key in OVERRIDABLE:
        return key
    if key in SHORT_NAMES:
        return SHORT_NAMES[key]
    raise SceneError(
        f"unknown scene field {key!r} (use a mission name C, rho, alpha_per_km, "
        f"cos_phi or a dotted name such as 'target.reflectance')"
    )


def with_params(scene: Scene, **values) -> Scene:
    """Return a new Scene with some numeric fields replaced: the values change, the
    structure (``scene.config``, the set of ``params`` keys) does not.

    Keys are mission names (``C``, ``rho``, ``alpha_per_km``, ``cos_phi``), dotted file
    names in file units (``"transmitter.divergence_half_angle_mrad"``,
    ``"target.incidence_deg"``) or unambiguous short names (``extinction_per_km``,
    ``visibility_km``). Values may be JAX arrays; every physics function broadcasts over
    them and differentiates through them.

    A scene's atmosphere holds one number, the extinction σ (``extinction_per_m``):
    an extinction sets it through its unit factor, a visibility through the scene's
    visibility model (the file's ``model``, else Kim's) at the scene's wavelength
    (:func:`lrfcal.scene.fields.visibility_to_si`), whichever form the file gave. A
    visibility is applied after the other keys, so a wavelength set in the same call
    is the one it uses. A scene without ``[atmosphere]`` has no σ to set (SceneError).
    """
    params = dict(scene.params)
    cfg = scene.config
    fields = {key: resolve_field(key) for key in values}
    visibility = None
    for key, val in values.items():
        field = fields[key]
        if field == "atmosphere.visibility_km":
            visibility = val
            continue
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
        if internal not in params:
            raise _absent(cfg, field)
        if field == "transmitter.wavelength_nm" and cfg.atmosphere == "visibility":
            if "atmosphere.visibility_km" not in fields.values():
                raise SceneError(
                    f"{cfg.source_path}: {field}: the extinction was derived from the "
                    "visibility at the file's wavelength; set visibility_km with it"
                )
        v = schema.to_si(field, val)
        if not hasattr(v, "dtype"):
            v = jnp.asarray(v)
        params[internal] = v
    if visibility is not None:
        field = "atmosphere.visibility_km"
        if "extinction_per_m" not in params:
            raise _absent(cfg, field)
        if "wavelength_m" not in params:
            raise SceneError(
                f"{cfg.source_path}: transmitter.wavelength_nm: needed for a visibility model"
            )
        model = cfg.visibility_model or schema.VISIBILITY_MODEL_DEFAULT
        params["extinction_per_m"] = schema.visibility_to_si(
            visibility, params["wavelength_m"], model
        )
    return Scene(params, cfg, scene.source)


def _absent(cfg: SceneConfig, field: str) -> SceneError:
    """The error for a field the scene does not have (its structure is fixed at load)."""
    if field.startswith("atmosphere.") and schema.field(field).si_key == "extinction_per_m":
        return SceneError(
            f"{cfg.source_path}: {field}: the scene has no [atmosphere] (vacuum); add one "
            "to the scene file to set an extinction or a visibility, e.g. [atmosphere] "
            "extinction_per_km = 0"
        )
    return SceneError(
        f"{cfg.source_path}: {field}: this scene has no such field "
        f"(effects: {', '.join(cfg.effects)})"
    )


# Fields that share an internal name but carry a unit tied to the scene's signal kind.
_SIGNAL_UNIT = {
    "transmitter.pulse_energy_J": "energy",
    "transmitter.peak_power_W": "power",
    "receiver.min_detectable_energy_J": "energy",
    "receiver.min_detectable_power_W": "power",
}


def validate_override(scene: Scene | None, key: str, value: float, where: str) -> None:
    """Range-check one numeric override (a CSV cell, a CLI flag) against the bounds and
    float64 limit the loader uses for the field (:mod:`lrfcal.scene.fields`).

    Args:
        scene: not consulted (the bounds depend on the field only); any Scene or None.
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
