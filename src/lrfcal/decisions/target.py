"""Inputs of ``lrfcal plan``: the forecast quantity (``--target``) and the candidate file.

Target syntax (``--target``)::

    rmax                          log reported R_max at the scene's own atmosphere
    rmax:visibility_km=10         ... at a stated condition (any scene field, file units)
    rmax:condition=haze           ... under a calibrated group (its α draws)
    r_pd:0.9,visibility_km=10     log reported R_p, the range where P_d = 0.9
    eig                           expected information gain on the parameters
                                  (log C·ρ·cos φ and α per condition) [nats]

Items after the first ``:`` are comma-separated ``KEY=VALUE``: a group column of the
calibration data (``condition``, ``target``, ``unit``) takes a label; anything else is
a scene field (``extinction_per_km``, ``incidence_deg``, ...) and takes a number. A
field replaces the draws of the parameter it sets (``visibility_km`` replaces α, as in
``lrfcal forecast``); a per-group parameter whose group the target does not name stays
at the scene file's value (so plain ``rmax`` is the scene's own condition).

Candidate file (CSV, ``#`` lines are comments; the observation CSV style of
``data/README.md`` without the observed values), or a pandas DataFrame or xarray
Dataset with the same columns (read by the observations' reader,
:func:`lrfcal._io.read_table`): one candidate trial per row.

* ``range_m`` (or ``range_km``) and ``shots`` filled: a **trial** row (a binomial count
  of detections at that reported range; needs a scene with a noise model,
  ``receiver.threshold_factor``);
* both empty (or the columns absent): a **point** row (one measured max range,
  log-normal scatter ``sigma_obs``);
* group columns ``condition``, ``target``, ``unit`` (labels of the calibration data),
  scene fields as per-row overrides (empty: the scene's value), and an optional
  ``name`` column (a label for the tables).

A **new condition** (weather the calibration data did not see), where the posterior
has α per condition: a row whose ``visibility_km`` or ``extinction_per_km`` cell is
filled, with its ``condition`` empty or a label of its own, is a trial at that known
extinction (α is the stated value, exactly as ``lrfcal forecast --visibility-km``
replaces α's draws: the scene's visibility model gives α); a row with its
``condition`` empty, ``new`` or a new label and no stated extinction takes α from the
population (a fresh draw of the partially pooled α per posterior draw; rows with the
same new label share it), which needs ``pool = "partial"``. A calibrated label with a
stated extinction is refused (its α has posterior draws). Every candidate's
``alpha`` column in the ranking says which α it used. A stated α is exact in the
model: where the visibility-to-α conversion is itself uncertain (a visibility meter,
Kim's q), its score is an upper bound on what the trial teaches.

The observed columns (``max_range_m``, ``detections``, ``range_lo_m``...) are refused:
a candidate has not been run yet.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lrfcal._io import read_table
from lrfcal.counts import MAX_PLAN_CANDIDATES
from lrfcal.errors import ForecastError, PlanError, SceneError
from lrfcal.forecasting.request import check_group
from lrfcal.inference.observations import GROUP_COLUMNS, GroupLabels, Observations, parse_float
from lrfcal.scene.fields import RANGE_UNITS, fields_setting
from lrfcal.scene.scene import Scene, resolve_field, validate_override

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr

__all__ = ["Target", "parse_target", "Candidates", "NewCondition", "load_candidates"]

KINDS = ("rmax", "r_pd", "eig")
_OBSERVED = ("max_range", "range_lo", "range_hi", "detections")
#: Scene fields that state a row's extinction (so its α is a known value): those that
#: set α in the scene schema.
ATMOSPHERE_FIELDS = fields_setting("alpha_per_km")
#: Words of a candidate's ``alpha`` column (which α its prediction used).
ALPHA_SOURCES = {
    "calibrated": "the posterior draws of a calibrated condition",
    "stated": "the stated visibility/extinction of a new condition (a known value)",
    "population": "a new condition drawn from the population (partial pooling)",
    "fixed": "α is not calibrated: the scene's or the row's own value",
}


@dataclasses.dataclass(frozen=True)
class Target:
    """A parsed ``--target``: kind, P_d level (``r_pd``), scene fields, group labels."""

    kind: str
    p: float | None = None
    fields: tuple[tuple[str, float], ...] = ()
    group: tuple[tuple[str, str], ...] = ()
    text: str = "rmax"

    @property
    def is_variance(self) -> bool:
        return self.kind != "eig"


def parse_target(text: str, scene: Scene | None = None, posterior=None) -> Target:
    """Parse a target string (module docstring); errors are :class:`PlanError`."""
    where = f"--target {text!r}"
    head, _, rest = str(text).strip().partition(":")
    head = head.strip()
    if head not in KINDS:
        raise PlanError(f"{where}: unknown quantity {head!r} (use rmax, r_pd:P or eig)")
    items = [s.strip() for s in rest.split(",")] if rest.strip() else []
    if head == "eig" and items:
        raise PlanError(f"{where}: eig takes no arguments (it is on all calibrated parameters)")
    p = None
    if head == "r_pd":
        if not items or "=" in items[0]:
            raise PlanError(f"{where}: r_pd needs a detection probability first (r_pd:0.9)")
        try:
            p = float(items.pop(0))
        except ValueError:
            raise PlanError(f"{where}: P_d level: not a number") from None
        if not 0.0 < p < 1.0:
            raise PlanError(f"{where}: P_d level must be in (0, 1), got {p:g}")
    fields, group = {}, {}
    for item in items:
        key, eq, val = (s.strip() for s in item.partition("="))
        if not eq or not key or not val:
            raise PlanError(f"{where}: {item!r}: expected KEY=VALUE")
        if key in fields or key in group:
            raise PlanError(f"{where}: {key}: given twice")
        if key in GROUP_COLUMNS:
            group[key] = val
            continue
        try:
            resolve_field(key)
            v = float(val)
        except SceneError as e:
            raise PlanError(f"{where}: {e}") from None
        except ValueError:
            raise PlanError(f"{where}: {key}: not a number: {val!r}") from None
        try:
            validate_override(scene, key, v, where)
        except SceneError as e:
            raise PlanError(str(e)) from None
        fields[key] = v
    if posterior is not None and group:
        try:
            check_group(posterior, group, where)
        except ForecastError as e:
            raise PlanError(str(e)) from None
    return Target(head, p, tuple(fields.items()), tuple(group.items()), str(text).strip())


@dataclasses.dataclass(frozen=True)
class NewCondition:
    """A condition the calibration data did not see (module docstring): its label,
    and either the stated extinction (``field`` and ``value`` in file units, α a known
    value) or ``field=None`` (α drawn from the population)."""

    label: str
    field: str | None = None
    value: float | None = None

    @property
    def source(self) -> str:
        return "population" if self.field is None else "stated"


@dataclasses.dataclass(frozen=True)
class Candidates:
    """Candidate trials: ``obs`` is an
    :class:`~lrfcal.inference.observations.Observations` whose observed values are
    placeholders (max range 1 m, 0 detections: never used), with the group
    codes in the posterior's label order. ``names`` label the rows; ``rows`` say
    where each is in the file (``row 3``).

    ``alpha`` says per row which α its prediction uses (a key of
    :data:`ALPHA_SOURCES`); ``alpha_column`` is the group column α is per (or None).
    Codes of that column at or past the calibration data's labels index
    ``new_conditions`` (code − number of labels): those α values are appended to the
    calibrated ones (:func:`lrfcal.decisions.plan.parameter_draws`)."""

    obs: Observations
    names: tuple[str, ...]
    rows: tuple[str, ...]
    alpha: tuple[str, ...] = ()
    alpha_column: str | None = None
    new_conditions: tuple[NewCondition, ...] = ()

    @property
    def n(self) -> int:
        return self.obs.n

    def _label(self, col: str, i: int) -> str:
        codes, labels = self.obs.groups[col]
        c = int(codes[i])
        if c < len(labels):
            return str(labels[c])
        new = self.new_conditions[c - len(labels)]
        return new.label or "(new)"

    def describe(self, i: int) -> str:
        """One line: kind, range and shots, groups and overrides of candidate ``i``."""
        o = self.obs
        parts = ["trial" if o.kind[i] == 2 else "point"]
        if o.kind[i] == 2:
            parts.append(f"{o.range_m[i]:g} m x {int(o.shots[i])}")
        for col in o.groups:
            parts.append(f"{col}={self._label(col, i)}")
        new = self.new_condition(i)
        if new is not None and new.field is not None:
            parts.append(f"{new.field.rpartition('.')[2]}={new.value:g}")
        for col, field in o.override_columns.items():
            v = o.overrides[field][i]
            if not np.isnan(v):
                parts.append(f"{col}={v:g}")
        return " ".join(parts)

    def new_condition(self, i: int) -> NewCondition | None:
        """The new condition of candidate ``i`` (None: a calibrated one, or α fixed)."""
        if self.alpha_column is None:
            return None
        codes, labels = self.obs.groups[self.alpha_column]
        c = int(codes[i])
        return self.new_conditions[c - len(labels)] if c >= len(labels) else None


def _number(text: str, where: str, integer: bool = False) -> float:
    v = parse_float(text, where, PlanError)
    if v <= 0 or (integer and v != int(v)):
        what = "a positive integer" if integer else "a positive number"
        raise PlanError(f"{where}: expected {what}, got {text!r}")
    return v


def _header(where: str, header: tuple[str, ...]):
    fields, range_col = {}, None
    for col in header:
        if col in (*GROUP_COLUMNS, "shots", "name"):
            continue
        if col in ("range_m", "range_km"):
            if range_col:
                raise PlanError(f"{where}, column {col!r}: range given twice")
            range_col = col
            continue
        if any(col.startswith(b) for b in _OBSERVED):
            raise PlanError(
                f"{where}, column {col!r}: an observed value; candidates "
                "have none (point rows: no range; trial rows: range_m and shots)"
            )
        try:
            fields[col] = resolve_field(col)
        except SceneError:
            raise PlanError(
                f"{where}, column {col!r}: unknown column (expected "
                "range_m/range_km, shots, name, condition/target/unit or a scene field)"
            ) from None
    if (range_col is None) != ("shots" not in header):
        missing = "shots" if range_col else "range_m"
        raise PlanError(f"{where}, column {missing!r}: missing (trial rows)")
    return fields, range_col


def _alpha_prior(posterior) -> tuple[str | None, bool]:
    """(the group column α is per, whether it is partially pooled); (None, False) where
    α is not calibrated per group (or there is no posterior)."""
    if posterior is None:
        return None, False
    a = json.loads(posterior.attrs.get("priors_json", "{}")).get("alpha_per_km") or {}
    if not a.get("per"):
        return None, False
    return str(a["per"]), a.get("pool") == "partial"


def _new_condition(
    where: str, cell, col: str, known: list[str], stated, pooled: bool
) -> NewCondition | None:
    """The new condition of one row (None: a calibrated one); errors name the cell."""
    lab = cell.get(col, "")
    if stated:
        (fcol, field, value), *more = stated
        if more:
            raise PlanError(
                f"{where}, column {more[0][0]!r}: the extinction is stated twice "
                f"(also {fcol!r}): give one"
            )
        if lab in known:
            raise PlanError(
                f"{where}, column {fcol!r}: {col} {lab!r} is a calibrated {col} "
                f"(its α has posterior draws); to plan a trial in a new {col} at this "
                f"{fcol}, leave {col!r} empty or give the new {col} a label of its own"
            )
        return NewCondition(lab, field, float(value))
    if lab in known:
        return None
    if pooled:
        return NewCondition(lab or "new")
    hint = (
        f"a trial in a new {col} needs its visibility_km or extinction_per_km (α per "
        f"{col} is not partially pooled)"
    )
    if not lab:
        raise PlanError(f"{where}, column {col!r}: empty group label; {hint}")
    raise PlanError(
        f"{where}, column {col!r}: {lab!r} is not a {col} of the calibration data "
        f"(known: {', '.join(known)}); {hint}"
    )


def load_candidates(source: str | Path | pd.DataFrame | xr.Dataset, posterior=None) -> Candidates:
    """Read candidates (module docstring): a CSV path, or a pandas DataFrame or xarray
    Dataset with its columns, read as observations are
    (:func:`lrfcal.inference.observations.load_observations`: the same reader, checks and
    messages, ``DataFrame`` or ``Dataset`` in place of the path). With ``posterior``,
    group labels must be the calibration data's (codes follow its label order), or name
    a new condition."""
    table = read_table(source, what="candidate", error=PlanError)
    header, body = table.header, table.rows
    fields, range_col = _header(table.header_where, header)
    known = json.loads(posterior.attrs.get("group_labels", "{}")) if posterior is not None else {}
    acol, pooled = _alpha_prior(posterior)
    stated_cols = {c: f for c, f in fields.items() if acol and f in ATMOSPHERE_FIELDS}
    known_a = [str(x) for x in known.get(acol, [])] if acol else []
    n = len(body)
    if n > MAX_PLAN_CANDIDATES:  # before any (draws × candidates) array
        raise PlanError(
            f"{table.source}: {n} candidate rows, above the bound of {MAX_PLAN_CANDIDATES}"
        )
    nan = np.full(n, np.nan)
    kind = np.zeros(n, np.int32)
    range_m, shots = nan.copy(), nan.copy()
    overrides = {f: nan.copy() for f in fields.values()}
    labels = {c: [] for c in header if c in GROUP_COLUMNS and c != acol}
    names, alpha, news, a_codes = [], [], [], np.zeros(n, np.int32)
    for r, row in enumerate(body):
        where, cell = table.where(row), row.cells
        rc, sc = cell.get(range_col, "") if range_col else "", cell.get("shots", "")
        if bool(rc) != bool(sc):
            col = range_col if not rc else "shots"
            raise PlanError(f"{where}, column {col!r}: empty (a trial needs both)")
        if rc:
            scale = RANGE_UNITS["km"] if range_col == "range_km" else 1.0
            range_m[r] = _number(rc, f"{where}, column {range_col!r}") * scale
            shots[r] = _number(sc, f"{where}, column 'shots'", integer=True)
            kind[r] = 2
        for c, field in fields.items():
            if cell[c]:
                at = f"{where}, column {c!r}"
                v = parse_float(cell[c], at, PlanError)
                try:
                    validate_override(None, field, v, at)
                except SceneError as e:
                    raise PlanError(str(e)) from None
                overrides[field][r] = v
        if acol:
            stated = [(c, f, overrides[f][r]) for c, f in stated_cols.items() if cell[c]]
            new = _new_condition(where, cell, acol, known_a, stated, pooled)
            if new is None:
                alpha.append("calibrated")
                a_codes[r] = known_a.index(cell[acol])
            else:
                alpha.append(new.source)
                if new not in news:
                    news.append(new)
                a_codes[r] = len(known_a) + news.index(new)
        else:
            alpha.append("fixed")
        for c in labels:
            lab = cell[c]
            if not lab:
                raise PlanError(f"{where}, column {c!r}: empty group label")
            if known and lab not in [str(x) for x in known.get(c, [lab])]:
                raise PlanError(
                    f"{where}, column {c!r}: {lab!r} is not a {c} of the "
                    f"calibration data (known: {', '.join(map(str, known[c]))})"
                )
            labels[c].append(lab)
        names.append(cell.get("name") or row.label)
    groups = {}
    if acol:
        groups[acol] = (a_codes, GroupLabels(known_a, {}))
    for c, labs in labels.items():
        order = [str(x) for x in known[c]] if c in known else list(dict.fromkeys(labs))
        gl = GroupLabels(order, {})
        groups[c] = (np.array([order.index(x) for x in labs], np.int32), gl)
    for c, f in stated_cols.items():  # consumed into the new conditions' α
        del fields[c], overrides[f]
    obs = Observations(
        kind=kind,
        max_range_m=np.where(kind == 0, 1.0, np.nan),
        range_lo_m=nan.copy(),
        range_hi_m=nan.copy(),
        range_m=range_m,
        shots=shots,
        detections=np.where(kind == 2, 0.0, np.nan),
        groups=groups,
        overrides=overrides,
        override_columns=fields,
        path=table.source,
        sha256=table.sha256,
    )
    return Candidates(
        obs, tuple(names), tuple(row.label for row in body), tuple(alpha), acol, tuple(news)
    )
