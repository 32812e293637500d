"""The independent reference model of the tests: the link budget of PHYSICS.md §1-§2
written in mpmath (sharing no code with lrfcal), the test scenes described twice (a
TOML-schema dict for lrfcal, plain numbers for mpmath), Kruapech (2010) Table 1 as
printed, and the jitted lrfcal entry points the physics tests share (one compile each).

Used by tests/test_link.py, test_rmax.py, test_detection.py, test_hard_cases.py and
tests/effects/.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np

import lrfcal
from lrfcal.effects.target import log_fraction_on_target
from lrfcal.scene import Scene

#: Working precision of every mpmath reference (digits); set locally with mp.workdps.
DPS = 34

#: CODATA 2018 exact constants, typed here rather than imported from lrfcal.units.
H_PLANCK = 6.62607015e-34  # [J s]
C_LIGHT = 299792458.0  # [m/s]


# ======================================================================================
# Scenes described twice: a TOML-schema dict for lrfcal, plain numbers for mpmath.
# ======================================================================================
@dataclasses.dataclass(frozen=True)
class Spec:
    """A test scene in file units. ``doc()`` feeds lrfcal.parse_scene; the mp_* functions
    below read the same numbers directly.

    size: circle (r,), ellipse (a, b) semi-axes, rectangle (width, height) [m].
    tilt: tilt_shrinks_target (cos φ foreshortens the second axis / the height).
    """

    beam: str = "gaussian"
    shape: str = "extended"
    size: tuple[float, ...] = ()
    tilt: bool = False
    rho: float = 0.3
    cos_phi: float = 1.0
    alpha_per_km: float | None = 0.1
    theta_mrad: float = 0.5
    aperture_mm: float = 50.0
    eta_tx: float = 0.9
    eta_rx: float = 0.8
    C: float = 1.0
    tx_J: float = 1e-3
    th_J: float = 1e-15
    radiometry: str = "lambertian"
    cap: bool = True
    overlap: str = "capped"  # flat-top: the tests' mpmath model is the capped form
    ellipse_nodes: int | None = None
    ellipse_method: str | None = None
    waist_mm: float | None = None
    jitter_mrad: float | None = None
    threshold_factor: float | None = 8.0  # N_f, for detection probability
    fading: str | None = None  # "lognormal" | "gamma"
    fading_param: float = 0.0  # σ_I² (lognormal) or M (gamma)
    fading_nodes: int | None = None
    bandwidth_MHz: float | None = None

    def doc(self) -> dict:
        tx = {
            "pulse_energy_J": self.tx_J,
            "beam": self.beam,
            "divergence_half_angle_mrad": self.theta_mrad,
            "efficiency": self.eta_tx,
        }
        if self.beam == "flat_top" and not self.cap:
            tx["flat_top_cap"] = False
        if self.beam == "flat_top":
            tx["flat_top_overlap"] = self.overlap
        if self.waist_mm is not None:
            tx["waist_radius_mm"] = self.waist_mm
        if self.jitter_mrad is not None:
            tx["pointing_jitter_mrad"] = self.jitter_mrad
        rx = {
            "aperture_diameter_mm": self.aperture_mm,
            "efficiency": self.eta_rx,
            "min_detectable_energy_J": self.th_J,
        }
        if self.threshold_factor is not None:
            rx["threshold_factor"] = self.threshold_factor
        if self.bandwidth_MHz is not None:
            rx["bandwidth_MHz"] = self.bandwidth_MHz
        if self.fading is not None:
            key = "scintillation_index" if self.fading == "lognormal" else "speckle_modes"
            value = self.fading_param if self.fading == "lognormal" else int(self.fading_param)
            rx["fading"] = {"model": self.fading, key: value}
            if self.fading_nodes is not None:
                rx["fading"]["nodes"] = self.fading_nodes
        tg: dict = {
            "shape": self.shape,
            "reflectance": self.rho,
            "cos_incidence": self.cos_phi,
            "tilt_shrinks_target": self.tilt,
        }
        if self.shape == "circle":
            tg["radius_m"] = self.size[0]
        elif self.shape == "ellipse":
            tg["semi_axes_m"] = list(self.size)
        elif self.shape == "rectangle":
            tg["width_m"], tg["height_m"] = self.size
        if self.ellipse_nodes is not None:
            tg["ellipse_nodes"] = self.ellipse_nodes
        if self.ellipse_method is not None:
            tg["ellipse_method"] = self.ellipse_method
        doc = {
            "name": "test",
            "radiometry": self.radiometry,
            "transmitter": tx,
            "receiver": rx,
            "target": tg,
            "calibration": {"operational_coefficient": self.C},
        }
        if self.alpha_per_km is not None:
            doc["atmosphere"] = {"extinction_per_km": self.alpha_per_km}
        return doc

    def scene(self) -> Scene:
        return lrfcal.parse_scene(self.doc(), path="test")

    def replace(self, **kw) -> Spec:
        return dataclasses.replace(self, **kw)


#: The five target kinds every solver test covers, as (shape, tilt, cos φ, unit size).
#: "tilted_circle" is a circle whose incidence foreshortens it into an ellipse.
KINDS = {
    "extended": ("extended", False, 0.9, ()),
    "circle": ("circle", False, 0.9, (1.0,)),
    "tilted_circle": ("circle", True, 0.5, (1.0,)),
    "ellipse": ("ellipse", True, 0.8, (3.0, 1.0)),
    "rectangle": ("rectangle", True, math.cos(math.radians(30.0)), (2.3, 1.2)),
}
BEAMS = ("gaussian", "flat_top")

#: K §3 / Table 1's LRF and target in K's convention (hemispherical Ω, cos φ = 0.5 as a
#: reflection factor), in pulse units (the gain is the same for power), N_f = 8.
KRUAPECH = Spec(
    shape="circle",
    size=(1.15,),
    rho=0.21,
    cos_phi=0.5,
    alpha_per_km=0.1,
    theta_mrad=0.6,
    aperture_mm=45.0,
    eta_tx=0.85,
    eta_rx=0.45,
    tx_J=0.33e6,
    th_J=30e-9,
    radiometry="hemispherical",
    threshold_factor=8.0,
)


def kind_spec(kind: str, beam: str = "gaussian", scale: float = 1.0, **kw) -> Spec:
    """A Spec of one of the :data:`KINDS`, its unit size multiplied by ``scale``."""
    shape, tilt, cos_phi, size = KINDS[kind]
    kw.setdefault("cos_phi", cos_phi)
    return Spec(beam=beam, shape=shape, tilt=tilt, size=tuple(scale * s for s in size), **kw)


def crossover_m(spec: Spec) -> float:
    """√B, B = f·A_proj/(πθ²) with f = 2 (Gaussian: twice the flat-top far field) or
    1 (flat-top, V(7)); PHYSICS.md §2. math only, for choosing test regimes."""
    a, b, kind = half_axes(spec, float)
    area = 4.0 * a * b if kind == "rectangle" else math.pi * a * b
    factor = 2.0 if spec.beam == "gaussian" else 1.0
    return math.sqrt(factor * area / (math.pi * (spec.theta_mrad * 1e-3) ** 2))


# ======================================================================================
# The independent mpmath model (PHYSICS.md §1-§2), evaluated at DPS digits.
# ======================================================================================
def half_axes(spec: Spec, num=mp.mpf):
    """(a, b, kind) of the target's projection; kind is 'disc', 'ellipse' or 'rectangle'."""
    cos = num(spec.cos_phi)
    if spec.shape == "circle":
        a = b = num(spec.size[0])
        kind = "disc"
    elif spec.shape == "ellipse":
        a, b = (num(x) for x in spec.size)
        kind = "ellipse"
    else:
        a, b = (num(x) / 2 for x in spec.size)
        kind = "rectangle"
    if spec.tilt:
        b = b * cos
        if kind == "disc":
            kind = "ellipse"
    return a, b, kind


def mp_ellipse_fraction(a, b, w2):
    """1 - (1/2π)∫₀^{2π} exp(-2ρ(ψ)²/w²) dψ, ρ(ψ) = ab/sqrt(b²cos²ψ + a²sin²ψ),
    by mpmath's adaptive tanh-sinh quadrature. ρ(ψ) is even and π-periodic, so the mean
    over [0, π/2] is the mean over [0, 2π]; -expm1 keeps 1 - exp accurate when small.
    With a ≥ b (swapping shifts ψ by π/2) ρ varies on the scale b/a near ψ = 0, so the
    interval is split at (b/a)·10^k: an elongated ellipse stays resolved."""
    a, b, w2 = mp.mpf(a), mp.mpf(b), mp.mpf(w2)
    a, b = max(a, b), min(a, b)

    def f(psi):
        rho2 = (a * b) ** 2 / ((b * mp.cos(psi)) ** 2 + (a * mp.sin(psi)) ** 2)
        return -mp.expm1(-2 * rho2 / w2)

    pts = [mp.mpf(0)]
    while (edge := b / a * mp.mpf(10) ** (len(pts) - 1)) < mp.pi / 4:
        pts.append(edge)
    return mp.quad(f, [*pts, mp.pi / 2]) * 2 / mp.pi


def mp_fraction(spec: Spec, r):
    """F(R): beam power fraction on the target (PHYSICS.md §2 table)."""
    if spec.shape == "extended":
        return mp.mpf(1)
    r = mp.mpf(r)
    w2 = (mp.mpf(spec.theta_mrad) / 1000 * r) ** 2
    if spec.waist_mm is not None:
        w2 += (mp.mpf(spec.waist_mm) / 1000) ** 2
    if spec.jitter_mrad is not None:
        w2 += 4 * (mp.mpf(spec.jitter_mrad) / 1000 * r) ** 2
    a, b, kind = half_axes(spec)
    if spec.beam == "flat_top":
        area = 4 * a * b if kind == "rectangle" else mp.pi * a * b
        f = area / (mp.pi * w2)
        return min(mp.mpf(1), f) if spec.cap else f
    if kind == "disc":
        return -mp.expm1(-2 * a**2 / w2)
    if kind == "rectangle":
        w = mp.sqrt(w2)
        return mp.erf(mp.sqrt(2) * a / w) * mp.erf(mp.sqrt(2) * b / w)
    return mp_ellipse_fraction(a, b, w2)


def mp_log_gain(spec: Spec, r):
    """log G(R) = log[C η_tx η_rx ρ cosφ (D²/c) T² F / R²], c = 4 (Lambertian) or 8."""
    with mp_precision():
        r = mp.mpf(r)
        d = mp.mpf(spec.aperture_mm) / 1000
        c = 4 if spec.radiometry == "lambertian" else 8
        sigma = mp.mpf(spec.alpha_per_km or 0) / 1000
        out = (
            mp.log(mp.mpf(spec.C))
            + mp.log(mp.mpf(spec.eta_tx))
            + mp.log(mp.mpf(spec.eta_rx))
            + mp.log(mp.mpf(spec.rho) * mp.mpf(spec.cos_phi))
            + mp.log(d**2 / c)
            - 2 * mp.log(r)
            - 2 * sigma * r
            + mp.log(mp_fraction(spec, r))
        )
        return +out


def mp_log_required(spec: Spec):
    """log(S_th/S_tx)."""
    with mp_precision():
        return mp.log(mp.mpf(spec.th_J) / mp.mpf(spec.tx_J))


_MP_ROOTS: dict = {}


def mp_root(spec: Spec, guess_m: float | None = None, log_offset: float = 0.0):
    """R [m, mpf] with mp_log_gain(R) = log(S_th/S_tx) + log_offset, by mpmath.findroot.

    Solved for u = log R. Without a guess the root is bracketed by walking out from 1 m
    (G is strictly decreasing) and found by Anderson's bracketing method; with one,
    by the secant method from it. The residual |h| at the answer is asserted below
    1e-26, and G is strictly decreasing, so any guess (even the library's own answer)
    only saves iterations: it cannot steer the result. Cached per (spec, offset).
    """
    key = (spec, log_offset)
    if key not in _MP_ROOTS:
        _MP_ROOTS[key] = _mp_root(spec, guess_m, log_offset)
    return _MP_ROOTS[key]


def _mp_root(spec: Spec, guess_m, log_offset):
    with mp_precision():
        target = mp_log_required(spec) + mp.mpf(log_offset)

        def h(u):
            return mp_log_gain(spec, mp.exp(u)) - target

        if guess_m is not None:
            u0 = mp.log(mp.mpf(guess_m))
            u = mp.findroot(h, (u0, u0 + mp.mpf(2) ** -60 * (1 + abs(u0))), verify=False)
        else:
            lo = hi = mp.mpf(0)
            step = mp.mpf(1)
            if h(hi) > 0:
                while h(hi) > 0:
                    lo, hi, step = hi, hi + step, 2 * step
            else:
                while h(lo) < 0:
                    hi, lo, step = lo, lo - step, 2 * step
            u = mp.findroot(h, (lo, hi), solver="anderson", verify=False)
        assert abs(h(u)) < mp.mpf(10) ** (-DPS + 8)  # the residual check (verify=False)
        return mp.exp(u)


def mp_precision():
    """mp.workdps(DPS), never lowering a precision already raised (mp.diff raises it)."""
    return mp.workdps(max(DPS, mp.mp.dps))


def rel_err(got, ref) -> float:
    """max |got/ref - 1| (ref may be mpf or a list of them), evaluated in mpmath."""
    got = np.atleast_1d(np.asarray(got, dtype=np.float64))
    ref = ref if isinstance(ref, list | tuple | np.ndarray) else [ref]
    with mp_precision():
        return max(float(abs(mp.mpf(float(g)) / mp.mpf(r) - 1)) for g, r in zip(got, ref))


# ======================================================================================
# Module-level jitted helpers (shared, so each scene structure compiles once per dtype).
# ======================================================================================
#: These programs run for microseconds but take ~1 s each to compile with LLVM's full
#: pipeline; the cheaper pipeline cuts the suite's compile time 2-3x. It changes no
#: semantics (XLA:CPU uses IEEE arithmetic without fast-math at every level).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def jit(fun, **kw):
    """jax.jit with :data:`FAST_COMPILE`."""
    return jax.jit(fun, compiler_options=FAST_COMPILE, **kw)


log_gain_jit = jit(lrfcal.log_gain)
log_fraction_jit = jit(log_fraction_on_target)
max_range_jit = jit(lrfcal.max_range)
#: dR_max/d(every parameter): a Scene of gradients, one compile per scene structure.
max_range_grad_jit = jit(jax.grad(lambda s: lrfcal.max_range(s).range_m))


def tangent(scene: Scene, key: str) -> Scene:
    """A tangent Scene: 1 in params[key] (SI units), 0 elsewhere."""
    t = {k: jnp.zeros_like(v) for k, v in scene.params.items()}
    t[key] = jnp.ones_like(scene.params[key])
    return Scene(t, scene.config, scene.source)


# ======================================================================================
# Kruapech (2010) Table 1 and the Voxtel (2018) example.
# ======================================================================================
K_RANGES_KM = (0.5, 1.0, 2.0, 3.0, 4.0)
K_P_DETECTOR_W = (1.214e-5, 2.745e-6, 4.726e-7, 1.141e-7, 3.469e-8)  # "before correction"
K_C = (0.0025, 0.01, 0.06, 0.26, 0.87)
K_C_LAST_DIGIT = (1e-4, 1e-2, 1e-2, 1e-2, 1e-2)  # one unit of the last printed digit
K_MIN_POWER_W = 30e-9


#: float32 tolerance on log G, relative to |log G|. Every term of log G (log C, log η,
#: log ρ_eff, log(D²/4), -2 log R, -2σR, log F) is <= 0 for these scenes (C, η, ρ ≤ 1,
#: D < 2 m, R ≥ 1 m), so |log G| is the sum of their magnitudes and |log G| >= 2.5. Each
#: term carries an absolute error of a few eps32 (1.2e-7) from the rounding of its
#: inputs, and log F at most its argument's relative error (d log F/d log x <= 1), which
#: is <= |log x|·eps32; the sum adds ~10 eps32·|log G|. That bounds the error by
#: ~3e-6·|log G|; 1e-5 leaves a 3x margin.
LOG_G_RTOL_F32 = 1e-5
