"""The customer-facing calibration report notebook (``lrfcal report``); its first
cell holds the parameters (posterior path or "fit now", scene, data, priors, draws)."""

from __future__ import annotations

from nbformat.v4 import new_code_cell, new_markdown_cell

from lrfcal.notebook_cells import SETUP, build_notebook, params_cell

__all__ = ["REPORT_DEFAULTS", "calibration_report"]

REPORT_DEFAULTS = {
    "posterior_path": "fit now",
    "scene_path": "models/kruapech2010.toml",
    "data_path": "data/ref_a_kruapech_visibility.csv",
    "priors_path": "models/kruapech2010_priors.toml",
    "seed": 0,
    "chains": 4,
    "warmup": 500,
    "draws": 1000,
    "forecast_visibility_km": [3.0, 5.0, 10.0, 20.0],
    "ranges_km": [0.5, 6.0, 0.1],
    "pd": 0.9,
    "credibility": 0.95,
    "figure_path": None,
}


def calibration_report(**params):
    """The customer-facing calibration report (9 sections).

    Size: the notebook's cells are literal text, in reading order; split, one
    document would be scattered over several functions.
    """
    p = dict(REPORT_DEFAULTS)
    unknown = set(params) - set(p)
    if unknown:
        raise TypeError(f"unknown report parameter(s): {', '.join(sorted(unknown))}")
    if params.get("posterior_path", "fit now") != "fit now":
        # a given posterior brings its own scene text and data path
        p.update(scene_path=None, data_path=None, priors_path=None)
    p.update({k: v for k, v in params.items() if v is not None or k == "figure_path"})
    md, code = new_markdown_cell, new_code_cell
    cells = [
        md(
            "# LRF calibration report\n\nBayesian calibration of a laser rangefinder's range "
            "performance with **lrfcal**: what the data pinned down, what came only from the "
            "priors, and what the system will do."
        ),
        params_cell(p),
        code(
            SETUP
            + """
from lrfcal import report
from lrfcal.forecast import forecast, format_forecast, posterior_draws, scene_from_posterior
from lrfcal.forecast_io import detection_model_note
from lrfcal.inference.diagnostics import identifiability, summary_table
from lrfcal.provenance import posterior_data_path
from lrfcal import plots

if posterior_path == "fit now":
    scene = lrfcal.load_scene(scene_path)
    obs = lrfcal.load_observations(data_path)
    priors = lrfcal.load_priors(priors_path) if priors_path else None
    post = lrfcal.calibrate(scene, obs, priors, chains=chains, warmup=warmup, draws=draws,
                            seed=seed, progress=False)
else:
    post = lrfcal.read_posterior(posterior_path)
    scene = lrfcal.load_scene(scene_path) if scene_path else scene_from_posterior(post)
    data_path = data_path or posterior_data_path(post)"""
        ),
        md("## 1. The system and the scene"),
        code("""display(Markdown(f"**Scene** `{scene.name}` from `{scene.config.source_path}`"))
display(Markdown("**Effects simulated** (nothing else is computed): " +
                 ", ".join(f"`{e}`" for e in scene.effects)))
display(Markdown(report.scene_table(scene)))
r = lrfcal.max_range(scene)
display(Markdown(f"Nominal R_max of the scene file: **{float(r.range_m):.0f} m**"))"""),
        md("## 2. The data"),
        code("""print("rows by kind:", {k: int(v) for k, v in zip(
    ("point", "censored", "trial"), np.bincount(post["constant_data"]["row_kind"].values,
    minlength=3))})
fig = report.plot_observations(post); plt.show()"""),
        md("## 3. Prior predictive check"),
        code("fig = report.plot_prior_predictive(post); plt.show()"),
        md("## 4. Sampler diagnostics"),
        code("""display(Markdown("**Gate verdict.** " + report.gate_verdict(post)))
print(summary_table(post))
fig = report.plot_traces(post); plt.show()"""),
        md(
            "## 5. Posterior against prior, and identifiability\n\nContraction = 1 − "
            "var_post/var_prior: near 0 the prior speaks, near 1 the data do. Range data "
            "identify the product C·ρ·cos φ (and α), not its factors."
        ),
        code("""ident = identifiability(post)
rows = ["| parameter | prior mean ± sd | posterior mean ± sd | contraction |", "|---|---|---|---|"]
for v, e in ident["parameters"].items():
    for i, c in enumerate(e.get("coords") or [""]):
        if "contraction" in e:
            rows.append(f"| {v}{'['+c+']' if c else ''} | {e['prior_mean'][i]:.4g} ± "
                        f"{e['prior_sd'][i]:.3g} | {e['post_mean'][i]:.4g} ± "
                        f"{e['post_sd'][i]:.3g} | {e['contraction'][i]:+.2f} |")
display(Markdown("\\n".join(rows)))
for k, v in ident.get("correlation", {}).items():
    print(f"posterior correlation {k}: {v:+.2f}")
fig = report.plot_prior_vs_posterior(post); plt.show()"""),
        md("## 6. Posterior predictive check"),
        code("fig = report.plot_ppc(post); plt.show()"),
        md("## 7. Forecasts"),
        code("""lo, hi, step = ranges_km
ranges = np.arange(lo, hi + 0.5 * step, step) * 1e3
fc = forecast(post, scene, ranges, p=pd, credibility=credibility,
              visibility_km=forecast_visibility_km)
display(Markdown(detection_model_note(fc)))
print(format_forecast(fc))
fig = plots.plot_forecast_summary(fc)
if figure_path:
    plots.save_figure(plots.plot_forecast_summary(fc), figure_path)
plt.show()"""),
        md(
            "## 8. Uncertainty budget\n\nFirst-order Sobol indices of log R_max from the "
            "posterior draws (given-data estimator). Correlated inputs (the ridge) need not "
            "add to 1; the identified combination is shown as an input of its own."
        ),
        code("fig = plots.plot_budget(fc); plt.show()"),
        md("## 9. Reproducibility"),
        code("""display(Markdown(report.reproducibility(post, {"scene file": scene_path,
                                                 "data file": data_path,
                                                 "priors file": priors_path})))"""),
    ]
    return build_notebook(cells, "Calibration report")
