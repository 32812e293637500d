"""Section parsers of the instrument: ``[transmitter]`` and ``[receiver]``.

Each parser reads one table of a scene file through a :class:`~lrfcal.scene_check.Checker`
(bounds, defaults and unit factors come from :mod:`lrfcal.schema`), writes the SI numbers
into ``p`` (the future ``Scene.params``) and the structure into ``cfg`` (keyword
arguments of :class:`~lrfcal.scene_types.SceneConfig`). :func:`lrfcal.scene_parse.parse_scene`
calls them in file order; later sections read what earlier ones wrote.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from lrfcal import schema
from lrfcal.effects.transmitter import expanded_divergence, peak_power
from lrfcal.scene_check import Checker

__all__ = ["parse_transmitter", "parse_receiver"]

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
