"""A calibration problem: its static :class:`Spec`, its data pytree, and
:func:`build_problem`, which resolves scene, observations and priors into both (see
:mod:`lrfcal.inference.model` for the split and the model itself).

The data pytree holds the base scene, and per row kind (``point``, ``censored``,
``trial``) the observed values, the group codes and the per-row field values (file
units); ``row_codes`` and ``row_fields`` hold the codes and the identifying fields of
every row in file order (for :func:`lrfcal.inference.model_params.log_identified`).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from lrfcal import schema
from lrfcal.data import KIND_CENSORED, KIND_POINT, KIND_TRIAL, Observations
from lrfcal.errors import LrfcalError
from lrfcal.inference.model_params import IDENTIFYING_FIELDS
from lrfcal.inference.priors import Prior, PriorError, check_scene, default_priors
from lrfcal.parameters import PHYSICAL_PARAMETERS, RIDGE_PARAMETERS
from lrfcal.rmax import DEFAULT_NEWTON_STEPS, check_newton_steps
from lrfcal.scene import Scene, SceneError, with_params

__all__ = [
    "Spec",
    "Problem",
    "build_problem",
    "obs_col",
    "CalibrationError",
    "BLOCKS",
    "LIKELIHOODS",
    "RIDGE_ORDER_DRAWS",
]

#: Row kinds, in the order of :data:`lrfcal.data.KIND_NAMES`.
BLOCKS = ("point", "censored", "trial")
LIKELIHOODS = ("range", "signal")
#: Prior draws used to order the ridge components by prior width (log-sd). The relative
#: standard error of a sample sd is sqrt((κ - 1)/(4n)), κ the kurtosis of log x: with
#: n = 4000, 1.1 % for a normal log x (lognormal priors), 1.5 % for the log of
#: uniform(0.01, 1) (κ = 4.8); enough to order priors whose widths differ by > ~5 %.
#: The draws use a fixed key, so the order is reproducible.
RIDGE_ORDER_DRAWS = 4000


class CalibrationError(LrfcalError, ValueError):
    """Priors, data and scene do not fit together; the message says which."""


@dataclasses.dataclass(frozen=True)
class Spec:
    """The static structure of a calibration problem (hashable; see the module doc)."""

    priors: tuple[tuple[str, Prior], ...]
    groups: tuple[tuple[str, tuple[str, ...]], ...]  # column -> labels
    counts: tuple[int, int, int]  # rows per kind: point, censored, trial
    fields: tuple[str, ...]  # dotted scene fields the rows set
    likelihood: str = "range"
    robust: bool = False
    newton_steps: int = DEFAULT_NEWTON_STEPS
    ridge: tuple[str, ...] = ()  # ridge components, narrowest prior first, pivot last

    @functools.cached_property
    def prior(self) -> dict[str, Prior]:
        return dict(self.priors)

    @property
    def free(self) -> tuple[str, ...]:
        return tuple(p for p in PHYSICAL_PARAMETERS if p in self.prior)

    def labels(self, name: str) -> tuple[str, ...] | None:
        """The group labels of a parameter's ``per`` column, or None."""
        pr = self.prior.get(name)
        if pr is None or pr.per is None:
            return None
        return dict(self.groups)[pr.per]

    @property
    def needs_sigma(self) -> bool:
        return self.counts[0] + self.counts[1] > 0

    @property
    def per_columns(self) -> dict[str, str]:
        """Free parameter -> its group column (only the grouped ones)."""
        return {k: self.prior[k].per for k in self.free if self.prior[k].per is not None}


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A spec, its data, and the inputs they came from (for provenance and reports)."""

    spec: Spec
    data: dict
    scene: Scene
    obs: Observations

    @property
    def priors(self) -> dict[str, Prior]:
        return self.spec.prior

    @property
    def free(self) -> tuple[str, ...]:
        return self.spec.free

    @property
    def likelihood(self) -> str:
        return self.spec.likelihood

    @property
    def robust(self) -> bool:
        return self.spec.robust

    @property
    def newton_steps(self) -> int:
        return self.spec.newton_steps

    @property
    def needs_sigma(self) -> bool:
        return self.spec.needs_sigma

    def group(self, name: str):
        """(codes per row, labels) for a parameter's ``per`` column, or None."""
        pr = self.spec.prior.get(name)
        if pr is None or pr.per is None:
            return None
        return self.obs.groups[pr.per]

    def block_rows(self, kind: int) -> np.ndarray:
        return self.obs.rows(kind)


# ----------------------------------------------------------------------------- building
#: Row columns that fix a parameter, so that parameter cannot also have a prior.
_FIXES = {
    "atmosphere.extinction_per_km": "alpha_per_km",
    "atmosphere.visibility_km": "alpha_per_km",
    "target.incidence_deg": "cos_phi",
    "target.cos_incidence": "cos_phi",
    "target.reflectance": "rho",
    "calibration.operational_coefficient": "C",
}


def _resolve_priors(scene: Scene, obs: Observations, priors) -> dict[str, Prior]:
    if priors is None:
        priors = default_priors(scene, obs.groups)
        if "condition" not in obs.groups and "atmosphere" not in "".join(scene.effects):
            priors.pop("alpha_per_km")
        for field, name in _FIXES.items():  # the data fix it: no default prior
            if field in obs.overrides:
                priors.pop(name, None)
    else:
        check_scene(priors, scene)
    priors = dict(priors)
    for field, name in _FIXES.items():
        if field in obs.overrides and name in priors:
            raise CalibrationError(
                f"{obs.path}: column {obs_col(obs, field)!r}: {name} has a prior, so the "
                f"rows cannot also fix {field} (drop the column or the prior)"
            )
    for name, pr in priors.items():
        if pr.per is not None and pr.per not in obs.groups:
            raise CalibrationError(
                f"priors.{name}.per: the data {obs.path} have no column "
                f"{pr.per!r} (group columns: {', '.join(obs.groups) or 'none'})"
            )
    if not np.any(obs.kind != KIND_TRIAL):
        priors.pop("sigma_obs", None)
    elif "sigma_obs" not in priors:
        priors["sigma_obs"] = default_priors(scene)["sigma_obs"]
    return priors


@functools.lru_cache(maxsize=64)
def _prior_log_sd(pr: Prior) -> float:
    key = jax.random.PRNGKey(0)
    x = np.asarray(pr.distribution().sample(key, (RIDGE_ORDER_DRAWS,)))
    return float(np.std(np.log(x)))


def _ridge_order(priors: dict[str, Prior]) -> tuple[str, ...]:
    ridge = [k for k in RIDGE_PARAMETERS if k in priors and priors[k].per is None]
    if len(ridge) < 2:
        return ()
    return tuple(sorted(ridge, key=lambda k: _prior_log_sd(priors[k])))


def _block_data(scene: Scene, obs: Observations, spec: Spec, kind: int, idx) -> dict:
    out: dict = {
        "codes": {c: jnp.asarray(codes[idx]) for c, (codes, _l) in obs.groups.items()},
        "fields": {f: jnp.asarray(_fill_row_field(scene, obs, f, idx)) for f in spec.fields},
    }
    if kind == KIND_POINT:
        out["log_y"] = jnp.log(jnp.asarray(obs.max_range_m[idx]))
    elif kind == KIND_CENSORED:
        out["log_lo"] = jnp.log(jnp.asarray(obs.range_lo_m[idx]))
        out["log_hi"] = jnp.log(jnp.asarray(obs.range_hi_m[idx]))
    else:
        out["range_m"] = jnp.asarray(obs.range_m[idx])
        out["shots"] = jnp.asarray(obs.shots[idx])
        out["detections"] = jnp.asarray(obs.detections[idx])
    return out


def _fill_row_field(scene: Scene, obs: Observations, field: str, idx) -> np.ndarray:
    """A per-row field column for rows ``idx`` (file units), empty cells taking the
    scene's value; an empty cell with no scene value to fall back on is an error."""
    vals = np.asarray(obs.overrides[field], float)[idx]
    missing = np.isnan(vals)
    if not missing.any():
        return vals
    internal = schema.field(field).si_key
    if internal not in scene.params:
        row = int(idx[np.flatnonzero(missing)[0]]) + 2
        raise CalibrationError(
            f"{obs.path}: row {row}, column {obs_col(obs, field)!r}:"
            " empty, and the scene has no value to fall back on"
        )
    base = np.asarray(scene.params[internal], float)
    base = schema.to_file(field, base, np)
    return np.where(missing, base, vals)


def build_problem(
    scene: Scene,
    obs: Observations,
    priors: dict[str, Prior] | None = None,
    *,
    likelihood: str = "range",
    robust: bool = False,
    newton_steps: int = DEFAULT_NEWTON_STEPS,
) -> Problem:
    """Resolve scene, observations and priors into a :class:`Problem` (validates)."""
    if likelihood not in LIKELIHOODS:
        raise CalibrationError(f"likelihood must be 'range' or 'signal', got {likelihood!r}")
    try:
        check_newton_steps(newton_steps)
    except ValueError as e:
        raise CalibrationError(str(e)) from None
    priors = _resolve_priors(scene, obs, priors)
    if np.any(obs.kind == KIND_TRIAL) and "threshold_factor" not in scene.params:
        raise CalibrationError(
            f"{scene.config.source_path}: receiver.threshold_factor: "
            "detection-trial rows need N_f for P_d"
        )
    for pr in priors.values():  # per-group argument tables must cover the labels
        if pr.per is not None:
            try:
                pr.kw_for(obs.groups[pr.per][1])
            except ValueError as e:
                raise PriorError(f"{obs.path}: column {pr.per!r}: {e}") from None
    spec = Spec(
        priors=tuple(sorted(priors.items())),
        groups=tuple((c, tuple(labels)) for c, (_codes, labels) in obs.groups.items()),
        counts=tuple(int(np.sum(obs.kind == k)) for k in (KIND_POINT, KIND_CENSORED, KIND_TRIAL)),
        fields=tuple(obs.overrides),
        likelihood=likelihood,
        robust=bool(robust),
        newton_steps=int(newton_steps),
        ridge=_ridge_order(priors),
    )
    data: dict = {"scene": scene}
    for kind, block in enumerate(BLOCKS):
        if spec.counts[kind]:
            data[block] = _block_data(scene, obs, spec, kind, obs.rows(kind))
    if obs.groups:
        data["row_codes"] = {c: jnp.asarray(codes) for c, (codes, _l) in obs.groups.items()}
    ident = [f for f in spec.fields if f in IDENTIFYING_FIELDS]
    if ident:
        every = np.arange(obs.n)
        data["row_fields"] = {f: jnp.asarray(_fill_row_field(scene, obs, f, every)) for f in ident}
    # Fail now, with the column's name, if a per-row value does not fit the scene.
    for field in spec.fields:
        try:
            with_params(scene, **{field: jnp.asarray(obs.overrides[field])})
        except SceneError as e:
            raise CalibrationError(f"{obs.path}: column {obs_col(obs, field)!r}: {e}") from None
    return Problem(spec, data, scene, obs)


def obs_col(obs: Observations, field: str) -> str:
    """The data column that sets a dotted scene ``field`` (the field itself if none)."""
    return next((c for c, f in obs.override_columns.items() if f == field), field)
