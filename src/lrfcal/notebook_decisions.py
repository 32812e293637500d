"""The ``decisions.ipynb`` notebook: from a forecast to four decisions, on reference
problem (a) (design for a requirement, site availability over a climatology, the next
trial to run, model comparison). Built like the other notebooks (:mod:`lrfcal.notebooks`);
its first cell holds the parameters, small in the tests.
"""

from __future__ import annotations

from nbformat.v4 import new_code_cell, new_markdown_cell

from lrfcal.notebook_cells import SETUP, build_notebook, params_cell

__all__ = ["DECISIONS_DEFAULTS", "decisions"]

DECISIONS_DEFAULTS = {
    "scene_path": "models/kruapech2010.toml",
    "data_path": "data/ref_a_kruapech_visibility.csv",
    "priors_path": "models/kruapech2010_priors.toml",
    "climatology_path": "data/climatology_synthetic_hourly.csv",
    "candidates_path": "data/plan_candidates_example.csv",
    "seed": 0,
    "chains": 4,
    "warmup": 500,
    "draws": 1000,
    "max_draws": 4000,
    "requirement": "R_pd>=5km@0.9,cred=0.95",
    "design_field": "peak_power_W",
    "design_bounds": [1e4, 1e8],
    "trade_off_field": "receiver.aperture_diameter_mm",
    "trade_off_bounds": [20.0, 120.0],
    "visibility_km": 10.0,
    "plan_target": "rmax:visibility_km=10",
    "inner_draws": 400,
    "outer_draws": 400,
}

_FIT = """
def show(fig):  # the decision plots return Figures (pyplot ones or bare): show each once
    display(fig)
    plt.close(fig)

from lrfcal.decisions.availability import availability, format_availability, plot_availability
from lrfcal.decisions.climatology import load_climatology
from lrfcal.decisions.compare import compare, plot_compare
from lrfcal.decisions.design import design, plot_design
from lrfcal.decisions.plan import plan
from lrfcal.decisions.plan_io import format_plan, plot_plan

scene = lrfcal.load_scene(scene_path)
obs = lrfcal.load_observations(data_path)
priors = lrfcal.load_priors(priors_path)
fit = dict(chains=chains, warmup=warmup, draws=draws, seed=seed, progress=False)
post = lrfcal.calibrate(scene, obs, priors, **fit)
print(f"{scene.name}: {obs.counts()}; gate passed: {post.attrs['gate']}")"""

_DESIGN = """one = design(post, scene, requirement, {design_field: tuple(design_bounds)},
             max_draws=max_draws, visibility_km=visibility_km)
print(f"{requirement} at {visibility_km} km visibility, varying {design_field}:")
print(f"  status {one['status'].item()}, sense {one['sense'].item()}")
print(f"  design value {float(one['design_value']):.4g}, met: {bool(one['met'])}")
print(f"  share of draws meeting the bound there: {float(one['fraction_meeting']):.3f}")
print("  margin quantiles [m]:", np.round(one["margin_quantiles"].values, 1))
print(f"  d(design)/d(required range) = {float(one['d_design_d_required']):.4g} per m")
show(plot_design(one))"""

_TRADE = """two = design(post, scene, requirement,
             {trade_off_field: tuple(trade_off_bounds), design_field: tuple(design_bounds)},
             max_draws=max_draws, n_curve=9, visibility_km=visibility_km)
show(plot_design(two))"""

_AVAIL = """clim = load_climatology(climatology_path)
av = availability(post, clim, max_draws=max_draws, levels=(0.5, 0.9))
print(format_availability(av))
show(plot_availability(av))"""

_PLAN = """ranked = plan(post, scene, candidates_path, target=plan_target,
              inner_draws=inner_draws, outer_draws=outer_draws, seed=seed)
print(format_plan(ranked))
show(plot_plan(ranked))"""

_COMPARE = """import tomllib
flat_text = scene.source.replace('beam = "gaussian"', 'beam = "flat_top"')
flat = lrfcal.parse_scene(tomllib.loads(flat_text), "kruapech2010_flat_top.toml", flat_text)
models = {
    "gaussian": post,
    "flat_top": lrfcal.calibrate(flat, obs, priors, **fit),
    "gaussian_robust": lrfcal.calibrate(scene, obs, priors, robust=True, **fit),
}
table = compare(models)
display(table[["rank", "elpd", "se", "elpd_diff", "dse", "weight", "pareto_k_max", "model"]])
show(plot_compare(table, title="reference problem (a)"))"""


def decisions(**params):
    """The decisions notebook (four sections after the calibration)."""
    p = dict(DECISIONS_DEFAULTS)
    unknown = set(params) - set(p)
    if unknown:
        raise TypeError(f"unknown decisions parameter(s): {', '.join(sorted(unknown))}")
    p.update(params)
    md, code = new_markdown_cell, new_code_cell
    cells = [
        md(
            "# From forecasts to decisions\n\nFour questions an analyst asks after a "
            "forecast, each answered with the posterior's uncertainty on reference problem "
            "(a) (Kruapech 2010 LRF, NATO target, three visibility conditions). Every "
            "section has a command-line twin, named in its heading."
        ),
        params_cell(p),
        code(SETUP + _FIT),
        md(
            "## 1. What it takes to meet a requirement (`lrfcal design`)\n\nThe smallest "
            "peak power for which the range at P_d ≥ 0.9 is at least 5 km with 95 % "
            "credibility at 10 km visibility: a root solve on the posterior's 5 % quantile, "
            "with its implicit gradient."
        ),
        code(_DESIGN),
        md(
            "A second design variable gives the trade-off curve: for each receiver "
            "aperture, the peak power that meets the same requirement."
        ),
        code(_TRADE),
        md(
            "## 2. Site availability over a climatology (`lrfcal forecast --climatology`)"
            "\n\nThe fraction of hours in which R_max exceeds each range, over the bundled "
            "**synthetic** hourly visibility file (`data/README.md`), as a posterior band; "
            "and the range reached 50 % and 90 % of the time."
        ),
        code(_AVAIL),
        md(
            "## 3. The next trial to run (`lrfcal plan`)\n\nCandidate trials ranked by the "
            "expected reduction of the posterior variance of log R_max at 10 km visibility "
            "(nested Monte Carlo over the posterior draws)."
        ),
        code(_PLAN),
        md(
            "## 4. Which model the data prefer (`lrfcal compare`)\n\nPSIS-LOO of the same "
            "data under a Gaussian and a flat-top beam, and under a robust (Student-t) "
            "likelihood. A Pareto k above 0.7 is flagged."
        ),
        code(_COMPARE),
    ]
    return build_notebook(cells, "From forecasts to decisions")
