"""Scene files: :func:`load_scene` reads a TOML file, :func:`parse_scene` checks it.

:func:`parse_scene` checks the top level, then runs one parser per table in file order:
``[transmitter]``, ``[receiver]``, ``[target]``, ``[atmosphere]``, ``[background]`` and
``[calibration]``. Each parser reads its table through a
:class:`~lrfcal.scene.check.Checker` (bounds, defaults and unit factors come from
:mod:`lrfcal.scene.fields`), writes the SI numbers into ``p`` (the future
``Scene.params``) and the structure into ``cfg`` (keyword arguments of
:class:`~lrfcal.scene.scene.SceneConfig`); later sections read what earlier ones wrote.
"""

from __future__ import annotations

import math
import sys
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from lrfcal.errors import FlatTopOverlapWarning, SceneError
from lrfcal.physics.atmosphere import condition_extinction_per_km
from lrfcal.physics.precision import warn_if_float32
from lrfcal.physics.refractive_index import air_group_index, air_refractive_index
from lrfcal.physics.transmitter import expanded_divergence, peak_power
from lrfcal.scene import fields as schema
from lrfcal.scene.check import NUMBER_TYPES, Checker, check_limit
from lrfcal.scene.scene import COMPOSITE_MEAN_COSINE, Scene, SceneConfig

__all__ = [
    "parse_transmitter",
    "parse_receiver",
    "parse_scene",
    "parse_target",
    "parse_atmosphere",
    "parse_background",
    "parse_calibration",
]


_TX = "transmitter"


_RX = "receiver"


_THRESHOLDS = ("min_detectable_power_W", "min_detectable_energy_J", "nei_photons", "nep_W")


def parse_transmitter(ck: Checker, doc: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """``[transmitter]``: signal, divergence (or laser divergence and expander),
    efficiency, wavelength, then the beam options (:func:`_beam_options`)."""
    tx = ck.table(doc, _TX)
    sig_key = ck.exactly_one(tx, _TX, ("pulse_energy_J", "peak_power_W"), "transmitter signal")
    signal = "energy" if sig_key == "pulse_energy_J" else "power"
    p["tx_signal"] = ck.si(tx, _TX, sig_key, required=True)
    tx_width_ns = ck.num(tx, _TX, "pulse_width_ns")
    if tx_width_ns is not None and signal != "energy":
        ck.fail("transmitter.pulse_width_ns", "derives the peak power from pulse_energy_J")
    beam = ck.choice(tx, _TX, "beam")
    div_key = "divergence_half_angle_mrad"
    if "laser_divergence_half_angle_mrad" in tx:
        if div_key in tx:
            ck.fail(
                "transmitter.laser_divergence_half_angle_mrad",
                "give divergence_half_angle_mrad or the laser's own divergence, not both",
            )
        div_key = "laser_divergence_half_angle_mrad"
    elif div_key not in tx:
        ck.fail(
            "transmitter.divergence_half_angle_mrad",
            "missing required key (or laser_divergence_half_angle_mrad with "
            "beam_expander_magnification)",
        )
    expander = ck.num(tx, _TX, "beam_expander_magnification")
    if (expander is None) != (div_key == "divergence_half_angle_mrad"):
        ck.fail(
            "transmitter.beam_expander_magnification",
            "give it with laser_divergence_half_angle_mrad (the laser's own divergence), "
            "or give divergence_half_angle_mrad alone",
        )
    p["divergence_rad"] = ck.si(tx, _TX, div_key, required=True)
    if expander is not None:
        p["divergence_rad"] = expanded_divergence(p["divergence_rad"], expander)
    p["eta_tx"] = ck.num(tx, _TX, "efficiency")
    wl = ck.si(tx, _TX, "wavelength_nm")
    if wl is not None:
        p["wavelength_m"] = wl
    cfg.update(signal=signal, beam=beam, beam_expander=expander, pulse_width_ns=tx_width_ns)
    _beam_options(ck, tx, p, cfg)


def _beam_options(ck: Checker, tx: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """Waist, pointing jitter and the flat-top options, each only for its beam."""
    beam = cfg["beam"]
    waist = ck.si(tx, _TX, "waist_radius_mm")
    jitter = ck.si(tx, _TX, "pointing_jitter_mrad")
    flat_top_cap = ck.boolean(tx, _TX, "flat_top_cap")
    # New scenes get the exact overlap; K(12)'s uncapped form is an analytic one.
    flat_top_overlap = ck.choice(
        tx, _TX, "flat_top_overlap", "capped" if not flat_top_cap else "exact"
    )
    if flat_top_overlap == "exact" and not flat_top_cap:
        ck.fail("transmitter.flat_top_cap", 'false needs flat_top_overlap = "capped" (K(12))')
    jitter_mode = ck.choice(tx, _TX, "pointing_jitter_mode")
    jitter_nodes = ck.integer(tx, _TX, "pointing_jitter_nodes")
    for k in ("pointing_jitter_mode", "pointing_jitter_nodes"):
        if k in tx and jitter is None:
            ck.fail(f"transmitter.{k}", "needs transmitter.pointing_jitter_mrad")
    if beam != "gaussian":
        for key, v in (("waist_radius_mm", waist), ("pointing_jitter_mrad", jitter)):
            if v is not None:
                ck.fail(f"transmitter.{key}", 'only defined for beam = "gaussian"')
    else:
        for k in ("flat_top_cap", "flat_top_overlap"):
            if k in tx:
                ck.fail(f"transmitter.{k}", 'only defined for beam = "flat_top"')
    if waist is not None:
        p["waist_m"] = waist
    if jitter is not None:
        p["jitter_rad"] = jitter
    cfg.update(
        flat_top_cap=flat_top_cap,
        flat_top_overlap=flat_top_overlap,
        jitter_mode=jitter_mode,
        jitter_nodes=jitter_nodes,
        waist=waist is not None,
        jitter=jitter is not None,
    )


def parse_receiver(ck: Checker, doc: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """``[receiver]``: aperture, efficiency, the threshold (:func:`_threshold`), then
    bandwidth, photocurrents and fading (:func:`_fading`)."""
    rx = ck.table(doc, _RX)
    p["aperture_m"] = ck.si(rx, _RX, "aperture_diameter_mm", required=True)
    p["eta_rx"] = ck.num(rx, _RX, "efficiency")
    _threshold(ck, rx, p, cfg)
    nf = p.get("threshold_factor")
    bw = ck.si(rx, _RX, "bandwidth_MHz")
    if bw is not None:
        p["bandwidth_Hz"] = bw
    resp = ck.num(rx, _RX, "responsivity_A_W")
    dark = ck.si(rx, _RX, "dark_current_nA")
    if resp is not None:
        p["responsivity_A_W"] = resp
    if dark is not None:
        if resp is None:
            ck.fail("receiver.dark_current_nA", "needs receiver.responsivity_A_W")
        p["dark_current_A"] = dark
    cfg.update(receiver_currents=resp is not None, dark_current=dark is not None)
    cfg.update(fading=None, fading_nodes=16, speckle_modes=1)
    if "fading" in rx:
        _fading(ck, rx, p, cfg)
        if nf is None:
            ck.fail("receiver.threshold_factor", "missing required key (fading needs N_f)")


def _threshold(ck: Checker, rx: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """Exactly one threshold (min signal, NEI or NEP) and the keys it needs."""
    signal = cfg["signal"]
    sig_key = "pulse_energy_J" if signal == "energy" else "peak_power_W"
    th_key = ck.exactly_one(rx, _RX, _THRESHOLDS, "threshold")
    nf = ck.num(rx, _RX, "threshold_factor")
    if cfg["pulse_width_ns"] is not None and th_key == "min_detectable_power_W":
        # K §3: a power threshold with a pulse energy and width -> peak power E/τ
        signal = "power"
        width_s = schema.to_si("transmitter.pulse_width_ns", cfg["pulse_width_ns"], math)
        p["tx_signal"] = peak_power(p["tx_signal"], width_s)
    width_required = False
    if th_key in ("min_detectable_power_W", "min_detectable_energy_J"):
        threshold = "min_signal"
        if (th_key == "min_detectable_power_W") != (signal == "power"):
            ck.fail(
                f"receiver.{th_key}", f"threshold unit does not match the transmitter's {sig_key}"
            )
        p["min_signal"] = ck.num(rx, _RX, th_key, required=True)
    elif th_key == "nei_photons":
        threshold = "nei"
        if signal != "energy":
            ck.fail("receiver.nei_photons", "an NEI threshold is an energy: use pulse_energy_J")
        p["nei_photons"] = ck.num(rx, _RX, "nei_photons", required=True)
        if nf is None:
            ck.fail("receiver.threshold_factor", "missing required key (with nei_photons)")
        if "wavelength_m" not in p:
            ck.fail("transmitter.wavelength_nm", "missing required key (with nei_photons)")
    else:
        threshold = "nep"
        p["nep_W"] = ck.num(rx, _RX, "nep_W", required=True)
        if nf is None:
            ck.fail("receiver.threshold_factor", "missing required key (with nep_W)")
        width_required = signal == "energy"
    tp = ck.si(rx, _RX, "pulse_width_ns", required=width_required)
    if tp is not None:
        p["pulse_width_s"] = tp
    if nf is not None:
        p["threshold_factor"] = nf
    cfg.update(signal=signal, threshold=threshold)


def _fading(ck: Checker, rx: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """``[receiver.fading]``: lognormal (scintillation index) or gamma (speckle modes)."""
    fsec = ck.table(rx, "receiver.fading")
    fading = ck.choice(fsec, "receiver.fading", "model")
    nodes = ck.integer(fsec, "receiver.fading", "nodes")
    speckle_modes = 1
    if fading == "lognormal":
        p["scintillation_index"] = ck.num(
            fsec, "receiver.fading", "scintillation_index", required=True
        )
    else:
        speckle_modes = ck.integer(fsec, "receiver.fading", "speckle_modes")
        if "speckle_modes" not in fsec:
            ck.fail("receiver.fading.speckle_modes", "missing required key")
    cfg.update(fading=fading, fading_nodes=nodes, speckle_modes=speckle_modes)


_TG = "target"


_AT = "atmosphere"


_BG = "background"


_WEATHER_KEYS = (
    "temperature_C",
    "pressure_kPa",
    "relative_humidity",
    "co2_ppm",
    "refractive_index_model",
    "refractive_index_kind",
)


_SHAPE_FIELDS = {
    "extended": (),
    "circle": ("radius_m",),
    "ellipse": ("semi_axes_m",),
    "rectangle": ("width_m", "height_m"),
}


def parse_scene(doc: Mapping, path: str = "<memory>", source: str = "") -> Scene:
    """Validate a parsed TOML document and build a :class:`Scene` (SI inside).

    Raises:
        SceneError: one line naming the file (``path``) and the offending key.
    """
    warn_if_float32()  # once per process, when JAX x64 is off (lrfcal.physics.precision)
    ck = Checker(path)
    allowed = schema.section_keys("")
    for k in doc:
        if k not in allowed:
            ck.fail(k, f"unknown key (allowed: {', '.join(sorted(allowed))})")
    name = doc.get("name", Path(path).stem)
    if not isinstance(name, str):
        ck.fail("name", "expected a string")
    cfg: dict[str, Any] = {"radiometry": ck.choice(doc, "", "radiometry")}
    p: dict[str, float] = {}
    for parse in (
        parse_transmitter,
        parse_receiver,
        parse_target,
        parse_atmosphere,
        parse_background,
        parse_calibration,
    ):
        parse(ck, doc, p, cfg)
    config = SceneConfig(name=name, source_path=str(path), **cfg)
    _announce_default_overlap(doc, config)
    return Scene({k: jnp.asarray(v) for k, v in p.items()}, config, source)


def _announce_default_overlap(doc: Mapping, config: SceneConfig) -> None:
    """FlatTopOverlapWarning for a flat-top scene that leaves ``flat_top_overlap`` to its
    default where the choice matters: a rectangle, an ellipse or a tilted circle (on an
    untilted circle, and on an extended target, both forms agree)."""
    if config.beam != "flat_top" or "flat_top_overlap" in doc.get("transmitter", {}):
        return
    if not config.flat_top_cap or config.shape == "extended":
        return  # flat_top_cap = false (K(12)) is the capped form, as it always was
    if config.shape == "circle" and not config.tilt_shrinks_target:
        return
    warnings.warn(
        f"{config.source_path}: flat-top scene without transmitter.flat_top_overlap: "
        'using the exact disc ∩ target overlap ("exact"); write flat_top_overlap = '
        '"capped" for V\'s min(1, A/πw²) (a longer R_max where the beam partly covers the '
        'target), or "exact" to keep this and silence the note',
        FlatTopOverlapWarning,
        stacklevel=3,
    )


def parse_target(ck: Checker, doc: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """``[target]``: shape and size (:func:`_shape`), reflectance, incidence
    (:func:`_incidence`), solid fraction and the specular highlight."""
    tg = ck.table(doc, _TG)
    _shape(ck, tg, p, cfg)
    p["reflectance"] = ck.num(tg, _TG, "reflectance", required=True)
    _incidence(ck, tg, p, cfg)
    tilt = ck.boolean(tg, _TG, "tilt_shrinks_target")
    shape = cfg["shape"]
    if cfg["jitter_mode"] == "random_offset" and shape == "circle" and tilt:
        # At normal incidence the tilt cannot shrink the circle: it stays a circle (a
        # cos φ set later, by a prior or an override, is then a reflection factor only,
        # as with tilt_shrinks_target = false). An explicit true asks for the ellipse.
        untilted = cfg["incidence"] != "composite" and p["cos_phi"] == 1.0
        if untilted and "tilt_shrinks_target" not in tg:
            tilt = False
    if cfg["jitter_mode"] == "random_offset" and not (
        shape == "rectangle" or (shape == "circle" and not tilt)
    ):
        ck.fail(
            "transmitter.pointing_jitter_mode",
            '"random_offset" needs a rectangle or an untilted circle (incidence 0, or '
            "tilt_shrinks_target = false)",
        )
    sf = ck.num(tg, _TG, "solid_fraction")
    if sf is not None:
        p["solid_fraction"] = sf
    specular = "specular" in tg
    if specular:
        spec = ck.table(tg, "target.specular")
        p["specular_reflectance"] = ck.num(spec, "target.specular", "reflectance", required=True)
        p["specular_exponent"] = ck.num(spec, "target.specular", "exponent", required=True)
    cfg.update(tilt_shrinks_target=tilt, solid_fraction=sf is not None, specular=specular)


def _shape(ck: Checker, tg: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """Shape, its size keys (only those of the shape) and the ellipse quadrature."""
    shape = ck.choice(tg, _TG, "shape")
    for s, fields in _SHAPE_FIELDS.items():
        for f in fields:
            if f in tg and s != shape:
                ck.fail(f"target.{f}", f"does not apply to shape = {shape!r}")
    if shape in ("circle", "rectangle"):
        for f in _SHAPE_FIELDS[shape]:
            p[f] = ck.num(tg, _TG, f, required=True)
    elif shape == "ellipse":
        ax = tg.get("semi_axes_m")
        if ax is None:
            ck.fail("target.semi_axes_m", "missing required key")
        if (
            not isinstance(ax, list)
            or len(ax) != 2
            or not all(isinstance(a, NUMBER_TYPES) and not isinstance(a, bool) for a in ax)
            or not all(0 < a <= sys.float_info.max for a in ax)  # no NaN, inf, 400-digit int
        ):
            ck.fail("target.semi_axes_m", f"expected two positive numbers [a, b], got {ax!r}")
        for a in ax:
            check_limit("target.semi_axes_m", float(a), ck.path)
        p["semi_a_m"], p["semi_b_m"] = float(ax[0]), float(ax[1])
    ellipse_method = ck.choice(tg, _TG, "ellipse_method")
    # numpy's Gauss-Hermite weights turn NaN from ~400 nodes
    ellipse_nodes = ck.integer(tg, _TG, "ellipse_nodes", " (round-off from 10)")
    for k in ("ellipse_method", "ellipse_nodes"):
        if k in tg and shape not in ("ellipse", "circle"):
            ck.fail(f"target.{k}", f"does not apply to shape = {shape!r}")
    cfg.update(shape=shape, ellipse_method=ellipse_method, ellipse_nodes=ellipse_nodes)


def _incidence(ck: Checker, tg: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """At most one of incidence_deg, cos_incidence, incidence = "composite" -> cos_phi."""
    inc_keys = [k for k in ("incidence_deg", "cos_incidence", "incidence") if k in tg]
    if len(inc_keys) > 1:
        ck.fail(
            f"target.{inc_keys[1]}",
            f"give one of incidence_deg, cos_incidence, incidence, got {' and '.join(inc_keys)}",
        )
    incidence = "angle"
    if not inc_keys:
        p["cos_phi"] = 1.0
    elif inc_keys[0] == "incidence_deg":
        p["cos_phi"] = ck.si(tg, _TG, "incidence_deg")
    elif inc_keys[0] == "cos_incidence":
        incidence = "cosine"
        p["cos_phi"] = ck.num(tg, _TG, "cos_incidence")
    else:
        incidence = ck.choice(tg, _TG, "incidence")
        p["cos_phi"] = COMPOSITE_MEAN_COSINE
    cfg["incidence"] = incidence


def parse_atmosphere(ck: Checker, doc: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """``[atmosphere]`` (optional: vacuum without it): exactly one of an extinction, a
    visibility (with its model) or a Voxtel condition, each turned into the one SI
    extinction ``extinction_per_m`` here, then refraction (:func:`_refraction`)."""
    cfg.update(atmosphere=None, visibility_model=None, condition=None)
    cfg.update(
        refraction=False,
        refractive_index_model=None,
        refractive_index_kind=None,
        weather_indices=None,
    )
    if _AT not in doc:
        return
    at = ck.table(doc, _AT)
    keys = ("extinction_per_km", "visibility_km", "condition")
    a_key = ck.exactly_one(at, _AT, keys, "extinction")
    if a_key == "extinction_per_km":
        cfg["atmosphere"] = "extinction"
        p["extinction_per_m"] = ck.si(at, _AT, a_key, required=True)
    elif a_key == "visibility_km":
        cfg["atmosphere"] = "visibility"
        visibility_km = ck.num(at, _AT, a_key, required=True)
        cfg["visibility_model"] = ck.choice(at, _AT, "model")
        if "wavelength_m" not in p:
            ck.fail(
                "transmitter.wavelength_nm",
                "missing required key (visibility models are wavelength dependent)",
            )
        p["extinction_per_m"] = schema.visibility_to_si(
            visibility_km, p["wavelength_m"], cfg["visibility_model"]
        )
    else:
        cfg["atmosphere"] = "extinction"
        if not isinstance(at["condition"], str):
            ck.fail("atmosphere.condition", "expected a string")
        try:
            cfg["condition"], ext = condition_extinction_per_km(at["condition"])
        except KeyError as e:
            ck.fail("atmosphere.condition", str(e.args[0]))
        p["extinction_per_m"] = schema.to_si("atmosphere.extinction_per_km", ext, math)
    if "model" in at and a_key != "visibility_km":
        ck.fail("atmosphere.model", "only applies with visibility_km")
    _refraction(ck, at, p, cfg)


def _refraction(ck: Checker, at: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """A refractive index, given or from the weather (Ciddor/Edlén), and the assumed one.

    The weather gives the group index n_g by default (``refractive_index_kind``): the
    LRF times a pulse, whose envelope travels at c/n_g; ``"phase"`` gives V's phase
    index. A given ``refractive_index`` is used as written.
    """
    n = ck.num(at, _AT, "refractive_index")
    weather = [k for k in _WEATHER_KEYS if k in at]
    if weather:
        if n is not None:
            ck.fail(
                f"atmosphere.{weather[0]}",
                "give either refractive_index or the weather (temperature_C, "
                "pressure_kPa, relative_humidity), not both",
            )
        for k in _WEATHER_KEYS[:3]:
            if k not in at:
                ck.fail(f"atmosphere.{k}", f"missing required key (with {weather[0]})")
        if "wavelength_m" not in p:
            ck.fail("transmitter.wavelength_nm", "missing required key (n(λ) of air)")
        model = ck.choice(at, _AT, "refractive_index_model")
        kind = ck.choice(at, _AT, "refractive_index_kind")
        t_c = ck.si(at, _AT, "temperature_C")
        p_pa = ck.si(at, _AT, "pressure_kPa")
        rh = ck.si(at, _AT, "relative_humidity")  # a fraction
        co2 = ck.si(at, _AT, "co2_ppm")
        args = (p["wavelength_m"], t_c, p_pa, rh, co2)
        phase = float(air_refractive_index(*args, model=model))
        group = float(air_group_index(*args, model=model))
        n = group if kind == "group" else phase
        cfg.update(
            refractive_index_model=model, refractive_index_kind=kind, weather_indices=(phase, group)
        )
    if n is not None:
        cfg["refraction"] = True
        p["refractive_index"] = n
        p["assumed_refractive_index"] = ck.num(at, _AT, "assumed_refractive_index")
    elif "assumed_refractive_index" in at:
        ck.fail("atmosphere.assumed_refractive_index", "needs atmosphere.refractive_index")


def parse_background(ck: Checker, doc: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """``[background]`` (optional): the solar background, V(25)."""
    cfg["background"] = _BG in doc
    if not cfg["background"]:
        return
    bg = ck.table(doc, _BG)
    if cfg["threshold"] == "min_signal":
        ck.fail(
            "background",
            "a solar background raises the noise floor, so the receiver "
            "needs nei_photons or nep_W (not a fixed minimum signal)",
        )
    if "wavelength_m" not in p:
        ck.fail("transmitter.wavelength_nm", "missing required key (background photons)")
    for key in ("spectral_irradiance_W_m2_nm", "filter_bandwidth_nm", "field_of_view_mrad"):
        p[schema.field(f"background.{key}").si_key] = ck.si(bg, _BG, key, required=True)
    p["bg_reflectance"] = ck.num(bg, _BG, "reflectance", required=True)
    tint = ck.si(bg, _BG, "integration_time_ns")
    if tint is None:
        if "pulse_width_s" not in p:
            ck.fail(
                "background.integration_time_ns",
                "missing (and no receiver.pulse_width_ns to default to)",
            )
        tint = p["pulse_width_s"]
    p["bg_integration_s"] = tint
    if cfg["threshold"] == "nep" and "pulse_width_s" not in p:
        ck.fail("receiver.pulse_width_ns", "needed to turn NEP into photons for background")
    p["bg_excess_noise"] = ck.num(bg, _BG, "excess_noise_factor")


def parse_calibration(ck: Checker, doc: Mapping, p: dict, cfg: dict[str, Any]) -> None:
    """``[calibration]`` (optional): the operational coefficient C (default 1)."""
    cal = ck.table(doc, "calibration", required=False)
    p["C"] = ck.num(cal, "calibration", "operational_coefficient")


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
