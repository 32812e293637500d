"""The report of one scene: R_max, regime, closed forms, R at P_d, receiver currents.

:func:`range_data` computes it as plain numbers (``lrfcal range --json`` prints them);
:func:`range_report` writes the same numbers as text (``lrfcal range``,
:mod:`lrfcal.cli.range`, and ``lrfcal demo`` for every bundled scene,
:mod:`lrfcal.report.demo`).
"""

from __future__ import annotations

import math

import numpy as np

from lrfcal.counts import DEFAULT_NEWTON_STEPS
from lrfcal.inference.observation_model import reported_range_m
from lrfcal.physics.detection import range_at_probability
from lrfcal.physics.link import received_signal, signal_to_noise
from lrfcal.physics.rmax import (
    Status,
    crossover_range,
    max_range,
    max_range_closed_form,
    overfill_range,
)
from lrfcal.scene.fields import to_file
from lrfcal.scene.scene import Scene

__all__ = ["range_data", "range_report", "format_range", "nano_amps", "atmosphere_set"]


def nano_amps(current_A) -> float:
    """A current [A] in nA, the unit of the scene file's dark_current_nA."""
    return float(to_file("receiver.dark_current_nA", float(current_A)))


def _number(x) -> float | None:
    """A finite float, or None (JSON has no inf or NaN; the status says why)."""
    v = float(x)
    return v if math.isfinite(v) else None


def _status(code) -> dict:
    st = Status(int(code))
    return {"status": st.name.lower(), "status_message": st.message}


def range_data(scene: Scene, pd: float | None = None, *, newton_steps: int | None = None) -> dict:
    """R_max, regime, closed forms and (with ``pd``) R at P_d = pd for one scene, as
    plain numbers (what :func:`range_report` prints).

    A scene without a noise model (no receiver.threshold_factor) has a hard threshold:
    P_d is 1 up to R_max and 0 beyond, so R at any P_d is R_max.

    Args:
        scene: the scene (from :func:`lrfcal.load_scene`).
        pd: detection probability [-] in (0, 1) for ``r_at_pd``; None: no entry.
        newton_steps: R_max / R_p solver steps (default: the solver's).

    Returns:
        A dict of str, bool, float and None (a range that is not finite is None; its
        status says why), ranges [m], currents [nA]: ``scene``, ``effects``,
        ``newton_steps``, ``r_max_m`` (the true range where the scene has refraction),
        ``status`` (:class:`lrfcal.physics.rmax.Status` name, lower case),
        ``status_message``, ``regime`` (``underfilled``, ``overfilled`` or
        ``extended``), ``crossover_m`` (√B) and ``overfill_range_m`` (V(7); None for an
        extended target), ``closed_forms`` ({regime: {range_m, valid, exact}}),
        ``refraction`` (None, or ``n``, ``n_assumed``, ``r_max_reported_m`` (V(26)
        R·n/n_assumed) and, from the weather, ``kind``, ``model``, ``other_kind``,
        ``other_n``, ``other_shift_mm``), ``r_at_pd`` (None, or ``p``, ``range_m``,
        ``hard_threshold``, ``status``, ``status_message`` and ``reported_range_m``
        where the scene has refraction) and ``instrument`` (the receiver's numbers the
        scene has: ``peak_power_W`` with ``pulse_width_ns``,
        ``divergence_half_angle_mrad`` with ``beam_expander``,
        ``signal_current_nA``, ``background_current_nA``, ``dark_current_nA``,
        ``snr_at_r_max``, ``shot_noise_snr``).
    """
    steps = DEFAULT_NEWTON_STEPS if newton_steps is None else int(newton_steps)
    r = max_range(scene, newton_steps=steps)
    rm = float(r.range_m)
    rx = float(crossover_range(scene))
    data = {
        "scene": scene.name,
        "effects": list(scene.effects),
        "newton_steps": steps,
        "r_max_m": _number(rm),
        **_status(r.status),
    }
    if np.isfinite(rx):
        data["regime"] = "overfilled" if rm > rx else "underfilled"
        data["crossover_m"] = rx
        data["overfill_range_m"] = _number(overfill_range(scene))
    else:
        data |= {"regime": "extended", "crossover_m": None, "overfill_range_m": None}
    data["closed_forms"] = {}
    for regime in ("underfilled", "overfilled"):
        if regime == "overfilled" and not np.isfinite(rx):
            continue
        cf = max_range_closed_form(scene, regime)
        data["closed_forms"][regime] = {
            "range_m": _number(cf.range_m),
            "valid": bool(cf.valid),
            "exact": bool(cf.exact),
        }
    data["refraction"] = _refraction(scene, rm) if scene.config.refraction else None
    data["r_at_pd"] = None if pd is None else _at_probability(scene, pd, r, steps)
    data["instrument"] = _instrument(scene, rm)
    return data


def atmosphere_set(data: dict, scene: Scene, key: str, value: float) -> dict:
    """``data`` with ``atmosphere_set``: the extinction or visibility the caller set
    (``key``, ``value`` in file units) and the extinction [1/km] it gave the scene."""
    ext = to_file("atmosphere.extinction_per_km", float(scene.params["extinction_per_m"]))
    return data | {"atmosphere_set": {key: float(value), "extinction_per_km": float(ext)}}


def _at_probability(scene: Scene, pd: float, r_max, steps: int) -> dict:
    """R at P_d = pd; without a noise model, R_max and its status (a hard threshold)."""
    if "threshold_factor" not in scene.params:
        out = {"p": pd, "range_m": _number(r_max.range_m), "hard_threshold": True}
        return out | _status(r_max.status)
    rp = range_at_probability(scene, pd, newton_steps=steps)
    out = {"p": pd, "range_m": _number(rp.range_m), "hard_threshold": False}
    out |= _status(rp.status)
    if scene.config.refraction:
        out["reported_range_m"] = _number(reported_range_m(scene, rp.range_m))
    return out


def _refraction(scene: Scene, rm: float) -> dict:
    """The index n, n_assumed and the reported R_max = R·n/n_assumed (V(26)), which
    forecast, design and availability give; with the weather, both indices."""
    cfg = scene.config
    n = float(scene.params["refractive_index"])
    n_a = float(scene.params["assumed_refractive_index"])
    out = {
        "n": n,
        "n_assumed": n_a,
        "r_max_reported_m": _number(reported_range_m(scene, rm)),
        "kind": None,
        "model": None,
    }
    if cfg.weather_indices is None:
        return out
    phase, group = cfg.weather_indices
    kind = cfg.refractive_index_kind
    other, other_n = ("phase", phase) if kind == "group" else ("group", group)
    return out | {
        "kind": kind,
        "model": cfg.refractive_index_model,
        "other_kind": other,
        "other_n": float(other_n),
        "other_shift_mm": _number(rm * (other_n - n) / n_a * 1e3),
    }


def _instrument(scene: Scene, rm: float) -> dict:
    """Peak power, expanded divergence and the receiver currents at R_max ``rm`` [m]."""
    cfg, prm = scene.config, scene.params
    out = {}
    if cfg.pulse_width_ns is not None and cfg.signal == "power":
        out["peak_power_W"] = float(prm["tx_signal"])
        out["pulse_width_ns"] = float(cfg.pulse_width_ns)
    if cfg.beam_expander is not None:
        mrad = to_file("transmitter.divergence_half_angle_mrad", float(prm["divergence_rad"]))
        out["divergence_half_angle_mrad"] = float(mrad)
        out["beam_expander"] = float(cfg.beam_expander)
    detector = scene.photodetector
    if detector is not None and rm > 0 and np.isfinite(rm):
        from lrfcal.physics import receiver as rcv

        s_rx = received_signal(scene, rm)
        out["signal_current_nA"] = nano_amps(rcv.signal_photocurrent_A(scene, s_rx))
        if scene.background is not None:
            out["background_current_nA"] = nano_amps(rcv.background_photocurrent_A(scene))
        if detector.dark_current_A is not None:
            out["dark_current_nA"] = nano_amps(rcv.dark_current_A(scene))
        if "threshold_factor" in prm:
            out["snr_at_r_max"] = float(signal_to_noise(scene, rm))
        if "bandwidth_Hz" in prm:
            out["shot_noise_snr"] = float(rcv.shot_noise_snr(scene, s_rx))
    return out


def _m(x: float | None) -> float:
    """A range for the text: None (not finite) is shown as the solver's inf."""
    return math.inf if x is None else x


def range_report(scene: Scene, pd: float | None = None, *, newton_steps: int | None = None) -> str:
    """:func:`range_data` as text: R_max, regime, closed forms and (with ``pd``) R at
    P_d = pd for one scene.

    Args:
        scene: the scene (from :func:`lrfcal.load_scene`).
        pd: detection probability [-] in (0, 1) for the "R at P_d" line; None: no line.
        newton_steps: R_max / R_p solver steps (default: the solver's).

    Returns:
        The report, lines joined by newlines (ranges [m], currents [nA]).
    """
    return format_range(range_data(scene, pd, newton_steps=newton_steps))


def format_range(d: dict) -> str:
    """The text of :func:`range_report` from :func:`range_data`'s dict."""
    rm = _m(d["r_max_m"])
    refr = d["refraction"]
    note = "; true range" if refr else ""
    lines = [f"scene {d['scene']}: effects {', '.join(d['effects'])}"]
    if d.get("atmosphere_set"):
        (key, v), ext = next(iter(d["atmosphere_set"].items())), d["atmosphere_set"]
        per_km = ext["extinction_per_km"]
        lines.append(f"  atmosphere set   {key} = {v:g}: extinction {per_km:.4g} /km")
    lines.append(f"  R_max            {rm:10.1f} m   ({d['status_message']}{note})")
    if refr:
        lines += _refraction_lines(refr)
    if d["regime"] == "extended":
        lines.append("  regime           extended target: always underfilled")
    else:
        where = {
            "overfilled": "overfilled (beam larger than target)",
            "underfilled": "underfilled (target larger than beam)",
        }[d["regime"]]
        lines.append(
            f"  regime           {where}; crossover √B = {d['crossover_m']:.1f} m, "
            f"V(7) R_OF = {_m(d['overfill_range_m']):.1f} m"
        )
    for regime, cf in d["closed_forms"].items():
        ok = "valid" if cf["valid"] else "NOT valid here"
        ex = " (exact for this scene)" if cf["exact"] and cf["valid"] else ""
        lines.append(f"  closed form {regime[:5]}. {_m(cf['range_m']):10.1f} m   {ok}{ex}")
    at = d["r_at_pd"]
    if at is not None:
        pd, rp = at["p"], _m(at["range_m"])
        if at["hard_threshold"]:
            lines.append(
                f"  R at P_d = {pd:<5g} {rp:10.1f} m   (hard threshold, no noise model: "
                "P_d steps from 1 to 0 at R_max)"
            )
        else:
            lines.append(f"  R at P_d = {pd:<5g} {rp:10.1f} m   ({at['status_message']}{note})")
            if "reported_range_m" in at:
                lines.append(
                    f"  R at P_d reported{_m(at['reported_range_m']):10.1f} m   (R·n/n_assumed)"
                )
    return "\n".join(lines + _instrument_lines(d["instrument"]))


def _refraction_lines(refr: dict) -> list[str]:
    lines = [
        f"  R_max reported   {_m(refr['r_max_reported_m']):10.1f} m   (R·n/n_assumed, V(26): "
        "what forecast, design and availability give)"
    ]
    n, n_a = refr["n"], refr["n_assumed"]
    if refr["kind"] is None:
        lines.append(f"  refraction       n = {n:.9f} (given), n_assumed = {n_a:.9g}")
        return lines
    lines.append(
        f"  refraction       n = {n:.9f} ({refr['kind']} index, {refr['model']} from "
        f"the weather), n_assumed = {n_a:.9g}"
    )
    other = refr["other_kind"]
    lines.append(
        f"  {other} index      {refr['other_n']:.9f}: R_max reported "
        f"{_m(refr['other_shift_mm']):+.1f} mm with it "
        f'(refractive_index_kind = "{other}")'
    )
    return lines


def _instrument_lines(ins: dict) -> list[str]:
    lines = []
    if "peak_power_W" in ins:
        lines.append(
            f"  peak power       {ins['peak_power_W']:10.4g} W   "
            f"(pulse energy / {ins['pulse_width_ns']:g} ns, K §3)"
        )
    if "divergence_half_angle_mrad" in ins:
        lines.append(
            f"  divergence       {ins['divergence_half_angle_mrad']:10.4g} mrad half-angle "
            f"(laser's / {ins['beam_expander']:g}x expander)"
        )
    if "signal_current_nA" in ins:
        lines.append(
            f"  signal current   {ins['signal_current_nA']:10.4g} nA"
            " at R_max (responsivity x peak power)"
        )
    if "background_current_nA" in ins:
        lines.append(f"  background curr. {ins['background_current_nA']:10.4g} nA   (solar, V(25))")
    if "dark_current_nA" in ins:
        lines.append(f"  dark current     {ins['dark_current_nA']:10.4g} nA")
    if "snr_at_r_max" in ins:
        lines.append(
            f"  SNR at R_max     {ins['snr_at_r_max']:10.4g}      (N_f·S/S_th; P_d = Φ(SNR - N_f))"
        )
    if "shot_noise_snr" in ins:
        lines.append(
            f"  shot-noise SNR   {ins['shot_noise_snr']:10.4g}      "
            "(2qBI of the currents; not in P_d)"
        )
    return lines
