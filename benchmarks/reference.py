"""Independent baselines: the paper formulas in NumPy/``math``, SciPy root finders and
quadrature, and a plain emcee + NumPy + ``brentq`` posterior.

Nothing here imports lrfcal's physics: the scene constants are read from the TOML
files with :mod:`tomllib` and converted to SI here, so a disagreement between this
module and lrfcal is a bug in one of two implementations of the same equation (the
tests check a few rows). These are the baselines the speed-ups are measured against,
written the way a careful user would write them.

:class:`NumpyroPeer` is the peer a numpyro user would write for reference problem (a):
plain numpyro priors and likelihood, the R_max root by ``optimistix.root_find`` with a
``custom_jvp``, and the whole NUTS run in one ``jax.jit`` (JAX is imported only there);
:class:`NumpyroTrialsPeer` the same for reference problem (c)'s trial rows (no root).

Formulas: K(21) (Kruapech & Widjaja 2010: Gaussian beam on a disc, hemispherical D²/8R²)
and V(14) (Williams & Huntington 2018: flat-top beam on a rectangle, Lambertian D²/4R²).
"""

from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path

import numpy as np

__all__ = [
    "BRENTQ_RTOL_MIN",
    "kruapech_constants",
    "voxtel_constants",
    "log_gain_kruapech",
    "log_gain_voxtel",
    "KruapechRoot",
    "brentq_log_range",
    "scipy_newton_log_range",
    "log_fraction_ellipse",
    "quad_fading_pd",
    "NumpyPosterior",
    "NumpyroPeer",
    "trials_z",
    "trials_pd",
    "TrialRows",
    "NumpyroTrialsPeer",
]

#: scipy's brentq refuses rtol below 4·eps (8.9e-16); the references use that floor.
BRENTQ_RTOL_MIN = 4.0 * np.finfo(float).eps


# ------------------------------------------------------------------ scene constants (SI)
def _cos_incidence(tg: dict) -> float:
    if "cos_incidence" in tg:
        return float(tg["cos_incidence"])
    return math.cos(math.radians(float(tg["incidence_deg"])))


def _read(path: Path) -> tuple[dict, dict, dict, dict]:
    d = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    return d, d["transmitter"], d["receiver"], d["target"]


def _common_constants(d: dict, tx: dict, rx: dict, tg: dict) -> dict:
    """The constants every link budget here needs, in SI (read straight from the TOML:
    the baseline shares no code with lrfcal's loader)."""
    return {
        "C": float(d.get("calibration", {}).get("operational_coefficient", 1.0)),
        "eta_tx": float(tx.get("efficiency", 1.0)),
        "eta_rx": float(rx.get("efficiency", 1.0)),
        "reflectance": float(tg["reflectance"]),
        "cos_phi": _cos_incidence(tg),
        "aperture_m": 1e-3 * float(rx["aperture_diameter_mm"]),
        "divergence_rad": 1e-3 * float(tx["divergence_half_angle_mrad"]),
        "extinction_per_m": 1e-3 * float(d["atmosphere"]["extinction_per_km"]),
    }


def kruapech_constants(path: Path) -> dict:
    """K's Er:glass LRF and disc target from ``models/kruapech2010.toml``, in SI."""
    d, tx, rx, tg = _read(path)
    return _common_constants(d, tx, rx, tg) | {
        "radius_m": float(tg["radius_m"]),
        "tx_signal": float(tx["peak_power_W"]),
        "min_signal": float(rx["min_detectable_power_W"]),
    }


def voxtel_constants(path: Path) -> dict:
    """V's Table 1 example from ``models/voxtel2018.toml``, in SI (no threshold)."""
    d, tx, rx, tg = _read(path)
    return _common_constants(d, tx, rx, tg) | {
        "width_m": float(tg["width_m"]),
        "height_m": float(tg["height_m"]),
    }


# ------------------------------------------------------------------ link gain
def log_gain_kruapech(p: dict, r: np.ndarray) -> np.ndarray:
    """K(21): G = C η_t η_r ρ cosφ (D²/8R²) (1 - exp(-2r_t²/(θR)²)) exp(-2σR)."""
    a = math.log(p["C"] * p["eta_tx"] * p["eta_rx"] * p["reflectance"] * p["cos_phi"])
    a += math.log(p["aperture_m"] ** 2 / 8.0)
    x = 2.0 * p["radius_m"] ** 2 / (p["divergence_rad"] * r) ** 2
    return a - 2.0 * np.log(r) + np.log(-np.expm1(-x)) - 2.0 * p["extinction_per_m"] * r


def log_gain_voxtel(p: dict, r: np.ndarray) -> np.ndarray:
    """V(14): G = η_t η_r ρ cosφ (D²/4R²) min(1, A cosφ/(π(θR)²)) exp(-2σR)."""
    cos = p["cos_phi"]
    a = math.log(p["C"] * p["eta_tx"] * p["eta_rx"] * p["reflectance"] * cos)
    a += math.log(p["aperture_m"] ** 2 / 4.0)
    area = p["width_m"] * p["height_m"] * cos
    frac = np.minimum(1.0, area / (math.pi * (p["divergence_rad"] * r) ** 2))
    return a - 2.0 * np.log(r) + np.log(frac) - 2.0 * p["extinction_per_m"] * r


# ------------------------------------------------------------------ R_max root, K(21)
class KruapechRoot:
    """h(u) = log G(e^u) - log(S_th/S_tx) for the Kruapech scene, u = log R [log m].

    Vectorised over a = log(C ρ cosφ) + const and σ [1/m]; the rest from the TOML.
    """

    def __init__(self, p: dict):
        self.k = math.log(p["eta_tx"] * p["eta_rx"]) + math.log(p["aperture_m"] ** 2 / 8.0)
        self.l_req = math.log(p["min_signal"]) - math.log(p["tx_signal"])
        self.x0 = 2.0 * p["radius_m"] ** 2 / p["divergence_rad"] ** 2  # x = x0 e^{-2u}

    def a(self, c, rho, cphi):
        return np.log(c * rho * cphi) + self.k

    def h(self, u, a, sigma):
        x = self.x0 * np.exp(-2.0 * u)
        return a - 2.0 * u + np.log(-np.expm1(-x)) - 2.0 * sigma * np.exp(u) - self.l_req

    def dh(self, u, a, sigma):
        x = self.x0 * np.exp(-2.0 * u)
        return -2.0 - 2.0 * x / np.expm1(x) - 2.0 * sigma * np.exp(u)

    def h_scalar(self, u, a, sigma, x0=None):
        x = (self.x0 if x0 is None else x0) * math.exp(-2.0 * u)
        return a - 2.0 * u + math.log(-math.expm1(-x)) - 2.0 * sigma * math.exp(u) - self.l_req

    def start(self, a, sigma):
        """The closed-form upper bound min(u_UF, u_OF) (V(20)-(21), scipy's Lambert W)."""
        from scipy.special import lambertw

        u_uf0 = 0.5 * (a - self.l_req)
        u_uf = u_uf0 - lambertw(sigma * np.exp(u_uf0)).real
        u_of0 = 0.25 * (a + math.log(self.x0) - self.l_req)
        u_of = u_of0 - lambertw(0.5 * sigma * np.exp(u_of0)).real
        return np.minimum(u_uf, u_of)

    def h_mp(self, u, a, sigma):
        import mpmath as mp

        x = mp.mpf(self.x0) * mp.exp(-2 * u)
        return a - 2 * u + mp.log(-mp.expm1(-x)) - 2 * sigma * mp.exp(u) - mp.mpf(self.l_req)


def brentq_log_range(root: KruapechRoot, a: float, sigma: float, x0=None, **tol) -> float:
    """One scalar solve by ``scipy.optimize.brentq`` on [1 m, 10⁷ m] in log R (``x0``:
    the row's 2r²/θ² where its target radius is not the scene's)."""
    from scipy.optimize import brentq

    return brentq(root.h_scalar, 0.0, math.log(1e7), args=(a, sigma, x0), **tol)


def scipy_newton_log_range(root: KruapechRoot, a, sigma, tol: float = 1e-12):
    """Vectorised ``scipy.optimize.newton`` from the closed-form start (the 3× target)."""
    from scipy.optimize import newton

    u0 = root.start(a, sigma)
    return newton(root.h, u0, fprime=root.dh, args=(a, sigma), tol=tol, maxiter=50)


def mpmath_log_range(root: KruapechRoot, a: float, sigma: float, u0: float, dps: int = 30):
    """The root to ``dps`` digits (mpmath findroot from u0), as a float."""
    import mpmath as mp

    with mp.workdps(dps):
        return float(mp.findroot(lambda u: root.h_mp(u, mp.mpf(a), mp.mpf(sigma)), mp.mpf(u0)))


# ------------------------------------------------------------------ ellipse fraction
def log_fraction_ellipse(a: float, b: float, w2: np.ndarray, nodes: int = 4096):
    """log F of a centred Gaussian beam (1/e² radius² w2) on an ellipse (a, b): the polar
    form 1 - (1/2π)∫exp(-2ρ(ψ)²/w²)dψ by the periodic midpoint rule on a quarter period.
    Its error decays like exp(-4·nodes·b/a): round-off for a/b = 3 and 4096 nodes.
    """
    psi = (np.arange(nodes) + 0.5) * (0.5 * math.pi / nodes)
    rho2 = (a * b) ** 2 / (b**2 * np.cos(psi) ** 2 + a**2 * np.sin(psi) ** 2)
    flat = np.ravel(np.asarray(w2, float))
    out = np.empty_like(flat)
    for i in range(0, flat.size, 256):
        x = 2.0 * rho2[None, :] / flat[i : i + 256, None]
        out[i : i + 256] = np.log(np.mean(-np.expm1(-x), axis=1))
    return out.reshape(np.shape(w2))


# ------------------------------------------------------------------ fading average
def quad_fading_pd(ratio, nf: float, model: str, scintillation_index=None, modes=None):
    """P_d = E_u[Φ(N_f(u s - 1))] by adaptive ``scipy.integrate.quad`` over the fading
    law (log-normal with mean 1 and index s_I², or gamma with M modes), per s = S/S_th.
    """
    from scipy import integrate, special, stats

    out = []
    for sr in np.asarray(ratio, float):
        if model == "lognormal":
            s2 = math.log1p(scintillation_index)
            sd, mu = math.sqrt(s2), -0.5 * s2

            def f(z, sr=sr, sd=sd, mu=mu):
                return stats.norm.pdf(z) * special.ndtr(nf * (math.exp(mu + sd * z) * sr - 1))

            z0 = (math.log(1.0 / sr) - mu) / sd
            lo, hi = -40.0, 40.0
            pts = sorted({min(max(z0, lo + 1), hi - 1), 0.0})
        else:
            law = stats.gamma(float(modes), scale=1.0 / float(modes))

            def f(u, sr=sr, law=law):
                return law.pdf(u) * special.ndtr(nf * (u * sr - 1))

            lo, hi = 0.0, float(law.isf(1e-18))
            pts = sorted({min(1.0 / sr, 0.5 * hi), 1.0})
        val = 0.0
        edges = [lo, *pts, hi]
        for x0, x1 in zip(edges[:-1], edges[1:]):
            if x1 > x0:
                val += integrate.quad(f, x0, x1, epsabs=1e-15, epsrel=1e-13, limit=200)[0]
        out.append(val)
    return np.asarray(out)


# ------------------------------------------------------------------ posterior, problem (a)
class NumpyPosterior:
    """Reference problem (a)'s posterior in plain NumPy/``math``: one brentq per row.

    Reads the data CSV and the priors TOML itself. Unconstrained coordinates: logit for
    C, ρ, cos φ on their uniform/truncated supports, log for the α's [1/km] and sigma_obs.
    Likelihood: log R_obs ~ Normal(log R_max, sigma_obs). A ``target.radius_m`` column
    (a trials set of plates of several sizes) sets each row's target radius.
    """

    #: The data column of a row's own target radius [m].
    RADIUS_COLUMN = "target.radius_m"

    def __init__(self, scene_toml: Path, data_csv: Path, priors_toml: Path):
        consts = kruapech_constants(scene_toml)
        self.root = KruapechRoot(consts)
        with open(data_csv, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(ln for ln in f if not ln.startswith("#")))
        self.y = np.log([float(r["max_range_m"]) for r in rows])
        radius = [float(r.get(self.RADIUS_COLUMN) or consts["radius_m"]) for r in rows]
        # x = x0·e^(-2u), x0 = 2r²/θ² (K(21)), one per row
        self.x0_rows = 2.0 * np.square(radius) / consts["divergence_rad"] ** 2
        pri = tomllib.loads(Path(priors_toml).read_text(encoding="utf-8"))["priors"]
        self.labels = sorted({r["condition"] for r in rows})
        self.codes = np.array([self.labels.index(r["condition"]) for r in rows])
        al = pri["alpha_per_km"]
        self.alpha_loc = np.array([al["loc"][k] for k in self.labels])
        self.alpha_scale = float(al["scale"])
        self.bounds = {k: (pri[k]["low"], pri[k]["high"]) for k in ("C", "rho", "cos_phi")}
        self.rho_loc, self.rho_scale = pri["rho"]["loc"], pri["rho"]["scale"]
        self.sigma_scale = pri["sigma_obs"]["scale"]
        self.failures = 0
        self.ndim = 4 + len(self.labels)

    @staticmethod
    def _bounded(t, lo, hi):
        s = 1.0 / (1.0 + math.exp(-t))
        return lo + (hi - lo) * s, math.log(hi - lo) - math.log1p(math.exp(-t)) - math.log1p(
            math.exp(t)
        )

    def constrain(self, x):
        """(C, ρ, cos φ, α[1/km] array, sigma_obs, log-Jacobian)."""
        c, j1 = self._bounded(x[0], *self.bounds["C"])
        rho, j2 = self._bounded(x[1], *self.bounds["rho"])
        cphi, j3 = self._bounded(x[2], *self.bounds["cos_phi"])
        k = len(self.labels)
        alpha = np.exp(x[3 : 3 + k])
        sig = math.exp(x[3 + k])
        return c, rho, cphi, alpha, sig, j1 + j2 + j3 + float(np.sum(x[3 : 3 + k])) + x[3 + k]

    def unconstrain(self, c, rho, cphi, alpha, sig):
        def logit(v, lo, hi):
            s = (v - lo) / (hi - lo)
            return math.log(s) - math.log1p(-s)

        return np.array(
            [
                logit(c, *self.bounds["C"]),
                logit(rho, *self.bounds["rho"]),
                logit(cphi, *self.bounds["cos_phi"]),
            ]
            + [math.log(v) for v in alpha]
            + [math.log(sig)]
        )

    def log_lik_rows(self, c, rho, cphi, alpha, sig) -> np.ndarray:
        a = math.log(c * rho * cphi) + self.root.k
        out = np.empty(self.y.size)
        for i, (y, g, x0) in enumerate(zip(self.y, self.codes, self.x0_rows)):
            u = brentq_log_range(self.root, a, 1e-3 * alpha[g], float(x0))
            out[i] = -math.log(sig) - 0.5 * math.log(2 * math.pi) - 0.5 * ((y - u) / sig) ** 2
        return out

    def __call__(self, x) -> float:
        if not np.all(np.isfinite(x)) or np.any(np.abs(x) > 50):
            return -np.inf
        c, rho, cphi, alpha, sig, lp = self.constrain(x)
        lp += -0.5 * ((rho - self.rho_loc) / self.rho_scale) ** 2  # truncnormal
        la = np.log(alpha)
        lp += float(np.sum(-la - 0.5 * ((la - self.alpha_loc) / self.alpha_scale) ** 2))
        lp += -0.5 * (sig / self.sigma_scale) ** 2  # halfnormal
        try:
            return lp + float(np.sum(self.log_lik_rows(c, rho, cphi, alpha, sig)))
        except ValueError:  # no sign change on [1 m, 10^7 m]
            self.failures += 1
            return -np.inf

    def run_emcee(self, p0: np.ndarray, steps: int, seed: int = 0):
        """emcee with DE (0.8) + DE-snooker (0.2) moves from ``p0`` (walkers × ndim)."""
        import emcee

        sampler = emcee.EnsembleSampler(
            p0.shape[0],
            p0.shape[1],
            self,
            moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)],
        )
        # seeded through emcee's public State (it sets the sampler's RandomState from it)
        start = emcee.State(p0, random_state=np.random.RandomState(seed).get_state())
        sampler.run_mcmc(start, steps, progress=False)
        return sampler


# ------------------------------------------------------------------ numpyro peer, problem (a)
class NumpyroPeer:
    """Reference problem (a) as a numpyro user would write it : no lrfcal code.

    The same priors and likelihood as :class:`NumpyPosterior` (whose reader gives the
    constants, data and priors): ``C ~ Uniform``, ``rho ~ TruncatedNormal``, ``cos_phi ~
    Uniform``, ``alpha_per_km ~ LogNormal`` per condition, ``sigma_obs ~ HalfNormal`` and
    ``log R_obs ~ Normal(log R_max, sigma_obs)``, in numpyro's own unconstrained
    coordinates (logit on the bounded supports, log on the positive ones: the same as
    :class:`NumpyPosterior`'s). Per row, ``u = log R_max`` solves h(u) = 0 (K(21), see
    :class:`KruapechRoot`) by ``optimistix.root_find`` with ``optimistix.Newton`` (at most
    ``newton_steps`` iterations, ``atol`` ``tol`` on log R, ``throw=False``), vmapped over
    the rows and started at the row's observed log range; its derivative is the implicit
    function theorem in a ``jax.custom_jvp`` (du = -(h_a da + h_σ dσ)/h_u). :meth:`program`
    is numpyro's functional ``hmc(algo="NUTS")`` kernel (window adaptation, diagonal or
    dense mass matrix), warmup and draws in one ``lax.scan``, the chains in sequence
    (``lax.map``) or side by side (``vmap``), started as numpyro's ``init_to_uniform``
    (uniform on [-2, 2] in the unconstrained coordinates): all of it one ``jax.jit``.
    """

    #: The sites, in the names lrfcal's posterior uses.
    SITES = ("C", "rho", "cos_phi", "alpha_per_km", "sigma_obs")

    def __init__(
        self,
        scene_toml: Path,
        data_csv: Path,
        priors_toml: Path,
        *,
        newton_steps: int = 5,
        tol: float = 1e-8,
    ):
        import jax
        import jax.numpy as jnp
        import numpyro
        import numpyro.distributions as dist
        import optimistix as optx

        ref = NumpyPosterior(scene_toml, data_csv, priors_toml)
        self.ref = ref
        k, l_req = ref.root.k, ref.root.l_req
        log_x0 = jnp.log(jnp.asarray(ref.x0_rows))  # 2r²/θ² per row (its target radius)
        y, codes = jnp.asarray(ref.y), jnp.asarray(ref.codes)
        solver = optx.Newton(rtol=0.0, atol=tol)

        def h(u, args):  # K(21) in u = log R, less the required log gain
            a, s, lx0 = args
            x = jnp.exp(lx0 - 2.0 * u)
            return a - 2.0 * u + jnp.log(-jnp.expm1(-x)) - 2.0 * s * jnp.exp(u) - l_req

        def h_u(u, s):
            x = jnp.exp(log_x0 - 2.0 * u)
            return -2.0 - 2.0 * x / jnp.expm1(x) - 2.0 * s * jnp.exp(u)

        def solve(a, s, lx0, u0):
            sol = optx.root_find(h, solver, u0, (a, s, lx0), max_steps=newton_steps, throw=False)
            return sol.value

        @jax.custom_jvp
        def log_rmax(a, s, u0):
            return jax.vmap(solve)(a, s, log_x0, u0)

        @log_rmax.defjvp
        def _log_rmax_jvp(primals, tangents):  # h_a = 1, h_σ = -2 e^u
            (a, s, u0), (da, ds, _) = primals, tangents
            u = log_rmax(a, s, u0)
            return u, (da - 2.0 * jnp.exp(u) * ds) / -h_u(u, s)

        rmax_jit = jax.jit(log_rmax)  # one program when numpyro evaluates the model eagerly
        lo_c, hi_c = ref.bounds["C"]
        lo_r, hi_r = ref.bounds["rho"]
        lo_p, hi_p = ref.bounds["cos_phi"]
        alpha_loc = jnp.asarray(ref.alpha_loc)

        def model(y=y):
            c = numpyro.sample("C", dist.Uniform(lo_c, hi_c))
            rho = numpyro.sample(
                "rho", dist.TruncatedNormal(ref.rho_loc, ref.rho_scale, low=lo_r, high=hi_r)
            )
            cphi = numpyro.sample("cos_phi", dist.Uniform(lo_p, hi_p))
            with numpyro.plate("condition", alpha_loc.shape[0]):
                alpha = numpyro.sample("alpha_per_km", dist.LogNormal(alpha_loc, ref.alpha_scale))
            sig = numpyro.sample("sigma_obs", dist.HalfNormal(ref.sigma_scale))
            a = jnp.broadcast_to(jnp.log(c * rho * cphi) + k, y.shape)
            u = rmax_jit(a, 1e-3 * alpha[codes], y)
            with numpyro.plate("rows", y.shape[0]):
                numpyro.sample("log_range", dist.Normal(u, sig), obs=y)

        self.log_rmax = log_rmax
        self._bind(model)

    #: The observed site of the model (its per-row log-likelihood).
    OBSERVED = "log_range"

    def _bind(self, model) -> None:
        """The model's potential, its flat coordinates and the jitted helpers."""
        import jax
        import jax.numpy as jnp
        from jax.flatten_util import ravel_pytree
        from numpyro.infer import log_likelihood
        from numpyro.infer.util import initialize_model, unconstrain_fn

        self.model = model
        # numpyro's initialize_model, traced abstractly: evaluated eagerly it compiles
        # every numpyro op of the model one by one (seconds); its functions hold no tracer
        box = {}

        def init(key):
            box["info"] = initialize_model(key, model)
            return box["info"].param_info.z

        z = jax.eval_shape(init, jax.random.PRNGKey(0))
        self.potential_fn = box["info"].potential_fn
        self.postprocess_fn = box["info"].postprocess_fn
        flat, self.unravel = ravel_pytree(jax.tree.map(lambda v: jnp.zeros(v.shape, v.dtype), z))
        self.ndim = int(flat.shape[0])
        self._programs: dict = {}
        # each one program (numpyro run eagerly compiles op by op)
        self._unconstrain = jax.jit(lambda p: ravel_pytree(unconstrain_fn(model, (), {}, p))[0])
        self._log_density = jax.jit(lambda x: -self.potential_fn(self.unravel(x)))
        self._log_lik = jax.jit(lambda d: log_likelihood(model, d)[self.OBSERVED])

    # ---------------------------------------------------------------- density
    def unconstrained(self, c, rho, cphi, alpha, sig):
        """The flat unconstrained vector (numpyro's order) of one parameter point."""
        return self._unconstrain(self._params(c, rho, cphi, alpha, sig))

    def log_density(self, x):
        """The log posterior density (numpyro's, with its normalising constants) at the
        flat unconstrained ``x``, Jacobians included: ``-potential_fn`` (jitted)."""
        return self._log_density(x)

    def log_lik_rows(self, c, rho, cphi, alpha, sig) -> np.ndarray:
        """The model's per-row log-likelihood (numpyro's ``log_likelihood``) at one point."""
        draws = {k: np.asarray(v)[None] for k, v in self._params(c, rho, cphi, alpha, sig).items()}
        return np.asarray(self._log_lik(draws))[0]

    @staticmethod
    def _params(c, rho, cphi, alpha, sig) -> dict:
        return {
            "C": np.float64(c),
            "rho": np.float64(rho),
            "cos_phi": np.float64(cphi),
            "alpha_per_km": np.asarray(alpha, np.float64),
            "sigma_obs": np.float64(sig),
        }

    # ---------------------------------------------------------------- NUTS
    def program(
        self,
        *,
        chains: int,
        warmup: int,
        draws: int,
        dense_mass: bool = False,
        chain_method: str = "sequential",
        target_accept: float = 0.8,
    ):
        """``run(key) -> (constrained draws, leapfrog steps, divergences)``, one ``jax.jit``:
        draws {site: (chain, draw, ...)}, steps (chain, warmup + draw) and divergences
        (chain, draw). ``chain_method``: ``"sequential"`` (``lax.map``) or ``"vectorized"``
        (``vmap``), numpyro's names. numpyro's defaults otherwise (``target_accept`` 0.8,
        ``max_tree_depth`` 10)."""
        key = (chains, warmup, draws, bool(dense_mass), chain_method, float(target_accept))
        if key in self._programs:
            return self._programs[key]
        import jax
        from numpyro.infer.hmc import hmc

        if chain_method not in ("sequential", "vectorized"):
            raise ValueError(f"chain_method must be 'sequential' or 'vectorized': {chain_method!r}")
        init_kernel, sample_kernel = hmc(potential_fn=self.potential_fn, algo="NUTS")
        post = jax.vmap(jax.vmap(self.postprocess_fn))

        def one_chain(key):
            k_init, k_run = jax.random.split(key)
            x0 = jax.random.uniform(k_init, (self.ndim,), minval=-2.0, maxval=2.0)
            state = init_kernel(
                self.unravel(x0),
                warmup,
                dense_mass=dense_mass,
                target_accept_prob=target_accept,
                rng_key=k_run,
            )

            def step(s, _):
                s = sample_kernel(s)
                return s, (s.z, s.num_steps, s.diverging)

            _, rec = jax.lax.scan(step, state, None, length=warmup + draws)
            return rec

        @jax.jit
        def run(key):
            keys = jax.random.split(key, chains)
            if chain_method == "vectorized":
                z, steps, div = jax.vmap(one_chain)(keys)
            else:
                z, steps, div = jax.lax.map(one_chain, keys)
            z = jax.tree.map(lambda v: v[:, warmup:], z)
            return {k: post(z)[k] for k in self.SITES}, steps, div[:, warmup:]

        self._programs[key] = run
        return run


# ------------------------------------------------------------------ trial rows, problem (c)
def trials_z(scene_toml: Path, range_m: np.ndarray, c: float, rho: float, cphi: float):
    """z = N_f·(S/S_th − 1) at ranges ``range_m`` of the Kruapech scene, with C, ρ, cos φ
    given (K(21) for S/S_th = G(R)/G_req at the scene's own extinction): P_d = Φ(z) for
    Gaussian receiver noise of sd S_th/N_f. NumPy."""
    p = kruapech_constants(scene_toml) | {"C": c, "reflectance": rho, "cos_phi": cphi}
    _, _, rx, _ = _read(scene_toml)
    n_f = float(rx["threshold_factor"])
    l_req = math.log(p["min_signal"]) - math.log(p["tx_signal"])
    ratio = np.exp(log_gain_kruapech(p, np.asarray(range_m, float)) - l_req)
    return n_f * (ratio - 1.0)


def trials_pd(scene_toml: Path, range_m: np.ndarray, c: float, rho: float, cphi: float):
    """P_d = Φ(z) (:func:`trials_z`): NumPy/SciPy."""
    from scipy.special import ndtr

    return ndtr(trials_z(scene_toml, range_m, c, rho, cphi))


class TrialRows:
    """Reference problem (c)'s trial rows (``range_m``, ``shots``, ``detections``) and
    priors (C, ρ, cos φ), read from the CSV and the TOML; the per-row log-likelihood
    ``log Binomial(k; n, P_d(R))`` in NumPy/SciPy (:func:`trials_pd`)."""

    def __init__(self, scene_toml: Path, data_csv: Path, priors_toml: Path):
        self.scene_toml = Path(scene_toml)
        with open(data_csv, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(ln for ln in f if not ln.startswith("#")))
        self.range_m = np.array([float(r["range_m"]) for r in rows])
        self.shots = np.array([float(r["shots"]) for r in rows])
        self.detections = np.array([float(r["detections"]) for r in rows])
        pri = tomllib.loads(Path(priors_toml).read_text(encoding="utf-8"))["priors"]
        self.bounds = {k: (pri[k]["low"], pri[k]["high"]) for k in ("C", "rho", "cos_phi")}
        self.rho_loc, self.rho_scale = pri["rho"]["loc"], pri["rho"]["scale"]

    def log_lik_rows(self, c, rho, cphi) -> np.ndarray:
        """log C(n, k) + k·log Φ(z) + (n − k)·log Φ(−z): SciPy's ``log_ndtr`` keeps both
        tails (``binom.logpmf`` at P_d rounded to 1 gives −inf)."""
        from scipy.special import gammaln, log_ndtr

        z = trials_z(self.scene_toml, self.range_m, c, rho, cphi)
        n, k = self.shots, self.detections
        log_choose = gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1)
        return log_choose + k * log_ndtr(z) + (n - k) * log_ndtr(-z)


class NumpyroTrialsPeer(NumpyroPeer):
    """Reference problem (c) as a numpyro user would write it: no lrfcal code.

    ``C ~ Uniform``, ``rho ~ TruncatedNormal``, ``cos_phi ~ Uniform`` (the TOML's) and
    ``detections ~ Binomial(shots, P_d(range))`` with P_d = Φ(N_f·(S/S_th − 1)) from
    K(21) at the scene's extinction, as logits log Φ(z) − log Φ(−z) (no root: the ranges
    are given). NUTS as :meth:`NumpyroPeer.program`."""

    SITES = ("C", "rho", "cos_phi")
    OBSERVED = "detections"

    def __init__(self, scene_toml: Path, data_csv: Path, priors_toml: Path):
        import jax.numpy as jnp
        import numpyro
        import numpyro.distributions as dist
        from jax.scipy.special import log_ndtr

        ref = TrialRows(scene_toml, data_csv, priors_toml)
        self.ref = ref
        p = kruapech_constants(scene_toml)
        _, _, rx, _ = _read(scene_toml)
        n_f = float(rx["threshold_factor"])
        l_req = math.log(p["min_signal"]) - math.log(p["tx_signal"])
        r = jnp.asarray(ref.range_m)
        # K(21) without C·ρ·cos φ: log(η_t η_r D²/8) − 2 log R + log(1 − e^−x) − 2σR
        x = 2.0 * p["radius_m"] ** 2 / (p["divergence_rad"] * r) ** 2
        rest = (
            math.log(p["eta_tx"] * p["eta_rx"] * p["aperture_m"] ** 2 / 8.0)
            - 2.0 * jnp.log(r)
            + jnp.log(-jnp.expm1(-x))
            - 2.0 * p["extinction_per_m"] * r
            - l_req
        )
        shots, k = jnp.asarray(ref.shots), jnp.asarray(ref.detections)
        lo_c, hi_c = ref.bounds["C"]
        lo_r, hi_r = ref.bounds["rho"]
        lo_p, hi_p = ref.bounds["cos_phi"]

        def model():
            c = numpyro.sample("C", dist.Uniform(lo_c, hi_c))
            rho = numpyro.sample(
                "rho", dist.TruncatedNormal(ref.rho_loc, ref.rho_scale, low=lo_r, high=hi_r)
            )
            cphi = numpyro.sample("cos_phi", dist.Uniform(lo_p, hi_p))
            z = n_f * (jnp.exp(jnp.log(c * rho * cphi) + rest) - 1.0)
            with numpyro.plate("rows", r.shape[0]):
                numpyro.sample(
                    "detections", dist.Binomial(shots, logits=log_ndtr(z) - log_ndtr(-z)), obs=k
                )

        self._bind(model)

    def unconstrained(self, c, rho, cphi):
        return self._unconstrain(self._params(c, rho, cphi))

    def log_lik_rows(self, c, rho, cphi) -> np.ndarray:
        draws = {k: np.asarray(v)[None] for k, v in self._params(c, rho, cphi).items()}
        return np.asarray(self._log_lik(draws))[0]

    @staticmethod
    def _params(c, rho, cphi) -> dict:
        return {"C": np.float64(c), "rho": np.float64(rho), "cos_phi": np.float64(cphi)}
