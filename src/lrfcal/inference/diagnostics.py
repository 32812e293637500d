"""The diagnostics gate and the identifiability report, on arviz 1.x.

Gate thresholds (Vehtari et al. 2021, "Rank-normalization, folding, and localization"):
R-hat ≤ 1.01, bulk and tail ESS ≥ 100 per chain (400 for 4 chains), no divergent
transition, E-BFMI ≥ 0.3 in every chain. emcee has no divergences or energy, and its
walkers are not independent chains: its gate is the autocorrelation ESS ≥ 400 (R-hat
across walkers is reported, not gated). MAP/Laplace has no sampling diagnostics: the gate says so.
"""

from __future__ import annotations

import json

import arviz_stats as az
import numpy as np
from arviz_stats.base import array_stats
from arviz_stats.validate import validate_ci_prob
from scipy.fftpack import next_fast_len  # arviz_stats' FFT length (5-smooth)
from scipy.special import ndtri

from lrfcal.scene.parameters import REPORTED_VARIABLES, RIDGE_PARAMETERS

__all__ = [
    "gate",
    "gate_failures",
    "gate_status",
    "identifiability",
    "format_report",
    "summary_table",
    "RHAT_MAX",
    "ESS_PER_CHAIN",
    "EBFMI_MIN",
]

RHAT_MAX = 1.01
ESS_PER_CHAIN = 100
EBFMI_MIN = 0.3


def _vars(dt) -> list[str]:
    post = dt["posterior"]
    return [v for v in REPORTED_VARIABLES if v in post.data_vars and post[v].ndim <= 3]


def _settings(dt) -> dict:
    return json.loads(dt.attrs.get("sampler_settings", "{}"))


def _nanmax(x) -> float:
    """max over the finite entries; NaN (without numpy's all-NaN warning) if none."""
    x = np.asarray(x, float)
    x = x[~np.isnan(x)]
    return float(x.max()) if x.size else float("nan")


def _stacked(post, names: list[str]) -> tuple[np.ndarray, list[int]]:
    """Every entry of every variable in one (chain, draw, entry) array, and the number
    of entries of each variable."""
    arrays = [np.asarray(post[v].values, float) for v in names]
    flat = [a.reshape(a.shape[0], a.shape[1], -1) for a in arrays]
    return np.concatenate(flat, axis=2), [f.shape[2] for f in flat]


def _by_variable(names: list[str], sizes: list[int], values) -> dict[str, np.ndarray]:
    """{variable: its entries' values} from one value per stacked entry."""
    return dict(zip(names, np.split(np.asarray(values), np.cumsum(sizes)[:-1]), strict=True))


# ---- vectorised R-hat / ESS (arviz_stats' rank R-hat, bulk and tail ESS) ----------
#
# The same numbers as ``array_stats.rhat`` (method "rank") and ``array_stats.ess``
# (methods "bulk" and "tail"), computed for every entry at once: one argsort per
# ranking, one batched FFT for the autocovariances, and Geyer's truncation as array
# operations. The order of every floating-point operation is arviz_stats' (numpy's
# pairwise sums over the same rows, the running minimum of the monotone sequence, the
# truncated sum as ``np.sum`` forms it), so the results are arviz's bit for bit (a test
# checks them against arviz_stats 1.x).


def _entries(ary) -> tuple[np.ndarray, tuple[int, ...]]:
    """(chain, draw, *entry) -> contiguous (entry, chain, draw) float64, entry shape."""
    ary = np.asarray(ary, dtype=float)
    shape = ary.shape[2:]
    x = ary.reshape(ary.shape[0], ary.shape[1], -1)
    return np.ascontiguousarray(np.moveaxis(x, 2, 0)), shape


def _valid(x: np.ndarray, min_chains: int) -> np.ndarray | None:
    """arviz's ``not_valid``, inverted: per entry, False where it holds a NaN; None where
    the shape is too small for every entry (fewer than ``min_chains`` chains or 4
    draws, or no entry)."""
    if x.shape[0] == 0 or x.shape[1] < min_chains or x.shape[2] < 4:
        return None
    return ~np.isnan(x).any(axis=(1, 2))


def _split(x: np.ndarray) -> np.ndarray:
    """(E, chain, draw) -> (E, 2 chain, draw // 2): first and last halves of each chain
    (the middle draw of an odd count is dropped), as arviz's ``_split_chains``."""
    half = x.shape[2] // 2
    return np.concatenate((x[:, :, :half], x[:, :, x.shape[2] - half :]), axis=1)


def _z_scale(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rank-normalise each entry over all its chains and draws, as arviz's ``_z_scale``:
    average ranks for ties (``rankdata(method="average", nan_policy="omit")``: NaN
    stays NaN), Blom's offset c = 3/8, the normal quantile (``ndtri``, which
    ``norm.ppf`` calls). Returns z (the shape of x) and each entry's sorted values.

    An average rank is (first + last) / 2 + 1 over the 0-based sorted positions of its
    run of ties: a half-integer, so z is a table of ndtri at the 2 size - 1 possible
    ranks, looked up by first + last (the same floats as ranking each entry)."""
    e = x.shape[0]
    flat = x.reshape(e, -1)
    size = flat.shape[1]
    order = np.argsort(flat, axis=1)
    s = np.take_along_axis(flat, order, axis=1)
    starts = np.ones(s.shape, bool)  # a sorted value that starts a run of ties
    np.not_equal(s[:, 1:], s[:, :-1], out=starts[:, 1:])  # NaN sort last, each alone
    starts = starts.ravel()
    first = np.flatnonzero(starts)  # runs never cross entries: each row starts one
    last = np.append(first[1:], starts.size) - 1
    key = (first + last - 2 * (first // size) * size)[np.cumsum(starts) - 1]
    c = 3 / 8
    table = ndtri((np.arange(2 * size - 1) / 2 + 1 - c) / (size - 2 * c + 1))
    z_sorted = table[key].reshape(e, size)
    z_sorted[np.isnan(s)] = np.nan
    z = np.empty_like(z_sorted)
    np.put_along_axis(z, order, z_sorted, axis=1)
    return z.reshape(x.shape), s


def _rhat_core(z: np.ndarray) -> np.ndarray:
    """Gelman-Rubin R-hat of each (chain, draw) entry of ``z`` (arviz's ``_rhat``)."""
    n = z.shape[2]
    chain_mean = np.mean(z, axis=2)
    chain_var = np.var(z, axis=2, ddof=1)
    between = n * np.var(chain_mean, axis=1, ddof=1)
    within = np.mean(chain_var, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):  # 0/0: a constant entry
        return np.sqrt((between / within + n - 1) / n)


def _autocov(y: np.ndarray) -> np.ndarray:
    """Autocovariance at every lag along the last axis (arviz's FFT ``autocov``)."""
    n = y.shape[-1]
    m = next_fast_len(2 * n)
    y = y - y.mean(-1, keepdims=True)
    f = np.fft.rfft(y, n=m, axis=-1)
    f *= np.conjugate(f)
    cov = np.fft.irfft(f, n=m, axis=-1)[..., :n]
    cov /= n
    return cov


#: Series per FFT batch in :func:`_ess_core`: bounds its memory (a batch of 512 series of
#: 8 split chains x 500 draws holds ~35 MB of spectra) for posteriors with thousands of
#: entries; reference problem (a)'s 24 series are one batch.
_ESS_BATCH = 512


def _ess_core(y: np.ndarray) -> np.ndarray:
    """ESS of each (chain, draw) entry of ``y``, in batches of :data:`_ESS_BATCH` entries
    (each entry's ESS is its own: the batches change no bit)."""
    if len(y) <= _ESS_BATCH:
        return _ess_batch(y)
    return np.concatenate([_ess_batch(y[i : i + _ESS_BATCH]) for i in range(0, len(y), _ESS_BATCH)])


def _ess_batch(y: np.ndarray) -> np.ndarray:
    """ESS of each (chain, draw) entry of ``y`` (arviz's ``_ess``): Geyer's initial
    positive sequence on the FFT autocorrelations, his initial monotone sequence, the
    floor tau >= 1/log10(ess), ess = chains·draws for a constant entry, NaN if the
    autocorrelations that enter are."""
    e, n_chain, n_draw = y.shape
    size = n_chain * n_draw
    const = (y.max(axis=(1, 2)) - y.min(axis=(1, 2))) < np.finfo(float).resolution
    acov = _autocov(y)
    # mean over chains at each lag, as np.mean(acov[:, k]): contiguous rows of chains
    mean_acov = np.mean(np.ascontiguousarray(acov.transpose(0, 2, 1)), axis=2)
    mean_var = mean_acov[:, 0] * n_draw / (n_draw - 1.0)
    var_plus = mean_var * (n_draw - 1.0) / n_draw
    if n_chain > 1:
        var_plus = var_plus + np.var(np.mean(y, axis=2), axis=1, ddof=1)
    with np.errstate(invalid="ignore", divide="ignore"):  # 0/0: a constant entry
        rho = 1.0 - (mean_var[:, None] - mean_acov) / var_plus[:, None]

    # Geyer's initial positive sequence. Pair j >= 1 is (rho[2j], rho[2j+1]), pair 0 is
    # (1, rho[1]); the loop visits pair j while 2j - 1 < n_draw - 3 and every earlier
    # pair sum is > 0: J pairs in all. Pair J is kept if its sum is >= 0 (its even
    # term also when > 0); the monotone sequence then caps pairs 1..J-1 at the running
    # minimum of the pair sums (a capped pair's halves sum to that minimum exactly).
    jmax = max((n_draw - 3) // 2, 0)
    jj = np.arange(1, jmax + 1)
    even, odd = rho[:, 2 * jj], rho[:, 2 * jj + 1]
    pair = np.empty((e, jmax + 1))
    pair[:, 0] = 1.0 + rho[:, 1]
    pair[:, 1:] = even + odd
    positive = np.zeros((e, jmax + 1), bool)  # a False after the last pair: J <= jmax
    positive[:, :jmax] = pair[:, :jmax] > 0.0
    n_pairs = np.argmin(positive, axis=1)  # the first pair sum that is not > 0
    running_min = np.minimum.accumulate(pair, axis=1)[:, :-1]
    inside = jj < n_pairs[:, None]
    capped = inside & (pair[:, 1:] > running_min)
    half = running_min / 2.0
    at_end = jj == n_pairs[:, None]
    kept = at_end & (pair[:, 1:] >= 0)
    rho_t = np.zeros((e, n_draw + 1))  # column 0: a zero before each row (see below)
    rho_t[:, 1] = 1.0
    rho_t[:, 2] = rho[:, 1]
    rho_t[:, 1 + 2 * jj] = np.where(
        inside, np.where(capped, half, even), np.where(kept | (at_end & (even > 0)), even, 0.0)
    )
    rho_t[:, 2 + 2 * jj] = np.where(inside, np.where(capped, half, odd), np.where(kept, odd, 0.0))

    # tau = -1 + 2 sum(rho_t[:2J]) + rho_t[2J]; np.sum adds its row pairwise onto 0,
    # reduceat adds onto the row's first element: the leading zero makes them one sum
    width = n_draw + 1
    starts = np.arange(e) * width
    bounds = np.stack((starts, starts + 1 + 2 * n_pairs), axis=1).ravel()
    head = np.add.reduceat(rho_t.ravel(), bounds)[::2]
    tail = rho_t[np.arange(e), 1 + 2 * n_pairs]
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = -1.0 + 2.0 * head + tail
        floor = 1 / np.log10(size)
        tau = np.where(floor > tau, floor, tau)  # max(tau, floor), NaN kept
        ess = size / tau
    ess = np.where(np.isnan(rho_t[:, 1:]).any(axis=1), np.nan, ess)
    return np.where(const, float(size), ess)


def _rhat_from(split: np.ndarray, z: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rank R-hat from the split chains, their z-scale and sorted values: the larger of
    the bulk and the folded (|draw - median|) R-hat, as Python's max takes it."""
    n = s.shape[1]  # even: 2 chains x half
    med = (s[:, n // 2 - 1] + s[:, n // 2]) / 2  # np.median of the split chains
    bulk = _rhat_core(z)
    tail = _rhat_core(_z_scale(np.abs(split - med[:, None, None]))[0])
    return np.where(tail > bulk, tail, bulk)  # max(bulk, tail): a NaN bulk stays


def _tail_indicators(x: np.ndarray, prob: float) -> np.ndarray:
    """(2E, 2 chain, draw // 2): the split-chain indicators draw <= q of each entry at
    its (1 - prob) and prob quantiles (numpy's "linear" method over all its draws)."""
    low, high = sorted((prob, 1 - prob))
    q = np.quantile(x.reshape(x.shape[0], -1), [low, high], axis=1)  # (2, E)
    return _split((x[None] <= q[:, :, None, None]).reshape(-1, *x.shape[1:]).astype(float))


def _tail_min(ess: np.ndarray) -> np.ndarray:
    """min(low, high) of the two quantiles' ESS (rows 0..E-1, E..2E-1), as Python's."""
    low, high = np.split(ess, 2)
    return np.where(high < low, high, low)


def _sampling_statistics(ary, prob: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rank-normalised split R-hat, the max of bulk and folded; bulk ESS; tail ESS at
    ``prob``) of each entry of a (chain, draw, entry) array, as arviz_stats'
    ``array_stats.rhat`` / ``ess(method="bulk" | "tail")`` give them, in one pass: the
    bulk ranking is shared by R-hat and bulk ESS, and the three ESS run as one batch."""
    x, shape = _entries(ary)
    ok = _valid(x, min_chains=1)
    if ok is None:
        return tuple(np.full(shape, np.nan) for _ in range(3))
    e = x.shape[0]
    x = np.where(ok[:, None, None], x, 0.0)
    split = _split(x)
    z, s = _z_scale(split)
    if x.shape[1] >= 2:
        rhat = np.where(ok, _rhat_from(split, z, s), np.nan)
    else:
        rhat = np.full(e, np.nan)
    ess = _ess_core(np.concatenate((z, _tail_indicators(x, prob))))
    bulk = np.where(ok, ess[:e], np.nan)
    tail = np.where(ok, _tail_min(ess[e:]), np.nan)
    return rhat.reshape(shape), bulk.reshape(shape), tail.reshape(shape)


def _nanmin(x) -> float:
    x = np.asarray(x, float)
    x = x[~np.isnan(x)]
    return float(x.min()) if x.size else float("nan")


def _map_gate(dt, post) -> dict:
    """MAP/Laplace: no sampling diagnostics, but the search must have converged and the
    Laplace draws must be finite (a Hessian that is not positive definite at the mode
    means a direction that neither the data nor the priors pin down)."""
    failures = []
    start = json.loads(dt.attrs.get("map_start", "{}"))
    if start and not start.get("converged", True):
        failures.append(
            f"the MAP search did not converge in {start.get('steps')} BFGS steps: "
            "there may be no mode (use NUTS)"
        )
    if not start.get("laplace_positive_definite", True):
        failures.append(
            "the Laplace covariance is not positive definite: the curvature at the mode "
            "does not pin every direction down (use NUTS)"
        )
    bad = [v for v in _vars(dt) if not np.all(np.isfinite(post[v].values))]
    if bad:
        failures.append(
            f"non-finite Laplace draws of {', '.join(bad)}: the curvature at the mode does "
            "not pin them down (use NUTS)"
        )
    return {
        "passed": not failures,
        "failures": failures,
        "checks": {},
        "note": "MAP/Laplace: no sampling diagnostics (a point estimate with a Gaussian "
        "approximation, not a posterior sample)",
    }


def gate(dt) -> dict:
    """Check the sampler; returns {"passed": bool, "failures": [...], "checks": {...}}."""
    st = _settings(dt)
    sampler = st.get("sampler", "nuts")
    post = dt["posterior"].to_dataset()
    nchain = post.sizes["chain"]
    checks, failures = {}, []
    if sampler == "map":
        return _map_gate(dt, post)
    names = _vars(dt)
    # the numbers az.rhat / az.ess (tail: at az.ess's default prob) give through
    # xarray, for all entries at once
    stacked, sizes = _stacked(post, names)
    values = _sampling_statistics(stacked, validate_ci_prob(None))
    rhat = _by_variable(names, sizes, values[0])
    rmax = max(_nanmax(rhat[v]) for v in names)
    checks["rhat_max"] = rmax
    # emcee's walkers are not independent chains: R-hat across them is only indicative,
    # and the autocorrelation ESS below is the honest check.
    if sampler != "emcee" and nchain < 2:
        failures.append("R-hat needs 2 or more chains (ran 1): convergence not checked")
    elif sampler != "emcee" and not rmax <= RHAT_MAX:
        worst = max(names, key=lambda v: _nanmax(rhat[v]))
        failures.append(f"R-hat {rmax:.3f} > {RHAT_MAX} (worst: {worst}): chains disagree")
    need = ESS_PER_CHAIN * (nchain if sampler != "emcee" else 4)
    if sampler == "emcee":
        ess_ac = json.loads(dt.attrs.get("emcee_ess", "[]"))
        emin = float(min(ess_ac)) if ess_ac else float("nan")
        checks["ess_autocorr_min"] = emin
        if not emin >= need:
            failures.append(f"autocorrelation ESS {emin:.0f} < {need}: run longer")
    for method, ess_values in zip(("bulk", "tail"), values[1:], strict=True):
        ess = _by_variable(names, sizes, ess_values)
        emin = min(_nanmin(ess[v]) for v in names)
        checks[f"ess_{method}_min"] = emin
        if sampler != "emcee" and not emin >= need:
            worst = min(names, key=lambda v: _nanmin(ess[v]))
            failures.append(
                f"{method} ESS {emin:.0f} < {need} ({ESS_PER_CHAIN} per chain; "
                f"worst: {worst}): too few effective draws"
            )
    if "sample_stats" in dt.children and "diverging" in dt["sample_stats"].data_vars:
        ss = dt["sample_stats"].to_dataset()
        ndiv = int(ss["diverging"].sum())
        checks["divergences"] = ndiv
        if ndiv:
            failures.append(
                f"{ndiv} divergent transitions: the posterior geometry defeats the "
                "step size (raise target_accept or reparameterise)"
            )
        energy = np.asarray(ss["energy"].values, float)  # (chain, draw)
        bf = np.atleast_1d(np.asarray(array_stats.bfmi(energy, chain_axis=0, draw_axis=1)))
        checks["ebfmi_min"] = float(np.min(bf))
        if not np.min(bf) >= EBFMI_MIN:
            failures.append(
                f"E-BFMI {np.min(bf):.2f} < {EBFMI_MIN}: momentum resampling "
                "explores the energy poorly (heavy tails?)"
            )
    return {"passed": not failures, "failures": failures, "checks": checks}


def gate_failures(dt) -> list[str]:
    """The checks of :func:`gate` that ``dt``'s draws fail, in words (empty: passed).

    The gate is computed from the draws themselves (not read from ``attrs["gate"]``), so
    a posterior cut to fewer draws or chains is judged on what it holds."""
    return list(gate(dt)["failures"])


def gate_status(dt) -> str:
    """:func:`gate` in one line, for an output's attributes: ``"passed"``, or
    ``"failed: <check>; <check>"``; a MAP/Laplace fit says so after its verdict."""
    g = gate(dt)
    head = "passed" if g["passed"] else "failed: " + "; ".join(g["failures"])
    return f"{head} ({g['note']})" if g.get("note") else head


def verdict(name: str, contraction: float, context: dict) -> str:
    """What a contraction says, in words. ``context``: the ``ridge`` components that are
    free, ``n_obs`` and whether the sampler ``gate_failed`` (see :func:`identifiability`).

    A parameter the data cannot separate is reported as such: with two or more of C, ρ,
    cos φ free, the data constrain only their product, so a component's contraction
    comes from the product and the other priors, not from the data seeing it; with a
    failed gate the draws are not a posterior sample; a scatter needs two rows.
    """
    # what the data structurally cannot tell comes first: no sampler fixes it
    if name == "sigma_obs" and context.get("n_obs", 2) < 2:
        return "not identified: one row cannot set a scatter"
    if context.get("n_obs", 2) < 2 and name != "log_identified":
        return "not separable: one row fixes only one combination of the parameters"
    if name in RIDGE_PARAMETERS and len(context.get("ridge", ())) >= 2:
        return "not separable: the data constrain only C·ρ·cos φ"
    if not np.isfinite(contraction):
        return "undetermined: posterior spread not finite"
    if context.get("gate_failed"):
        return "not assessed: the sampler gate failed"
    if contraction > 0.5:
        return "data"
    return "mostly prior" if contraction < 0.1 else "partly data"


def identifiability(dt) -> dict:
    """Per parameter: prior and posterior mean/sd, contraction 1 - var_post/var_prior and
    its verdict in words (:func:`verdict`); posterior correlations among C, rho, cos_phi;
    the identified log(C·ρ·cos φ); ``n_obs``, the free ``ridge`` components and
    ``gate_failed``."""
    post = dt["posterior"].to_dataset()
    prior = dt["prior"].to_dataset() if "prior" in dt.children else None
    out = {"parameters": {}, "correlation": {}}
    n_draws = post.sizes["chain"] * post.sizes["draw"]
    if "observed_data" in dt.children and dt["observed_data"].data_vars:
        od = dt["observed_data"]  # one dimension per row kind
        out["n_obs"] = sum(int(od.sizes.get(k, 0)) for k in ("point", "censored", "trial"))
    elif "constant_data" in dt.children and "row_kind" in dt["constant_data"].data_vars:
        out["n_obs"] = int(dt["constant_data"]["row_kind"].size)  # one dimension obs
    out["ridge"] = [v for v in RIDGE_PARAMETERS if v in post.data_vars]
    g = json.loads(dt.attrs["gate"]) if "gate" in dt.attrs else gate(dt)
    out["gate_failed"] = not g["passed"]
    for v in _vars(dt):
        x = post[v].values.reshape(n_draws, -1)
        with np.errstate(all="ignore"):  # a Laplace fit with an infinite variance: inf ± nan
            entry = {"post_mean": x.mean(0).tolist(), "post_sd": x.std(0).tolist()}
        if prior is not None and v in prior.data_vars and n_draws > 1:
            y = prior[v].values.reshape(prior.sizes["chain"] * prior.sizes["draw"], -1)
            entry["prior_mean"] = y.mean(0).tolist()
            entry["prior_sd"] = y.std(0).tolist()
            with np.errstate(all="ignore"):
                entry["contraction"] = (1.0 - x.var(0) / y.var(0)).tolist()
            entry["verdict"] = [verdict(v, c, out) for c in entry["contraction"]]
        dims = [d for d in post[v].dims if d not in ("chain", "draw")]
        if dims:
            entry["coords"] = [str(c) for c in post[v].coords[dims[0]].values]
            entry["dim"] = dims[0]
        out["parameters"][v] = entry
    comps = [v for v in RIDGE_PARAMETERS if v in post.data_vars and post[v].ndim == 2]
    if len(comps) >= 2 and n_draws > 2:
        m = np.stack([np.log(post[v].values.ravel()) for v in comps])
        cc = np.corrcoef(m)
        out["correlation"] = {
            f"log {a} ~ log {b}": float(cc[i, j])
            for i, a in enumerate(comps)
            for j, b in enumerate(comps)
            if j > i
        }
    return out


def summary_table(dt) -> str:
    """arviz summary (mean, sd, 90 % interval, ESS, R-hat) as text."""
    names = _vars(dt)
    # non-finite draws (a failed Laplace fit, which the gate reports) print as inf/nan
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        s = az.summary(dt, var_names=names, ci_prob=0.9)
    return s.to_string()


def format_report(dt) -> str:
    """The text printed after every calibration: summary, gate, identifiability."""
    lines = ["Posterior summary (90 % intervals):", summary_table(dt), ""]
    g = json.loads(dt.attrs["gate"]) if "gate" in dt.attrs else gate(dt)
    if g.get("note"):
        lines.append(f"Gate: {g['note']}")
    elif g["passed"]:
        c = g["checks"]
        lines.append(
            "Gate: PASSED (R-hat ≤ 1.01, ESS ≥ 100/chain"
            + (", 0 divergences, E-BFMI ≥ 0.3" if "divergences" in c else "")
            + ")"
        )
    else:
        lines.append("Gate: FAILED")
        lines += [f"  - {f}" for f in g["failures"]]
    ident = (
        json.loads(dt.attrs["identifiability"])
        if "identifiability" in dt.attrs
        else identifiability(dt)
    )
    lines.append("")
    lines.append(
        "Identifiability (contraction = 1 - var_post/var_prior; ~0: the prior speaks,"
        " ~1: the data do):"
    )
    if ident.get("n_obs") == 1:
        lines.append(
            "  note: 1 observation: the data fix at most one combination of the parameters"
        )
    for v, e in ident["parameters"].items():
        if "contraction" not in e:
            continue
        coords = e.get("coords") or [""]
        for i, c in enumerate(coords):
            lab = f"{v}[{c}]" if c else v
            said = (e.get("verdict") or [verdict(v, e["contraction"][i], ident)] * len(coords))[i]
            lines.append(
                f"  {lab:<24} prior {e['prior_mean'][i]:.4g}±{e['prior_sd'][i]:.3g}"
                f"  post {e['post_mean'][i]:.4g}±{e['post_sd'][i]:.3g}"
                f"  contraction {e['contraction'][i]:+.2f} ({said})"
            )
    if "log_identified" in ident["parameters"]:
        e = ident["parameters"]["log_identified"]
        if len(e["post_mean"]) == 1:
            lines.append(
                f"  identified log(C·ρ·cos φ) = {e['post_mean'][0]:.4f} ± "
                f"{e['post_sd'][0]:.4f}  (C·ρ·cos φ = {np.exp(e['post_mean'][0]):.4g})"
            )
    for k, r in ident.get("correlation", {}).items():
        lines.append(f"  corr({k}) = {r:+.2f}")
    return "\n".join(lines)
