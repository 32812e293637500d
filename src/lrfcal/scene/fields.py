"""The one field table of scene files: every key, its SI name, unit factor and bounds.

:data:`SCHEMA` lists every key a scene file may hold (DESIGN.md, "Scene files (TOML)")
as a :class:`Field`. Everything else is derived from it, so no unit factor or range is
written twice:

* loading and validation (:mod:`lrfcal.scene.parse` asks :func:`field` for the bounds,
  default and choices of each key, and the error names the key and the bounds);
* :func:`lrfcal.scene.scene.with_params` names: :data:`FIELDS` (file key -> SI key, factor),
  :data:`PARAM_ALIASES` (mission names) and :data:`SHORT_NAMES` (observation columns);
* per-row observation overrides (:func:`lrfcal.scene.scene.validate_override` uses the same
  bounds as the loader);
* prior support (:func:`support` of a mission name);
* SI <-> file conversions in both directions (:func:`to_si`, :func:`to_file`);
* the README's scene reference (tests/scene/test_schema.py checks it against this table);
* a JSON Schema of scene files for editors (:func:`json_schema`, ``lrfcal schema``).

A file value ``v`` becomes the SI value ``v * factor``; ``factor`` is the only place a
unit factor such as 1e-3 (mrad -> rad) appears.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp

from lrfcal.physics.atmosphere import VISIBILITY_MODELS, extinction_from_visibility
from lrfcal.physics.refractive_index import REFRACTIVE_INDEX_KINDS, REFRACTIVE_INDEX_MODELS

__all__ = [
    "field_units",
    "Bounds",
    "Field",
    "SCHEMA",
    "FIELDS",
    "OVERRIDABLE",
    "PARAM_ALIASES",
    "PARAMETER_FIELDS",
    "fields_setting",
    "SHORT_NAMES",
    "LIMITS",
    "RANGE_UNITS",
    "RANGE_BOUNDS",
    "SECTIONS",
    "field",
    "section_keys",
    "support",
    "to_si",
    "to_file",
    "visibility_to_si",
    "VISIBILITY_MODEL_DEFAULT",
    "factor",
    "json_schema",
    "JSON_SCHEMA_DIALECT",
]

INF = math.inf


@dataclasses.dataclass(frozen=True)
class Bounds:
    """An interval of allowed values, in file units.

    Attributes:
        lo, hi: the ends (``-inf``/``inf``: unbounded).
        lo_open, hi_open: whether the end itself is excluded.
    """

    lo: float = -INF
    hi: float = INF
    lo_open: bool = False
    hi_open: bool = False

    def __contains__(self, v: float) -> bool:
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below

    def text(self) -> str:
        """The interval as ``[0, 1]``, ``(0, inf)``, ..."""
        lo = "-inf" if self.lo == -INF else f"{self.lo:g}"
        hi = "inf" if self.hi == INF else f"{self.hi:g}"
        return f"{'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"


POSITIVE = Bounds(0.0, INF, lo_open=True)
NON_NEGATIVE = Bounds(0.0)
FRACTION = Bounds(0.0, 1.0)  # [0, 1]
EFFICIENCY = Bounds(0.0, 1.0, lo_open=True)  # (0, 1]
INDEX = Bounds(1.0)  # refractive index [1, inf)


@dataclasses.dataclass(frozen=True)
class Field:
    """One key of a scene file.

    Attributes:
        file_key: dotted name in the file, ``"transmitter.divergence_half_angle_mrad"``.
        si_key: key of :attr:`lrfcal.scene.scene.Scene.params` it fills (SI units), or None
            for a structural key (a choice, a flag, a node count, a static number).
        factor: file value times ``factor`` is the SI value; None for a conversion that
            is not a factor (``incidence_deg`` -> ``cos_phi``; ``visibility_km`` ->
            ``extinction_per_m`` through the visibility model, :func:`visibility_to_si`).
        bounds: allowed file values (numbers and integers), or None.
        default: the value when the key is absent (None: no default).
        doc: unit and meaning, one line.
        kind: ``number`` | ``integer`` | ``choice`` | ``bool`` | ``str`` | ``table`` |
            ``pair`` (two numbers).
        choices: allowed strings for a ``choice``.
        aliases: mission names (DESIGN.md, Priors) that mean this field.
        sets: the calibrated parameter (mission name, :data:`lrfcal.scene.parameters.
            PARAMETERS`) the field sets, also where it is not that parameter's alias
            (``visibility_km`` sets ``alpha_per_km``); None for any other field.
        limit: ``(value, text)``: the float64 limit in file units, or None.
        in_file: False for names accepted only by ``with_params`` and overrides.
    """

    file_key: str
    si_key: str | None = None
    factor: float | None = 1.0
    bounds: Bounds | None = None
    default: Any = None
    doc: str = ""
    kind: str = "number"
    choices: tuple[str, ...] = ()
    aliases: tuple[str, ...] = ()
    sets: str | None = None
    limit: tuple[float, str] | None = None
    in_file: bool = True

    @property
    def section(self) -> str:
        """The table holding the key (``""`` at top level)."""
        return self.file_key.rpartition(".")[0]

    @property
    def key(self) -> str:
        """The key inside its table."""
        return self.file_key.rpartition(".")[2]

    @property
    def parameter(self) -> str | None:
        """The calibrated parameter this field sets (its alias, or ``sets``), or None."""
        return self.sets or (self.aliases[0] if self.aliases else None)

    @property
    def overridable(self) -> bool:
        """Whether ``with_params`` and observation columns may set it."""
        return self.si_key is not None and self.kind == "number"


#: Upper bounds where float64 physics stops being finite. The model forms
#: squares of lengths (D², w², r², a·b, (θR)²) next to factors of up to ~1e4, so a length
#: must stay well below sqrt(DBL_MAX) = 1.34e154 m: bisection on the bundled scenes found
#: NaN R_max above 5.6e150 m (circle radius) and 4.8e150 m (ellipse semi-axes), hence
#: 1e150 m for every length (tests/scene/test_scene_limits.py). A half-angle (divergence,
#: jitter 1σ) is below 90°: beyond, tan and the footprint lose meaning (NaN above ~1e7 mrad).
MAX_LENGTH_M = 1e150
#: Most fading quadrature nodes: numpy's Gauss-Hermite and scipy's generalised
#: Gauss-Laguerre rules stay finite (weights summing to 1) to 360 nodes and turn NaN by
#: 400 (tests/test_bounds.py); 256 keeps a margin. Memory: a P_d evaluation holds
#: elements × nodes float64, e.g. 4000 draws × 200 ranges × 256 nodes × 8 B = 1.6 GB.
MAX_FADING_NODES = 256
_MM = 1e-3  # mm -> m, mrad -> rad
_NANO = 1e-9  # nm -> m, ns -> s, nA -> A
_LEN_M = (MAX_LENGTH_M, "1e150 m")
_LEN_MM = (MAX_LENGTH_M * 1e3, "1e150 m")  # in mm
_HALF_ANGLE_MRAD = (1e3 * math.pi / 2, "90°")  # π/2 rad in mrad


def _num(key, si_key, factor, bounds, doc, default=None, **kw) -> Field:
    return Field(key, si_key, factor, bounds, default, doc, **kw)


def _choice(key, choices, default, doc) -> Field:
    return Field(key, None, None, None, default, doc, kind="choice", choices=tuple(choices))


def _int(key, bounds, default, doc) -> Field:
    return Field(key, None, None, bounds, default, doc, kind="integer")


def _other(key, kind, doc, default=None) -> Field:
    return Field(key, None, None, None, default, doc, kind=kind)


_N, _C, _I, _O = _num, _choice, _int, _other
_POS, _NNEG, _FRAC, _EFF, _IDX = POSITIVE, NON_NEGATIVE, FRACTION, EFFICIENCY, INDEX
_TABLES = ("transmitter", "receiver", "target", "atmosphere", "background", "calibration")
_SHAPES = ("extended", "circle", "ellipse", "rectangle")

# fmt: off
SCHEMA: tuple[Field, ...] = (
    # --- top level -------------------------------------------------------------------
    _O("name", "str", "scene name (default: the file's stem)"),
    _O("description", "str", "free text"),
    _O("source", "str", "free text: where the numbers come from"),
    _C("radiometry", ("lambertian", "hemispherical"), "lambertian", "D²/4R² or D²/8R² (K)"),
    *(_O(s, "table", f"[{s}] table") for s in _TABLES),
    _O("priors", "table", "[priors] table (lrfcal.inference.priors)"),
    # --- transmitter -----------------------------------------------------------------
    _N("transmitter.pulse_energy_J", "tx_signal", 1.0, _POS, "pulse energy [J]"),
    _N("transmitter.peak_power_W", "tx_signal", 1.0, _POS, "peak power [W]"),
    _C("transmitter.beam", ("gaussian", "flat_top"), "gaussian", "beam profile"),
    _N("transmitter.divergence_half_angle_mrad", "divergence_rad", _MM, _POS,
       "1/e² half-angle (gaussian) or cone half-angle (flat_top) [mrad]",
       limit=_HALF_ANGLE_MRAD),
    _N("transmitter.laser_divergence_half_angle_mrad", None, _MM, _POS,
       "the laser's own half-angle, before the beam expander [mrad]"),
    _N("transmitter.beam_expander_magnification", None, 1.0, _POS,
       "beam expander magnification M: divergence = laser divergence / M [1]"),
    _N("transmitter.pulse_width_ns", None, _NANO, _POS,
       "pulse width: peak power E/τ from pulse_energy_J [ns]"),
    _N("transmitter.efficiency", "eta_tx", 1.0, _EFF, "transmit efficiency [1]", 1.0),
    _N("transmitter.wavelength_nm", "wavelength_m", _NANO, _POS, "wavelength [nm]"),
    _N("transmitter.waist_radius_mm", "waist_m", _MM, _NNEG, "beam waist radius w0 [mm]",
       limit=_LEN_MM),
    _N("transmitter.pointing_jitter_mrad", "jitter_rad", _MM, _NNEG,
       "pointing jitter, 1σ per axis [mrad]", limit=_HALF_ANGLE_MRAD),
    _C("transmitter.pointing_jitter_mode", ("widen", "random_offset"), "widen",
       "widen the beam, or average P_d over a random offset"),
    _I("transmitter.pointing_jitter_nodes", Bounds(2, 256), 16,
       "random_offset: Gauss-Legendre nodes per panel and axis [1]"),
    _O("transmitter.flat_top_cap", "bool", "false: K(12), uncapped", True),
    _C("transmitter.flat_top_overlap", ("exact", "capped"), "exact",
       "flat-top overlap: disc ∩ target area, or min(1, A/πw²)"),
    # --- receiver --------------------------------------------------------------------
    _N("receiver.aperture_diameter_mm", "aperture_m", _MM, _POS,
       "receiver aperture diameter [mm]", limit=_LEN_MM),
    _N("receiver.efficiency", "eta_rx", 1.0, _EFF, "receive efficiency [1]", 1.0),
    _N("receiver.min_detectable_power_W", "min_signal", 1.0, _POS, "threshold [W]"),
    _N("receiver.min_detectable_energy_J", "min_signal", 1.0, _POS, "threshold [J]"),
    _N("receiver.nei_photons", "nei_photons", 1.0, _POS, "noise-equivalent input [photons]"),
    _N("receiver.nep_W", "nep_W", 1.0, _POS, "noise-equivalent power [W]"),
    _N("receiver.pulse_width_ns", "pulse_width_s", _NANO, _POS, "pulse width [ns]"),
    _N("receiver.threshold_factor", "threshold_factor", 1.0, _POS, "threshold factor N_f [1]"),
    _N("receiver.bandwidth_MHz", "bandwidth_Hz", 1e6, _POS, "bandwidth (false alarms) [MHz]"),
    _N("receiver.responsivity_A_W", "responsivity_A_W", 1.0, _POS, "responsivity [A/W]"),
    _N("receiver.dark_current_nA", "dark_current_A", _NANO, _NNEG, "dark current [nA]"),
    _O("receiver.fading", "table", "[receiver.fading] table: signal fading for P_d"),
    _C("receiver.fading.model", ("lognormal", "gamma"), None, "fading distribution"),
    _N("receiver.fading.scintillation_index", "scintillation_index", 1.0, _POS,
       "lognormal fading: scintillation index [1]"),
    _I("receiver.fading.speckle_modes", Bounds(1), None, "gamma fading: speckle modes M [1]"),
    _I("receiver.fading.nodes", Bounds(2, MAX_FADING_NODES), 16, "fading quadrature nodes [1]"),
    # --- target ----------------------------------------------------------------------
    _C("target.shape", _SHAPES, "extended", "target shape"),
    _N("target.radius_m", "radius_m", 1.0, _POS, "circle radius [m]", limit=_LEN_M),
    Field("target.semi_axes_m", None, 1.0, _POS, None, "ellipse semi-axes [a, b] [m]",
          kind="pair", limit=_LEN_M),
    _N("target.semi_axis_a_m", "semi_a_m", 1.0, _POS, "ellipse first semi-axis [m]",
       limit=_LEN_M, in_file=False),
    _N("target.semi_axis_b_m", "semi_b_m", 1.0, _POS, "ellipse second semi-axis [m]",
       limit=_LEN_M, in_file=False),
    _N("target.width_m", "width_m", 1.0, _POS, "rectangle width [m]", limit=_LEN_M),
    _N("target.height_m", "height_m", 1.0, _POS, "rectangle height [m]", limit=_LEN_M),
    _N("target.reflectance", "reflectance", 1.0, _FRAC, "diffuse reflectance ρ [1]",
       aliases=("rho",)),
    _N("target.incidence_deg", "cos_phi", None, Bounds(0.0, 90.0, hi_open=True),
       "incidence angle φ [deg]", sets="cos_phi"),
    _N("target.cos_incidence", "cos_phi", 1.0, _EFF, "incidence cosine cos φ [1]",
       aliases=("cos_phi",)),
    _C("target.incidence", ("composite",), None, "composite: mean cosine 2/π"),
    _O("target.tilt_shrinks_target", "bool", "the tilt foreshortens the target", True),
    _N("target.solid_fraction", "solid_fraction", 1.0, _EFF, "solid fraction [1]"),
    _O("target.specular", "table", "[target.specular] table: Phong highlight V(23)"),
    _N("target.specular.reflectance", "specular_reflectance", 1.0, _FRAC,
       "specular reflectance ρ_sh [1]"),
    _N("target.specular.exponent", "specular_exponent", 1.0, _POS, "Phong exponent γ [1]"),
    _C("target.ellipse_method", ("quadrature", "equal_area"), "quadrature", "ellipse method"),
    _I("target.ellipse_nodes", Bounds(1, 128), 16, "ellipse quadrature nodes n [1]"),
    # --- atmosphere ------------------------------------------------------------------
    _N("atmosphere.extinction_per_km", "extinction_per_m", _MM, _NNEG,
       "extinction coefficient α [1/km]", aliases=("alpha_per_km",)),
    _N("atmosphere.visibility_km", "extinction_per_m", None, _POS, "visibility [km]",
       sets="alpha_per_km"),
    _C("atmosphere.model", VISIBILITY_MODELS, "kim", "visibility model"),
    _O("atmosphere.condition", "str", "Voxtel Table 2 condition name"),
    _N("atmosphere.refractive_index", "refractive_index", 1.0, _IDX, "index of air n [1]"),
    _N("atmosphere.assumed_refractive_index", "assumed_refractive_index", 1.0, _IDX,
       "refractive index the LRF assumes [1]", 1.0),
    _N("atmosphere.temperature_C", None, 1.0, Bounds(-40.0, 100.0), "temperature [°C]"),
    _N("atmosphere.pressure_kPa", None, 1e3, Bounds(10.0, 140.0), "air pressure [kPa]"),
    _N("atmosphere.relative_humidity", None, 1.0, _FRAC, "relative humidity [1]"),
    _N("atmosphere.co2_ppm", None, 1.0, Bounds(0.0, 2000.0), "CO2 fraction [ppm]", 450.0),
    _C("atmosphere.refractive_index_model", REFRACTIVE_INDEX_MODELS, "ciddor",
       "n(λ) of air from the weather"),
    _C("atmosphere.refractive_index_kind", REFRACTIVE_INDEX_KINDS, "group",
       "index from the weather: group (a pulse's time of flight) or phase (V, NIST)"),
    # --- background ------------------------------------------------------------------
    _N("background.spectral_irradiance_W_m2_nm", "bg_irradiance_W_m2_nm", 1.0, _NNEG,
       "solar spectral irradiance [W/m²/nm]"),
    _N("background.filter_bandwidth_nm", "bg_bandwidth_nm", 1.0, _POS,
       "optical filter bandwidth [nm]"),
    _N("background.field_of_view_mrad", "bg_fov_rad", _MM, _POS, "field of view [mrad]"),
    _N("background.reflectance", "bg_reflectance", 1.0, _FRAC, "scene reflectance [1]"),
    _N("background.integration_time_ns", "bg_integration_s", _NANO, _POS,
       "integration time (default: receiver.pulse_width_ns) [ns]"),
    _N("background.excess_noise_factor", "bg_excess_noise", 1.0, Bounds(1.0),
       "excess noise factor F [1]", 1.0),
    # --- calibration -----------------------------------------------------------------
    _N("calibration.operational_coefficient", "C", 1.0, _POS,
       "operational coefficient C, K(25) [1]", 1.0, aliases=("C",)),
)
# fmt: on

#: Observation range columns (``max_range_m``, ``range_lo_km``, ...): unit suffix ->
#: factor to metres.
RANGE_UNITS: dict[str, float] = {"m": 1.0, "km": 1e3}
#: Allowed observed ranges [m] (every range column, after its unit factor): a range is a
#: length, so it has the bound of every length, :data:`MAX_LENGTH_M` (the model squares
#: it). Zero and negative ranges are not ranges.
RANGE_BOUNDS = Bounds(0.0, MAX_LENGTH_M, lo_open=True)

_BY_KEY: dict[str, Field] = {f.file_key: f for f in SCHEMA}

#: File key -> (SI key, factor to SI) of every field ``with_params`` sets by a factor.
FIELDS: dict[str, tuple[str, float]] = {
    f.file_key: (f.si_key, f.factor) for f in SCHEMA if f.overridable and f.factor is not None
}

#: Every file key ``with_params`` and observation columns may set: the factor fields of
#: :data:`FIELDS` and the converted ones (``incidence_deg``, ``visibility_km``).
OVERRIDABLE: tuple[str, ...] = tuple(f.file_key for f in SCHEMA if f.overridable)

#: Mission parameter names -> dotted file names (DESIGN.md, Priors).
PARAM_ALIASES: dict[str, str] = {a: f.file_key for f in SCHEMA for a in f.aliases}

#: Which fields set which calibrated parameter: dotted file key -> mission name, for
#: every field that sets one (an observation column of it fixes the parameter, a
#: forecast override replaces its draws). The one table of it; the others derive.
PARAMETER_FIELDS: dict[str, str] = {
    f.file_key: f.parameter for f in SCHEMA if f.overridable and f.parameter
}


def fields_setting(name: str) -> tuple[str, ...]:
    """The dotted file keys that set the calibrated parameter ``name`` (mission name),
    in schema order: ``alpha_per_km`` -> extinction_per_km, visibility_km."""
    return tuple(k for k, v in PARAMETER_FIELDS.items() if v == name)


def _short_names() -> dict[str, str]:
    keys = list(OVERRIDABLE)
    last = [k.rsplit(".", 1)[-1] for k in keys]
    return {s: k for s, k in zip(last, keys, strict=True) if last.count(s) == 1}


#: Short names accepted for overrides (observation columns, CLI flags); a short name
#: two fields share (``efficiency``, ``reflectance``) is only accepted dotted.
SHORT_NAMES: dict[str, str] = _short_names()

#: Float64 limits (file units, text) by dotted key.
LIMITS: dict[str, tuple[float, str]] = {f.file_key: f.limit for f in SCHEMA if f.limit}

#: Tables a scene file may hold, with the keys each allows (``""``: top level).
SECTIONS: dict[str, frozenset[str]] = {}
for _f in SCHEMA:
    if _f.in_file:
        SECTIONS[_f.section] = SECTIONS.get(_f.section, frozenset()) | {_f.key}
del _f


def field(key: str) -> Field:
    """The :class:`Field` of a dotted file key (KeyError if there is none)."""
    return _BY_KEY[key]


def section_keys(section: str) -> frozenset[str]:
    """The keys a table allows (``""``: top level; empty for an unknown table)."""
    return SECTIONS.get(section, frozenset())


def factor(key: str) -> float:
    """The factor that turns the file value of ``key`` into SI."""
    f = _BY_KEY[key].factor
    if f is None:
        raise KeyError(f"{key} is not converted by a factor")
    return f


def support(name: str) -> tuple[float, float]:
    """``(low, high)`` of a mission parameter (``C``, ``rho``, ``alpha_per_km``,
    ``cos_phi``) in file units: the bounds of the field it names."""
    b = _BY_KEY[PARAM_ALIASES[name]].bounds
    return b.lo, b.hi


_VISIBILITY = "atmosphere.visibility_km"

#: The visibility model of a scene whose file names none (an extinction or a condition
#: scene given a visibility by ``with_params``): the schema's default.
VISIBILITY_MODEL_DEFAULT: str = _BY_KEY["atmosphere.model"].default


def _not_a_factor(key: str) -> ValueError:
    return ValueError(f"{key} needs the wavelength and the visibility model: use visibility_to_si")


def to_si(key: str, value, xp=jnp):
    """File value of ``key`` -> SI value.

    ``xp`` is the array module of the non-linear conversions (``jnp``, ``np``, or
    ``math`` for a Python float); a factor conversion is one multiplication, skipped
    for a factor of 1 (nothing is added to a traced graph). A visibility needs the
    scene's wavelength and model: :func:`visibility_to_si`.
    """
    f = _BY_KEY[key]
    if key == _VISIBILITY:
        raise _not_a_factor(key)
    if f.factor is None:  # target.incidence_deg -> cos_phi
        return xp.cos(xp.radians(value))
    return value * f.factor if f.factor != 1.0 else value


def to_file(key: str, value, xp=jnp):
    """SI value -> file value of ``key`` (the inverse of :func:`to_si`; ``xp``: ``jnp``
    or ``np``). A visibility is not recovered from an extinction (ValueError)."""
    f = _BY_KEY[key]
    if key == _VISIBILITY:
        raise _not_a_factor(key)
    if f.factor is None:
        return xp.degrees(xp.arccos(value))
    return value / f.factor if f.factor != 1.0 else value


def visibility_to_si(visibility_km, wavelength_m, model: str):
    """``atmosphere.visibility_km`` (file units) -> ``extinction_per_m`` [m^-1]: the
    visibility model's σ [1/km] (:func:`lrfcal.physics.atmosphere.
    extinction_from_visibility`, jnp: it broadcasts and differentiates), converted as
    ``atmosphere.extinction_per_km`` is."""
    per_km = extinction_from_visibility(visibility_km, wavelength_m, model)
    return to_si("atmosphere.extinction_per_km", per_km)


#: The JSON Schema dialect of :func:`json_schema`.
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

#: Field kind -> JSON Schema type (``pair``: an array of two numbers).
_JSON_TYPES = {
    "number": "number",
    "integer": "integer",
    "choice": "string",
    "str": "string",
    "bool": "boolean",
    "table": "object",
    "pair": "array",
}


def _json_bounds(f: Field) -> dict[str, float]:
    """``minimum``/``exclusiveMinimum`` and ``maximum``/``exclusiveMaximum`` of a number:
    its bounds, the float64 limit as an inclusive upper end (:data:`LIMITS`, checked as
    ``v > limit``) where it is below the upper bound; an infinite end is left out."""
    out: dict[str, float] = {}
    b = f.bounds or Bounds()
    hi, hi_open = b.hi, b.hi_open
    if f.limit is not None and f.limit[0] < hi:
        hi, hi_open = f.limit[0], False
    if b.lo != -INF:
        out["exclusiveMinimum" if b.lo_open else "minimum"] = b.lo
    if hi != INF:
        out["exclusiveMaximum" if hi_open else "maximum"] = hi
    return out


def _json_field(f: Field) -> dict[str, Any]:
    """The JSON Schema of one field (a table's keys are added by :func:`json_schema`)."""
    node: dict[str, Any] = {"type": _JSON_TYPES[f.kind], "description": f.doc}
    if f.kind in ("number", "integer"):
        node.update(_json_bounds(f))
    elif f.kind == "pair":
        item = {"type": "number", **_json_bounds(f)}
        node.update(items=item, minItems=2, maxItems=2)
    if f.choices:
        node["enum"] = list(f.choices)
    if f.default is not None:
        node["default"] = f.default
    return node


def json_schema() -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) of scene files, for an editor to check a TOML file.

    Derived from :data:`SCHEMA`: each table (:data:`SECTIONS`) is an object whose keys are
    its fields, with no other key allowed (``additionalProperties: false``, as the loader
    refuses an unknown key); each field has its JSON type, bounds (with the float64
    limit), choices (``enum``), meaning with its unit (``description``) and default. A
    table the field table does not describe (``[priors]``, read by
    :mod:`lrfcal.inference.priors`) is any object. Names accepted only by ``with_params``
    (``in_file=False``) are not file keys and are left out.

    A file the loader accepts passes the schema; one the schema accepts may still be
    refused by :func:`lrfcal.scene.parse.load_scene`: the rules between keys (exactly one
    threshold, keys that apply to one shape or beam, required keys) are not in the field
    table, so not in the schema, nor are a Voxtel condition's name, a NaN or an infinity
    for a number without an upper bound (TOML has both), or an integer key written
    ``16.0`` (which JSON Schema counts as an integer).
    """
    root: dict[str, Any] = {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": "lrfcal scene file",
        "description": (
            "Keys, types, bounds and choices of an lrfcal scene file (TOML). Rules between "
            "keys (exactly one threshold, keys of one shape or beam, required keys) are "
            "checked when lrfcal loads the file."
        ),
        "type": "object",
    }
    nodes: dict[str, dict[str, Any]] = {"": root}
    for f in SCHEMA:
        if f.in_file:
            nodes[f.file_key] = _json_field(f)
    for f in SCHEMA:
        if f.in_file:
            parent = nodes[f.section]
            parent.setdefault("properties", {})[f.key] = nodes[f.file_key]
    for section in SECTIONS:
        nodes[section]["additionalProperties"] = False
    return root


#: A scene field's unit as its doc writes it (``[...]``) -> UDUNITS.
_UDUNITS = {
    "1/km": "km-1",
    "deg": "degree",
    "°C": "degC",
    "W/m²/nm": "W m-2 nm-1",
    "ppm": "1e-6",
    "photons": "1",
}


def field_units(key: str) -> tuple[str | None, str]:
    """(CF units in UDUNITS spelling or None, long_name) of a dotted scene field, in
    file units (the unit its name and doc carry: ``atmosphere.visibility_km`` -> km)."""
    f = field(key)
    doc, unit = f.doc, None
    if doc.endswith("]") and "[" in doc:
        doc, _, unit = doc[:-1].rpartition("[")
        unit = _UDUNITS.get(unit.strip(), unit.strip())
    return unit, f"{key}: {doc.strip()}"
