"""Defaults and upper bounds of the counts a user can type, where the command line shows
or checks them while it builds its parser (imports nothing: ``lrfcal --help`` must not
load JAX or numpy). The modules that use them import them from here, so each number has
one definition; the derivation of each bound is beside it (README, "Bounds on the
counts")."""

from __future__ import annotations

__all__ = [
    "DEFAULT_NEWTON_STEPS",
    "MAX_NEWTON_STEPS",
    "PLAN_METHODS",
    "PLAN_DEFAULTS",
    "MAX_PLAN_DRAWS",
    "MAX_PLAN_CANDIDATES",
    "DESIGN_DEFAULT_GRID",
    "DESIGN_DEFAULT_CURVE",
    "MAX_DESIGN_GRID",
    "MAX_DESIGN_CURVE",
    "MAX_SBC_SIMS",
    "MAX_SBC_DRAWS",
    "MAX_REPORT_TIMEOUT_S",
]

# ------------------------------------------------------------------ the R_max solver
#: Newton steps after the closed-form start; `lrfcal bench` shows the error per step.
#: Four reach round-off on the whole hard-case catalogue (thin ellipses, fog, gains to
#: 1e-30) and the fuzz tests; the fifth is a margin (each step costs ~10 % of a solve).
DEFAULT_NEWTON_STEPS = 5
#: Most Newton steps a solve accepts. The steps are unrolled into the compiled program,
#: so compile time grows with them (measured, `lrfcal range models/composite_haze.toml
#: --pd 0.9`, 2 shared CPU cores: 25 s at 5 steps, 36 s at 50, 116 s at 200, i.e.
#: 0.25-0.5 s per step). No float64 solve needs more than 64: a step that is not a
#: Newton step bisects the bracket in log R, whose width is below 2^10 (log R within
#: ±354 for any R with a finite R²), and 53 halvings take a width of 2^10 below one ulp
#: of log R (2^-43 at |log R| < 2^10); 64 leaves a margin of 11.
MAX_NEWTON_STEPS = 64

# ------------------------------------------------------------------ lrfcal plan
PLAN_METHODS = ("nmc", "linear")
#: Default knobs: inner draws (NMC reweighting / linear Fisher average), outer draws
#: (NMC simulated outcomes) and the posterior draws taken at most.
PLAN_DEFAULTS = {"inner_draws": 500, "outer_draws": 1000, "max_draws": 4000}
#: Most of each of --inner-draws, --outer-draws and --max-draws: the largest posterior
#: lrfcal calibrate writes (lrfcal.inference.calibrate.MAX_DRAWS, 4e6 draws); a plan
#: never uses more draws than the posterior holds.
MAX_PLAN_DRAWS = 4_000_000
#: Most candidate rows: the predictions are a (draws × candidates) float64 array, and the
#: nested estimator forms one more per outer draw; at the default 4000 draws, 20000 rows
#: are 640 MB per array (4000 × 20000 × 8 B). A plan ranks trials a team can run; that
#: is about 1000 times the largest candidate file in data/ (23 rows).
MAX_PLAN_CANDIDATES = 20_000

# ------------------------------------------------------------------ lrfcal design
#: Grid points over the solved variable's bounds before the Newton refine. The grid only
#: finds the sense and the brackets (the root is refined to ``xtol``); 17 against 33
#: changed no answer of the tests and halved the grid cost (benchmarks/design.py).
DESIGN_DEFAULT_GRID = 17
#: Points of the two-variable trade-off curve.
DESIGN_DEFAULT_CURVE = 21
#: Most --n-grid: each point is a forecast over every draw and condition, a (grid ×
#: draws × conditions) float64 array; 4096 points at the default 4000 draws are 131 MB
#: per condition (4096 × 4000 × 8 B), 240 times the default.
MAX_DESIGN_GRID = 4096
#: Most --n-curve: each point is a whole one-variable solve (a grid plus the root
#: refinement), so time grows with n_curve × n_grid; 1024 curve points at the default
#: grid are 17408 forecasts over the draws, ~50 times the default.
MAX_DESIGN_CURVE = 1024

# ------------------------------------------------------------------ lrfcal sbc
#: Most --n-sims: each simulation is one NUTS fit (seconds to minutes); 100000 fits are
#: days of CPU time, and the rank table is n_sims rows per parameter; 100 times the
#: 1000 fits of Talts et al. (2018).
MAX_SBC_SIMS = 100_000
#: Most --draws (L, the retained draws per fit): each fit keeps L draws per site and the
#: ranks take L + 1 values; at calibrate's bound on stored draws (4e6, MAX_DRAWS).
MAX_SBC_DRAWS = 4_000_000

# ------------------------------------------------------------------ lrfcal report
#: Most --timeout, per notebook cell, in seconds: one day (the longest cell, the
#: pointwise LOO, takes minutes); longer is a typo, and a cell that hangs should not hold
#: the report for longer than a day.
MAX_REPORT_TIMEOUT_S = 86_400
