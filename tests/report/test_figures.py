"""Every figure an analyst is shown: human labels with units, labelled reference lines,
legends that name what they draw, and no text outside the figure or on top of other text.

One test per figure, on small inputs: the shared posterior of reference problem (a)
(tests/conftest.py) and what the decision tools compute from it. The label table
(:func:`lrfcal.report.figures.label`) is checked against the scene schema
(:data:`lrfcal.scene.fields.SCHEMA`: the unit in brackets of each field's doc line),
and the report's scene table against the scene file itself (models/kruapech2010.toml).
"""

import itertools
import json
import re
import tomllib

import matplotlib
import numpy as np
import pytest

import lrfcal
from lrfcal.decisions.availability import availability, plot_availability
from lrfcal.decisions.climatology import load_climatology
from lrfcal.decisions.compare import compare, plot_compare
from lrfcal.decisions.design import design, plot_design
from lrfcal.decisions.plan import plan, plot_plan
from lrfcal.forecasting.request import posterior_draws
from lrfcal.inference.sbc import SBCResult, plot_ecdf_differences
from lrfcal.inference.uniformity import simultaneous_band, uniformity_report
from lrfcal.report import figures, html
from lrfcal.scene.fields import SCHEMA

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402

#: Raw names that must not reach a figure: a field name with its unit suffix
#: (``visibility_km``, ``peak_power_W``, ``aperture_diameter_mm``) or a parameter's code
#: name.
RAW = re.compile(
    r"[a-z]_(km|m|mm|nm|ns|W|J|deg|mrad|per_km|MHz)\b|log_identified|alpha_per_km|cos_phi"
    r"|sigma_obs|\brho\b|receiver\.|transmitter\.|atmosphere\."
)
REQ = "R_pd>=5km@0.9,cred=0.95"
DRAWS = 100


# --------------------------------------------------------------------------- helpers
def _in_view(ax, axis, tick) -> bool:
    """Whether a tick label is drawn: its tick inside the axes' view limits."""
    lo, hi = sorted(ax.get_xlim() if axis is ax.xaxis else ax.get_ylim())
    v = tick.get_position()[0 if axis is ax.xaxis else 1]
    span = hi - lo
    return lo - 1e-9 * span <= v <= hi + 1e-9 * span


def tick_labels(ax, axis) -> list:
    return [t for t in axis.get_ticklabels() if t.get_text() and _in_view(ax, axis, t)]


def texts(fig) -> list:
    """Every drawn, non-empty text of a figure: titles, axis and tick labels, legend
    entries, annotations."""
    if not hasattr(fig.canvas, "get_renderer"):  # a bare Figure (plot_plan): give it Agg
        FigureCanvasAgg(fig)
    fig.canvas.draw()
    out = [t for t in (fig._suptitle,) if t is not None]
    for lg in fig.legends:
        out += lg.get_texts()
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        out += [ax.title, ax._left_title, ax._right_title, *ax.texts]
        if ax.axison:  # an axes turned off draws no axis
            out += [ax.xaxis.label, ax.yaxis.label]
            out += tick_labels(ax, ax.xaxis) + tick_labels(ax, ax.yaxis)
        if ax.get_legend():
            out += ax.get_legend().get_texts()
    return [t for t in out if t.get_visible() and t.get_text().strip()]


def strings(fig) -> list[str]:
    return [t.get_text() for t in texts(fig)]


def legend_texts(fig) -> list[str]:
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)
    return [t.get_text() for lg in legends for t in lg.get_texts()]


def check_readable(fig) -> None:
    """No raw field names; every text inside the figure; the tick labels of an axis do
    not overlap each other."""
    raw = [s for s in strings(fig) if RAW.search(s)]
    assert not raw, raw
    r = fig.canvas.get_renderer()
    box = fig.bbox.padded(1.0)
    for t in texts(fig):
        e = t.get_window_extent(r)
        assert box.contains(e.x0, e.y0) and box.contains(e.x1, e.y1), (t.get_text(), e, box)
    for ax in fig.axes:
        if not (ax.get_visible() and ax.axison):
            continue
        for axis in (ax.xaxis, ax.yaxis):
            boxes = [t.get_window_extent(r) for t in tick_labels(ax, axis)]
            for a, b in itertools.combinations(boxes, 2):
                assert not a.overlaps(b), (axis.get_label_text(), a, b)
    plt.close(fig)


def has_unit(text: str) -> bool:
    return bool(re.search(r"\[[^\]]+\]", text))


# -------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def sweep(ref_posterior, ref_scene):
    return lrfcal.forecast(
        ref_posterior, ref_scene, np.arange(0.5, 6.01, 0.5) * 1e3, p=0.9, max_draws=DRAWS,
        visibility_km=[3.0, 10.0, 20.0],
    )  # fmt: skip


@pytest.fixture(scope="module")
def one(ref_posterior, ref_scene):
    return lrfcal.forecast(
        ref_posterior, ref_scene, np.arange(0.5, 6.01, 0.5) * 1e3, p=0.9, max_draws=DRAWS,
        visibility_km=10.0,
    )  # fmt: skip


# ------------------------------------------------------------------------ the labels
def test_labels_carry_the_schema_units():
    """Every numeric scene field: its label ends in the unit of its schema doc line, and
    a dimensionless one ([1]) has none; no label keeps an underscore."""
    for f in SCHEMA:
        if f.kind != "number":
            continue
        unit = re.search(r"\[([^\]]+)\]$", f.doc).group(1)
        lab = figures.label(f.file_key)
        if unit == "1":
            assert "[" not in lab, (f.file_key, lab)
        else:
            assert lab.endswith(f"[{unit}]"), (f.file_key, lab, unit)
        assert "_" not in lab.replace("σ_obs", "").replace("N_f", ""), lab
    assert figures.label("visibility_km") == "visibility [km]"
    assert figures.label("log_identified") == "ln(C·ρ·cos φ)"
    assert figures.label("alpha_per_km[haze]") == "α (haze) [1/km]"
    assert figures.value_label("visibility_km", 3.0) == "visibility = 3 km"
    assert figures.target_label("rmax:visibility_km=10") == "ln R_max at visibility = 10 km"


# ---------------------------------------------------------------- forecast figures
def test_fan_chart(sweep, one):
    fig = figures.plot_fan(sweep)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "visibility [km]" and ax.get_ylabel() == "R_max [km]"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["3", "10", "20"]
    assert any("%" in s for s in legend_texts(fig))
    check_readable(fig)
    fig = figures.plot_fan(one)  # one condition: a histogram, the condition in the title
    assert "visibility = 10 km" in fig.axes[0].get_title()
    check_readable(fig)


def test_pd_bands(sweep):
    fig = figures.plot_pd_bands(sweep)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "range [km]" and "P_d" in ax.get_ylabel()
    legend = legend_texts(fig)
    assert "visibility = 3 km" in legend and "P_d = 0.9" in legend  # the reference line
    assert "95% credible band" in legend
    check_readable(fig)


def test_budget(sweep):
    fig = figures.plot_budget(sweep)
    names = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert "C·ρ·cos φ" in names and "ρ" in names
    assert "ln R_max" in fig.axes[0].get_ylabel()
    check_readable(fig)


def test_forecast_summary(sweep):
    fig = figures.plot_forecast_summary(sweep)
    assert len([a for a in fig.axes if a.get_visible()]) == 3
    check_readable(fig)
    fig = figures.plot_forecast_summary(sweep, budget=False)  # the report's section 7
    assert len(fig.axes) == 2
    check_readable(fig)


# ---------------------------------------------------------------- decision figures
def test_design_one_variable(ref_posterior, ref_scene):
    ds = design(
        ref_posterior, ref_scene, REQ, {"peak_power_W": (1e4, 1e8)}, max_draws=DRAWS,
        visibility_km=10.0,
    )  # fmt: skip
    fig = plot_design(ds)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "peak power [W]" and "[km]" in ax.get_ylabel()
    legend = legend_texts(fig)
    assert "requirement: ≥ 5 km" in legend and "requirement not met" in legend
    assert any(s.startswith("answer (least): peak power = ") for s in legend)
    assert "visibility = 10 km" in ax.get_title()
    check_readable(fig)


def test_design_trade_off_marks_what_is_not_met(ref_posterior, ref_scene):
    """Apertures 5..120 mm, peak power up to 1 MW: the small apertures cannot meet the
    requirement within the bounds (at 45 mm it takes ~2.8 MW, tests/decisions), so
    they are shaded, not drawn as answers at the bound."""
    ds = design(
        ref_posterior, ref_scene, REQ,
        {"receiver.aperture_diameter_mm": (5.0, 120.0), "peak_power_W": (1e4, 1e6)},
        max_draws=DRAWS, n_curve=4, visibility_km=10.0,
    )  # fmt: skip
    status = ds.status.values.astype(str)
    assert "not_met" in status
    fig = plot_design(ds)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "aperture diameter [mm]" and ax.get_ylabel() == "peak power [W]"
    legend = legend_texts(fig)
    assert any(s.startswith("not met for any peak power") for s in legend)
    line = ax.get_lines()[0]  # the answers: the rows that have one, and only those
    assert line.get_xdata().size == int(np.sum(status == "root"))
    assert not any("×10" in t.get_text() and "^" not in t.get_text()
                   for t in ax.get_xticklabels())  # fmt: skip
    check_readable(fig)


def test_availability(ref_posterior, data_dir):
    clim = load_climatology(data_dir / "climatology_synthetic_hourly.csv")
    ds = availability(ref_posterior, clim, max_draws=50, levels=(0.5, 0.9))
    fig = plot_availability(ds)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "range [km]"
    legend = legend_texts(fig)
    assert "95% credible band" in legend
    assert any(s.startswith("90% of the time: ") and s.endswith(" km") for s in legend)
    check_readable(fig)


def test_plan_explains_its_error_bars(ref_posterior, ref_scene, data_dir):
    ds = plan(
        ref_posterior, ref_scene, data_dir / "plan_candidates_example.csv",
        target="rmax:visibility_km=10", max_draws=200, inner_draws=100, outer_draws=100,
    )  # fmt: skip
    fig = plot_plan(ds)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "expected variance reduction [%]"
    assert "visibility = 10 km" in ax.get_title()
    legend = legend_texts(fig)
    assert "± 2 s.e. (Monte Carlo)" in legend
    if ds.within_mc_error.values.any():
        assert any(s.startswith("≈ 0: within 2 s.e. of 0") for s in legend)
    assert ax.get_xlim()[0] >= 0  # no negative reductions drawn
    assert min(p.get_width() for p in ax.patches) >= 0
    check_readable(fig)


def test_compare(ref_posterior):
    table = compare([ref_posterior, ref_posterior], names=["gaussian", "gaussian_copy"])
    fig = plot_compare(table, title="reference problem (a)")
    ax = fig.axes[0]
    assert "[nats]" in ax.get_xlabel()
    assert [t.get_text() for t in ax.get_yticklabels()] == ["gaussian", "gaussian_copy"]
    r = fig.canvas.get_renderer()
    fig.canvas.draw()
    legend = fig.legends[0].get_window_extent(r)
    assert legend.y1 <= ax.get_window_extent(r).y0  # below the axes: it covers no bar
    lo, hi = ax.get_ylim()
    assert lo < -0.5 and hi > len(table) - 0.5  # the top and bottom markers have room
    assert "best model: gaussian" in legend_texts(fig)
    check_readable(fig)


def test_sbc_draws_every_parameter():
    """Eight ranked quantities (reference problem (a): ln(C·ρ·cos φ), C, ρ, three α, cos φ,
    σ_obs), ranks uniform by construction (a seeded generator): eight panels."""
    names = ["log_identified", "C", "rho", "alpha_per_km[clear]", "alpha_per_km[haze]",
             "alpha_per_km[mist]", "cos_phi", "sigma_obs"]  # fmt: skip
    n, draws = 30, 40
    rng = np.random.default_rng(0)
    ranks = {k: rng.integers(0, draws + 1, n) for k in names}
    band = simultaneous_band(n, draws, seed=0)
    report = {k: uniformity_report(v, draws, band) for k, v in ranks.items()}
    res = SBCResult(
        ranks, {k: np.zeros(n) for k in names}, draws, np.arange(n), np.zeros(n),
        np.ones(n), np.ones(n, bool), {"scene": "kruapech2010", "parameters": report}, band,
    )  # fmt: skip
    fig = plot_ecdf_differences(res)
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert len(shown) == len(names)
    titles = [ax.get_title() for ax in shown]
    assert titles[0].startswith("ln(C·ρ·cos φ)") and titles[3].startswith("α (clear)")
    check_readable(fig)


# ------------------------------------------------------------------ report figures
def test_report_figures(ref_posterior, ref_scene):
    figs = {
        "observations": html.plot_observations(ref_posterior),
        "prior_predictive": html.plot_prior_predictive(ref_posterior),
        "traces": html.plot_traces(ref_posterior),
        "prior_vs_posterior": html.plot_prior_vs_posterior(ref_posterior),
        "ppc": html.plot_ppc(ref_posterior),
    }
    draws = posterior_draws(ref_posterior, {"condition": "haze"}, max_draws=50)
    figs["signal"] = html.plot_signal_vs_range(ref_scene, draws, np.linspace(500, 6000, 30))
    for name in ("observations", "prior_predictive", "ppc", "signal"):
        ax = figs[name].axes[0]
        assert has_unit(ax.get_ylabel()) or has_unit(ax.get_xlabel()), name
    traces = [ax.get_ylabel() for ax in figs["traces"].axes]
    assert "α (haze) [1/km]" in traces and "ln(C·ρ·cos φ)" in traces
    assert "detection threshold" in legend_texts(figs["signal"])
    for fig in figs.values():
        check_readable(fig)


def test_report_tables(ref_posterior, ref_scene, models_dir, sweep):
    """The scene table in the scene file's own units (its numbers are the file's), with
    a unit column; the forecast as Markdown tables (no wide text to wrap); no raw dict."""
    table = html.scene_table(ref_scene)
    head, _, *rows = table.splitlines()
    assert head == "| quantity | scene key | value | unit |"
    doc = tomllib.loads((models_dir / "kruapech2010.toml").read_text())
    cells = {r.split("|")[2].strip(" `"): r.split("|")[3:5] for r in rows}
    assert (
        float(cells["receiver.aperture_diameter_mm"][0]) == doc["receiver"]["aperture_diameter_mm"]
    )
    assert cells["receiver.aperture_diameter_mm"][1].strip() == "mm"
    assert all(c[1].strip() for c in cells.values())  # every row has its unit
    assert "aperture_m" not in table  # no SI-internal key
    fc = html.forecast_tables(sweep)
    assert fc.startswith("| visibility [km] |") and "{" not in fc
    assert "rows" in html.data_summary(ref_posterior) and "{" not in html.data_summary(
        ref_posterior
    )
    repro = html.reproducibility(ref_posterior)
    sampler = next(r for r in repro.splitlines() if r.startswith("| sampler"))
    assert "{" not in sampler and json.loads(ref_posterior.attrs["sampler_settings"])
    assert "ln(C·ρ·cos φ)" in html.posterior_summary(ref_posterior)


def _site_map(placed: bool):
    """A hand-made site map of 4 sites (the variables lrfcal map writes): medians 3, 1,
    4 and 2 km, bands ±0.5 km below and +1 km above."""
    import xarray as xr

    mid = np.array([3.0, 1.0, 4.0, 2.0]) * 1e3
    q = np.stack([mid - 500.0, mid, mid + 1000.0], axis=1)[:, :, None]  # site, quantile, level
    coords = {"site": np.arange(4), "quantile": [0.05, 0.5, 0.95], "level": [0.9]}
    if placed:
        coords |= {"lat": ("site", [50.0, 51.0, 52.0, 53.0]), "lon": ("site", [4.0, 5, 6, 7])}
    dims = ("site", "quantile", "level")
    return xr.Dataset({"range_at_availability_quantiles": (dims, q)}, coords, {"scene": "s"})


def test_site_map_places_colours_and_sorts_the_sites():
    fig = figures.plot_site_map(_site_map(placed=True))
    where, sorted_ax = fig.axes[0], fig.axes[1]
    dots = where.collections[0]
    np.testing.assert_array_equal(dots.get_offsets(), [[4, 50], [5, 51], [6, 52], [7, 53]])
    np.testing.assert_array_equal(dots.get_array(), [3.0, 1.0, 4.0, 2.0])  # km
    assert where.get_xlabel() == "longitude [°]" and where.get_ylabel() == "latitude [°]"
    bar = fig.axes[2]  # the colour bar
    assert bar.get_ylabel() == "range reached 90% of the time [km], median"
    line = sorted_ax.lines[0]
    np.testing.assert_array_equal(line.get_xdata(), [1, 2, 3, 4])
    np.testing.assert_array_equal(line.get_ydata(), [1.0, 2.0, 3.0, 4.0])  # sorted medians
    segments = sorted_ax.collections[0].get_segments()  # the bands: median -0.5 .. +1 km
    np.testing.assert_allclose(
        [s[:, 1] for s in segments], [[0.5, 2], [1.5, 3], [2.5, 4], [3.5, 5]]
    )
    assert sorted_ax.get_ylabel() == "range reached 90% of the time [km]"
    assert "site map: s" in [t.get_text() for t in texts(fig)]
    plt.close(fig)
    fig = figures.plot_site_map(_site_map(placed=False))  # no coordinates: the sorted panel
    assert len(fig.axes) == 1 and fig.axes[0].get_xlabel() == "site, sorted by the median"
    plt.close(fig)
