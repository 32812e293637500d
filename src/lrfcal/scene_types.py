"""The Scene pytree, its static configuration and its error type.

Split from :mod:`lrfcal.scene` (which re-exports every name here) so that the field
table (:mod:`lrfcal.schema`) and the section parsers (:mod:`lrfcal.scene_parse`) can use
them without an import cycle.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp

from lrfcal.effects.atmosphere import (
    ExtinctionAtmosphere,
    Refraction,
    VisibilityAtmosphere,
    atmosphere_component,
    refraction_component,
)
from lrfcal.effects.beam import FlatTopBeam, GaussianBeam, beam_component
from lrfcal.effects.fading import GammaFading, LognormalFading, fading_component
from lrfcal.effects.orientation import SpecularHighlight, specular_component
from lrfcal.effects.target import Target, target_component
from lrfcal.errors import LrfcalError, LrfcalWarning

__all__ = ["Scene", "SceneConfig", "SceneError", "FlatTopOverlapWarning", "COMPOSITE_MEAN_COSINE"]

COMPOSITE_MEAN_COSINE = 2.0 / math.pi  # V, "Target Shape": uniform incidence on [0, π/2]


class SceneError(LrfcalError, ValueError):
    """A scene file or override is invalid. The message names the file and the key."""


class FlatTopOverlapWarning(LrfcalWarning):
    """A flat-top scene that does not name ``flat_top_overlap`` gets the exact overlap,
    whose F is up to 9.8 % below the capped V(14) form on V's tilted square (49 % on a
    2.3 m × 0.5 m target), so its R_max is shorter; the notice says so on load. Name the
    key to choose and silence it."""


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
    atmosphere: str | None = None  # None | "extinction" | "visibility"
    visibility_model: str | None = None  # kim | kruse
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
            :data:`lrfcal.schema.SCHEMA`). Leaves may be arrays; physics broadcasts over them.
        config: the static structure (:class:`SceneConfig`).
        beam, target, atmosphere, specular, refraction, fading: the effect
            components the config names, as small equinox Modules (None where absent)
            built on access from ``params``. Never stored: the leaves, the jit cache key and
            :func:`lrfcal.scene.with_params` stay those of ``params``.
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
        """The beam component (:mod:`lrfcal.effects.beam`), built from ``params`` and
        ``config``: its leaves are this scene's arrays, so it broadcasts and traces
        with them, and the Scene's pytree structure is unchanged."""
        return beam_component(self.params, self.config)

    @property
    def target(self) -> Target:
        """The target component (:mod:`lrfcal.effects.target`), built like :attr:`beam`."""
        return target_component(self.params, self.config)

    @property
    def atmosphere(self) -> ExtinctionAtmosphere | VisibilityAtmosphere | None:
        """The atmosphere component (:mod:`lrfcal.effects.atmosphere`); None if absent."""
        return atmosphere_component(self.params, self.config)

    @property
    def specular(self) -> SpecularHighlight | None:
        """The target's Phong highlight (:mod:`lrfcal.effects.orientation`); None if absent."""
        return specular_component(self.params, self.config)

    @property
    def refraction(self) -> Refraction | None:
        """The refractive-index bias of reported ranges; None if the scene has none."""
        return refraction_component(self.params, self.config)

    @property
    def fading(self) -> LognormalFading | GammaFading | None:
        """The signal fading law (:mod:`lrfcal.effects.fading`); None if absent."""
        return fading_component(self.params, self.config)

    def astype(self, dtype) -> Scene:
        """The same scene with every parameter cast to ``dtype`` (e.g. ``jnp.float32``)."""
        return Scene(
            {k: jnp.asarray(v, dtype) for k, v in self.params.items()}, self.config, self.source
        )

    def __getitem__(self, key: str):
        return self.params[key]
