"""The paper notebooks: Kruapech & Widjaja (2010) Table 1 and Fig. 5, and Williams &
Huntington (2018, Voxtel) Table 1 example, Figs. 3, 4, 6, 7 and the validity check."""

from __future__ import annotations

from nbformat.v4 import new_code_cell, new_markdown_cell

from lrfcal.notebook_cells import SETUP, build_notebook, params_cell

__all__ = ["kruapech2010", "voxtel2018"]


def kruapech2010(**params):
    """Kruapech & Widjaja (2010): Table 1, Fig. 5 (K(12), K(13), K(21), R0) and Table 1
    with posterior uncertainty."""
    p = {"chains": 2, "warmup": 500, "draws": 1000, "seed": 0} | params
    md, code = new_markdown_cell, new_code_cell
    cells = [
        md(
            "# Kruapech & Widjaja (2010), reproduced\n\nThe Gaussian beam range equation "
            "K(21), the operational coefficient K(25), Table 1 and Fig. 5, then Table 1 "
            "*with uncertainty*."
        ),
        params_cell(p),
        code(
            SETUP
            + """
k = lrfcal.load_scene("models/kruapech2010.toml")
print(k.effects)"""
        ),
        md("## Table 1"),
        code("""R = jnp.array([500.0, 1000.0, 2000.0, 3000.0, 4000.0])
P = np.asarray(lrfcal.received_signal(k, R))
C = np.asarray(lrfcal.operational_coefficient(k, R))
printed_P = [1.214e-5, 2.745e-6, 4.726e-7, 1.141e-7, 3.469e-8]
printed_C = [0.0025, 0.01, 0.06, 0.26, 0.87]
rows = ["| R (km) | P_det (W) | K printed | C | K printed |", "|---|---|---|---|---|"]
for i in range(5):
    rows.append(f"| {R[i]/1e3:.1f} | {P[i]:.4e} | {printed_P[i]:.3e} | {C[i]:.4f} | "
                f"{printed_C[i]} |")
display(Markdown("\\n".join(rows) + "\\n\\nK prints C = 0.87 at 4 km; 30 nW / 3.469e-8 W = "
                 "0.865 (an erratum)."))"""),
        md(
            "## Fig. 5: K(12), K(13) and K(21)\n\nK(12) is the flat-top beam on the 2.3 m "
            "square *without* the min(1, ·) cap; K(13) the extended target; K(21) the "
            "Gaussian beam on the r = 1.15 m disc. R0 is where the beam diameter equals the "
            "target width (2θR = 2.3 m)."
        ),
        code("""import tomllib
doc = tomllib.loads(k.source)
k12 = dict(doc); k12["transmitter"] = dict(doc["transmitter"], beam="flat_top",
                                           flat_top_cap=False)
k12["target"] = {kk: vv for kk, vv in doc["target"].items() if kk != "radius_m"}
k12["target"].update(shape="rectangle", width_m=2.3, height_m=2.3)
k13 = dict(doc); k13["target"] = {kk: vv for kk, vv in doc["target"].items() if kk != "radius_m"}
k13["target"]["shape"] = "extended"
s12, s13 = lrfcal.parse_scene(k12, "K(12)"), lrfcal.parse_scene(k13, "K(13)")
r = jnp.geomspace(100.0, 10000.0, 300)
fig, ax = plt.subplots(figsize=(7, 4.5))
ax.loglog(r/1e3, lrfcal.received_signal(s12, r), ":", label="K(12) flat-top, no cap")
ax.loglog(r/1e3, lrfcal.received_signal(s13, r), "--", label="K(13) target > beam")
ax.loglog(r/1e3, lrfcal.received_signal(k, r), "-", lw=2, label="K(21) Gaussian beam")
r0 = 2.3 / (2 * 0.6e-3)
ax.axvline(r0/1e3, color="k", lw=0.8); ax.text(r0/1e3*1.05, 1e-4, f"R0 = {r0/1e3:.2f} km")
ax.axhline(30e-9, color="C3", lw=0.8, ls="-."); ax.text(0.12, 4e-8, "30 nW")
ax.set_xlabel("range R [km]"); ax.set_ylabel("P_detector [W]"); ax.legend(); ax.grid(alpha=.3)
plt.show()"""),
        md(
            "## Table 1 with uncertainty\n\nThe five ranges as observations, one C per row, "
            "with ρ ~ TN(0.21, 0.03), cos φ ~ TN(0.5, 0.1), α ~ LogNormal(log 0.1, 0.3) and a "
            "known ~5 % range scatter (`models/kruapech2010_table1_priors.toml`)."
        ),
        code("""obs = lrfcal.load_observations("data/kruapech2010_table1_obs.csv")
pri = lrfcal.load_priors("models/kruapech2010_table1_priors.toml")
post = lrfcal.calibrate(k, obs, pri, chains=chains, warmup=warmup, draws=draws, seed=seed,
                        progress=False)
c = post["posterior"]["C"]
q = c.quantile([0.05, 0.5, 0.95], dim=("chain", "draw")).values
rows = ["| R (km) | K's C | posterior median | 90 % interval |", "|---|---|---|---|"]
for i, lab in enumerate(c.coords["unit"].values):
    rows.append(f"| {float(obs.max_range_m[i])/1e3:.1f} | {printed_C[i]} | {q[1, i]:.4f} | "
                f"{q[0, i]:.4f} – {q[2, i]:.4f} |")
display(Markdown("\\n".join(rows)))
from lrfcal.report import gate_verdict
display(Markdown("**Gate.** " + gate_verdict(post)))"""),
    ]
    return build_notebook(cells, "Kruapech 2010")


# ------------------------------------------------------------------ Voxtel 2018
def voxtel2018(**params):
    """Williams & Huntington (2018): the Table 1 example case, Figs. 3, 4, 6 and 7 and the
    closed forms' validity check.

    Size: the notebook's cells are literal text, in reading order; split, one
    document would be scattered over several functions.
    """
    p = {"n_points": 200} | params
    md, code = new_markdown_cell, new_code_cell
    cells = [
        md(
            "# Williams & Huntington (Voxtel, 2018), reproduced\n\nThe Table 1 example case, "
            "Figs. 3, 4, 6 and 7, and the overfilled/underfilled validity check."
        ),
        params_cell(p),
        code(
            SETUP
            + """
v = lrfcal.load_scene("models/voxtel2018.toml")
print(v.effects)"""
        ),
        md("## Table 1 example case"),
        code("""import tomllib
no_tilt = tomllib.loads(v.source)
no_tilt["target"]["tilt_shrinks_target"] = False
v_no_tilt = lrfcal.parse_scene(no_tilt, "voxtel2018 (no foreshortening)")
eph = float(lrfcal.photon_energy(v))
rows = ["| quantity | lrfcal | Voxtel Table 1 |", "|---|---|---|",
        f"| R_OF, V(7), without cos θ | {float(lrfcal.overfill_range(v_no_tilt)):.0f} m | 2.6 km |",
        f"| R_OF, V(7), with cos 30° | {float(lrfcal.overfill_range(v)):.0f} m | |",
        f"| E_ph = hc/1534 nm | {eph:.4e} J | 1.28e-19 J (that is 1550 nm) |",
        f"| threshold N_f·NEI·E_ph | {float(lrfcal.threshold(v)):.4e} J | |",
        f"| R_max at σ = 0.05 km⁻¹ | {float(lrfcal.max_range(v).range_m):.0f} m | |"]
display(Markdown("\\n".join(rows)))"""),
        md(
            "## Fig. 3: R_max against extinction, with the closed forms' validity\n\nSolid "
            "where the regime holds, dashed where it does not (as in Voxtel's figure)."
        ),
        code("""sig = jnp.geomspace(0.01, 10.0, n_points)
vs = lrfcal.with_params(v, alpha_per_km=sig)
uf = lrfcal.max_range_closed_form(vs, "underfilled")
of = lrfcal.max_range_closed_form(vs, "overfilled")
fig, ax = plt.subplots(figsize=(7, 4.5))
for cf, name, col in ((uf, "underfilled V(20)", "C0"), (of, "overfilled V(21)", "C1")):
    r = np.asarray(cf.range_m) / 1e3; ok = np.asarray(cf.valid)
    ax.plot(np.where(ok, sig, np.nan), np.where(ok, r, np.nan), "-", color=col, label=name)
    ax.plot(np.where(~ok, sig, np.nan), np.where(~ok, r, np.nan), "--", color=col)
ax.plot(sig, lrfcal.max_range(vs).range_m / 1e3, "k:", lw=2, label="unified solver")
ax.axhline(float(lrfcal.overfill_range(v)) / 1e3, color="gray", lw=0.8)
ax.set_xscale("log"); ax.set_yscale("log"); ax.set_xlabel("σ [km⁻¹]")
ax.set_ylabel("R_max [km]"); ax.legend(); ax.grid(alpha=.3); plt.show()"""),
        md("## Fig. 4: received photons against range (σ = 0.05 km⁻¹), thresholds 3×NEI and 8×NEI"),
        code("""import tomllib
doc = tomllib.loads(v.source)
ext = dict(doc); ext["target"] = {kk: vv for kk, vv in doc["target"].items()
                                  if kk not in ("width_m", "height_m")}
ext["target"]["shape"] = "extended"
uf_scene = lrfcal.parse_scene(ext, "extended")
r = jnp.geomspace(300.0, 30000.0, n_points)
fig, ax = plt.subplots(figsize=(7, 4.5))
for i, e in enumerate((100e-6, 300e-6, 750e-6)):
    for s, ls, lab in ((uf_scene, "--", "UF"), (v, "-", "OF")):
        ph = lrfcal.received_signal(lrfcal.with_params(s, **{"transmitter.pulse_energy_J": e}),
                                    r) / eph
        ax.loglog(r/1e3, ph, ls, color=f"C{i}", label=f"{e*1e6:.0f} µJ {lab}")
for nf in (3, 8):
    ax.axhline(nf * 33, color="k", lw=0.8, ls=":"); ax.text(0.35, nf * 33 * 1.1, f"{nf}×NEI")
ax.set_xlabel("range [km]"); ax.set_ylabel("received photons"); ax.legend(fontsize=7, ncol=2)
ax.set_ylim(1, 1e8); ax.grid(alpha=.3); plt.show()"""),
        md("## Fig. 6 and Fig. 7: R_max against reflectance and against incidence"),
        code("""fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
rho = jnp.linspace(0.02, 1.0, n_points)
inc = jnp.linspace(0.0, 85.0, n_points)
for i, s_km in enumerate((0.01, 0.05, 0.2, 1.0)):
    vv = lrfcal.with_params(v, alpha_per_km=s_km)
    axes[0].plot(rho, lrfcal.max_range(lrfcal.with_params(vv, rho=rho)).range_m / 1e3,
                 color=f"C{i}", label=f"σ = {s_km} km⁻¹")
    axes[1].plot(inc, lrfcal.max_range(lrfcal.with_params(vv, **{"target.incidence_deg": inc}
                                                          )).range_m / 1e3, color=f"C{i}")
axes[1].axvline(50.46, color="gray", ls=":", lw=1); axes[1].text(51, 0.5, "composite 50.5°")
axes[0].set_xlabel("reflectance ρ"); axes[1].set_xlabel("incidence θ [deg]")
for a in axes: a.set_ylabel("R_max [km]"); a.grid(alpha=.3)
axes[0].legend(); plt.show()"""),
        md(
            "## Validity check made visible\n\nWhich closed form a user may quote at each "
            "extinction: the unified root and the valid closed form coincide (flat-top beam)."
        ),
        code("""rows = ["| σ (km⁻¹) | unified (m) | UF V(20) (m) | valid | OF V(21) (m) | valid |",
        "|---|---|---|---|---|---|"]
for s_km in (0.01, 0.1, 0.5, 1.0, 2.07, 9.71):
    vv = lrfcal.with_params(v, alpha_per_km=s_km)
    u, o = lrfcal.max_range_closed_form(vv, "underfilled"), lrfcal.max_range_closed_form(vv,
                                                                                      "overfilled")
    rows.append(f"| {s_km} | {float(lrfcal.max_range(vv).range_m):.0f} | {float(u.range_m):.0f}"
                f" | {bool(u.valid)} | {float(o.range_m):.0f} | {bool(o.valid)} |")
display(Markdown("\\n".join(rows)))"""),
    ]
    return build_notebook(cells, "Voxtel 2018")
