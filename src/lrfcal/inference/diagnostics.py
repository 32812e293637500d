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


def _per_variable(post, names: list[str], stat, **kw) -> dict[str, np.ndarray]:
    """``stat`` (an arviz-stats array function: rhat, ess) of every entry of every
    variable in one call on the stacked (chain, draw, entry) array: the numbers
    ``az.rhat`` / ``az.ess`` give through xarray, without one xarray object per
    variable. Returns {variable: its entries' values}."""
    arrays = [np.asarray(post[v].values, float) for v in names]
    flat = [a.reshape(a.shape[0], a.shape[1], -1) for a in arrays]
    sizes = [f.shape[2] for f in flat]
    out = np.asarray(stat(np.concatenate(flat, axis=2), chain_axis=0, draw_axis=1, **kw))
    return dict(zip(names, np.split(out, np.cumsum(sizes)[:-1]), strict=True))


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
    rhat = _per_variable(post, names, array_stats.rhat)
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
    for method in ("bulk", "tail"):
        prob = {"prob": validate_ci_prob(None)} if method == "tail" else {}  # as az.ess
        ess = _per_variable(post, names, array_stats.ess, method=method, **prob)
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
