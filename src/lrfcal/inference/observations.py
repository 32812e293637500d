"""Observations: a table of maximum-detectable-range measurements, validated row by row.

The table is a CSV file, a pandas DataFrame or an xarray Dataset with the same columns;
all three are read by one reader (:func:`lrfcal._io.read_table`), so every check and
every message is the same, with ``DataFrame`` or ``Dataset`` in place of the path. Rows
are numbered as in the CSV the table would write: the header is row 1, ``df.iloc[i]``
is row ``i + 2``. An in-memory cell that is None, NaN or pandas NA is an empty cell;
numbers are read back exactly (:func:`lrfcal._io.cell_text`).

Each row is one of three kinds, chosen by which cells it fills (DESIGN.md, Contract):

* **point**: ``max_range_m`` (or ``max_range_km``), the range at which the target was lost;
* **censored**: ``range_lo_m`` and ``range_hi_m`` (or ``_km``): detected at lo, lost at hi;
* **trial**: ``range_m`` (or ``range_km``), ``shots`` and ``detections``.

Optional group columns ``condition``, ``target``, ``unit`` label rows (priors can take
one parameter per group). Any other column must be a scene field (``extinction_per_km``,
``visibility_km``, ``incidence_deg``, ``target.reflectance``, ...) and overrides the
scene for that row. Every bad cell raises :class:`ObservationError` naming the file, the
row (1-based, header = row 1; blank and ``#`` comment lines are not rows, so the
message adds the file's line number where it differs) and the column. Nothing is
dropped; the file is only read. A comment is a whole line whose first non-blank
character is ``#``; a ``#`` inside a cell (``clear  # bad day``) is an error, not a
comment.

:func:`parse_header` sorts the header into a :class:`Header` (which column is a range,
a count, a group or an override); each row is then parsed by its kind.
:func:`parse_float` is the one cell-to-number rule (also for plan candidates and
climatologies).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lrfcal._io import TableRow, read_table
from lrfcal.errors import ObservationError, SceneError
from lrfcal.scene import fields as schema
from lrfcal.scene.scene import resolve_field, validate_override

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr

__all__ = [
    "Header",
    "parse_header",
    "parse_float",
    "split_unit",
    "GROUP_COLUMNS",
    "RANGE_COLUMNS",
    "RANGE_TARGET",
    "Observations",
    "GroupLabels",
    "load_observations",
    "KIND_NAMES",
    "split_observations",
]


GROUP_COLUMNS = ("condition", "target", "unit")


RANGE_COLUMNS = {
    "max_range": "point",
    "range_lo": "censored",
    "range_hi": "censored",
    "range": "trial",
}


#: Range column base -> the Observations attribute (metres) it fills.
RANGE_TARGET = {
    "max_range": "max_range_m",
    "range_lo": "range_lo_m",
    "range_hi": "range_hi_m",
    "range": "range_m",
}


def parse_float(text: str, where: str, error: type[Exception] = ObservationError) -> float:
    """A cell's finite number; ``error`` (one line: ``where``, the text) otherwise."""
    try:
        v = float(text)
    except ValueError:
        raise error(f"{where}: not a number: {text!r}") from None
    if not math.isfinite(v):
        raise error(f"{where}: must be finite, got {text!r}")
    return v


def split_unit(col: str):
    for base in sorted(RANGE_COLUMNS, key=len, reverse=True):
        if col.startswith(base + "_"):
            return base, col[len(base) + 1 :]
    return None, None


@dataclasses.dataclass
class Header:
    """The columns of an observation CSV, sorted by role.

    Attributes:
        columns: every column, in file order.
        ranges: range base (``max_range``, ``range_lo``, ...) -> (column, factor to m).
        overrides: column -> dotted scene field.
        groups: group columns (``condition``, ``target``, ``unit``) present.
        counts: ``shots``/``detections`` columns present.
    """

    columns: list[str]
    ranges: dict[str, tuple[str, float]]
    overrides: dict[str, str]
    groups: list[str]
    counts: list[str]


def parse_header(header, where: str) -> Header:
    """Sort the header into range, count, group and override columns.

    Args:
        header: the column names as :func:`lrfcal._io.read_table` reads them (stripped,
            none twice, no ``#``).
        where: ``"<file>: row 1 (header)"`` for the messages.

    Raises:
        ObservationError: naming the column.
    """
    hd = Header(list(header), {}, {}, [], [])
    for col in hd.columns:
        if col in GROUP_COLUMNS:
            hd.groups.append(col)
        elif col in ("shots", "detections"):
            hd.counts.append(col)
        elif split_unit(col)[0] is not None:
            _range_column(hd, col, where)
        else:
            hd.overrides[col] = _override_column(col, where)
    _check_kinds(hd, where)
    return hd


def _range_column(hd: Header, col: str, where: str) -> None:
    base, unit = split_unit(col)
    if unit not in schema.RANGE_UNITS:
        raise ObservationError(
            f"{where}, column {col!r}: unknown unit suffix {unit!r} (use _m or _km)"
        )
    if base in hd.ranges:
        raise ObservationError(
            f"{where}, column {col!r}: {base} given twice ({hd.ranges[base][0]} and {col})"
        )
    hd.ranges[base] = (col, schema.RANGE_UNITS[unit])


def _override_column(col: str, where: str) -> str:
    try:
        field = resolve_field(col)
    except SceneError:
        raise ObservationError(
            f"{where}, column {col!r}: unknown column (expected max_range_m/_km, "
            f"range_lo_m/range_hi_m, range_m+shots+detections, {', '.join(GROUP_COLUMNS)}"
            ", or a scene field such as extinction_per_km)"
        ) from None
    if field in ("calibration.operational_coefficient",):
        raise ObservationError(f"{where}, column {col!r}: C is inferred, not an override")
    return field


def _check_kinds(hd: Header, where: str) -> None:
    """Each row kind present has all its columns, in one unit."""
    rc, counts = hd.ranges, hd.counts
    if "range_lo" in rc and "range_hi" in rc:
        ulo, uhi = rc["range_lo"][0].rsplit("_", 1)[1], rc["range_hi"][0].rsplit("_", 1)[1]
        if ulo != uhi:
            raise ObservationError(
                f"{where}, column {rc['range_hi'][0]!r}: unit does not match {rc['range_lo'][0]!r}"
            )
    if ("range_lo" in rc) != ("range_hi" in rc):
        missing = "range_hi_m" if "range_lo" in rc else "range_lo_m"
        raise ObservationError(f"{where}, column {missing!r}: missing (censored rows need both)")
    if ("range" in rc or counts) and not ("range" in rc and set(counts) == {"shots", "detections"}):
        missing = next(
            c
            for c in ("range_m", "shots", "detections")
            if c not in counts and not (c == "range_m" and "range" in rc)
        )
        raise ObservationError(
            f"{where}, column {missing!r}: missing (trial rows need range_m, shots and detections)"
        )
    if not rc:
        raise ObservationError(
            f"{where}: no range column (max_range_m, range_lo_m/range_hi_m or range_m)"
        )


KIND_POINT, KIND_CENSORED, KIND_TRIAL = 0, 1, 2


KIND_NAMES = ("point", "censored", "trial")


_ARRAYS = ("max_range_m", "range_lo_m", "range_hi_m", "range_m", "shots", "detections")


class GroupLabels(tuple):
    """The labels of one group column, in first-seen order (a plain tuple to compare,
    hash and store), which also knows the row where each label first appears, so that a
    label a prior table lacks can be named with its file and row."""

    def __new__(cls, labels=(), first_row=None):
        self = super().__new__(cls, labels)
        self.first_row = dict(first_row or {})
        return self

    def __getnewargs__(self):
        return (tuple(self), self.first_row)

    def where(self, label: str) -> str:
        """'row N' (with the file line) where ``label`` first appears, or ''."""
        return self.first_row.get(label, "")


@dataclasses.dataclass(frozen=True)
class Observations:
    """Validated observations, all ranges in metres.

    Attributes:
        kind: int array, 0 point / 1 censored / 2 trial, per row.
        max_range_m, range_lo_m, range_hi_m, range_m, shots, detections: float arrays,
            NaN where the row's kind does not use the column.
        groups: column -> (codes per row, labels in first-seen order).
        overrides: dotted scene field -> float array (NaN: the scene's value).
        path, sha256: provenance: the path as given and the sha256 of the file's bytes,
            or ``DataFrame``/``Dataset`` and the sha256 of that table as CSV text
            (:func:`lrfcal._io.read_table`).
    """

    kind: np.ndarray
    max_range_m: np.ndarray
    range_lo_m: np.ndarray
    range_hi_m: np.ndarray
    range_m: np.ndarray
    shots: np.ndarray
    detections: np.ndarray
    groups: dict[str, tuple[np.ndarray, tuple[str, ...]]]
    overrides: dict[str, np.ndarray]
    override_columns: dict[str, str]
    path: str = "<memory>"
    sha256: str = ""

    @property
    def n(self) -> int:
        return int(self.kind.shape[0])

    def rows(self, kind: int) -> np.ndarray:
        return np.flatnonzero(self.kind == kind)

    def counts(self) -> dict[str, int]:
        return {KIND_NAMES[k]: int(np.sum(self.kind == k)) for k in range(3)}


def _row_kind(hd: Header, cell: dict[str, str], out: dict, r: int, where: str) -> str:
    """Read the range and count cells of row ``r`` into ``out``; its one kind."""
    kinds = set()
    for base, (col, factor) in hd.ranges.items():
        if cell[col] == "":
            continue
        v = parse_float(cell[col], f"{where}, column {col!r}")
        if v <= 0:
            raise ObservationError(
                f"{where}, column {col!r}: range must be positive, got {cell[col]}"
            )
        if v * factor not in schema.RANGE_BOUNDS:
            raise ObservationError(
                f"{where}, column {col!r}: range {cell[col]} is outside "
                f"{schema.RANGE_BOUNDS.text()} m (every length is bounded at "
                f"{schema.MAX_LENGTH_M:g} m, where float64 physics stops being finite)"
            )
        out[RANGE_TARGET[base]][r] = v * factor
        kinds.add(RANGE_COLUMNS[base])
    for c in hd.counts:
        if cell[c] == "":
            continue
        v = parse_float(cell[c], f"{where}, column {c!r}")
        if v < 0 or v != int(v):
            raise ObservationError(
                f"{where}, column {c!r}: expected a non-negative integer, got {cell[c]}"
            )
        out[c][r] = v
        kinds.add("trial")
    if len(kinds) != 1:
        kind_cols = [col for col, _ in hd.ranges.values()] + hd.counts
        if kinds:
            what = "cells of several kinds (" + ", ".join(sorted(kinds)) + ")"
            kind_cols = [c for c in kind_cols if cell[c] != ""]
        else:
            what = "no range"
        cols = ", ".join(repr(c) for c in kind_cols)
        raise ObservationError(
            f"{where}, column{'s' if len(kind_cols) > 1 else ''} {cols}: {what}; "
            "fill exactly one of max_range, range_lo+range_hi, range+shots+detections"
        )
    return kinds.pop()


def _check_point(hd: Header, cell: dict, out: dict, r: int, where: str) -> None:
    """A point row: its one range cell is all it needs (read by :func:`_row_kind`)."""


def _check_censored(hd: Header, cell: dict, out: dict, r: int, where: str) -> None:
    """A censored row: both bounds, lo below hi."""
    lo, hi = out["range_lo_m"][r], out["range_hi_m"][r]
    if np.isnan(lo) or np.isnan(hi):
        col = hd.ranges["range_hi" if np.isnan(hi) else "range_lo"][0]
        raise ObservationError(f"{where}, column {col!r}: empty (censored rows need both bounds)")
    if lo >= hi:
        c_lo, c_hi = hd.ranges["range_lo"][0], hd.ranges["range_hi"][0]
        raise ObservationError(
            f"{where}, column {c_hi!r}: range_lo must be below range_hi, got "
            f"{cell[c_lo]} >= {cell[c_hi]}"
        )


def _check_trial(hd: Header, cell: dict, out: dict, r: int, where: str) -> None:
    """A trial row: range, shots and detections, 0 <= detections <= shots, shots >= 1."""
    for c in ("range_m", "shots", "detections"):
        if np.isnan(out[c][r]):
            col = hd.ranges["range"][0] if c == "range_m" else c
            raise ObservationError(
                f"{where}, column {col!r}: empty (trial rows need range, shots and detections)"
            )
    if out["detections"][r] > out["shots"][r]:
        raise ObservationError(
            f"{where}, column 'detections': {int(out['detections'][r])} detections > "
            f"{int(out['shots'][r])} shots"
        )
    if out["shots"][r] == 0:
        raise ObservationError(f"{where}, column 'shots': must be >= 1")


#: One check per row kind, in the order of KIND_NAMES.
_ROW_CHECKS = {"point": _check_point, "censored": _check_censored, "trial": _check_trial}


def _row_overrides(hd: Header, cell: dict, overrides: dict, r: int, where: str) -> None:
    """Per-row scene overrides, range-checked as the scene loader checks the field."""
    for c, field in hd.overrides.items():
        if cell[c] == "":
            continue
        at = f"{where}, column {c!r}"
        v = parse_float(cell[c], at)
        try:
            validate_override(None, field, v, at)
        except SceneError as e:
            raise ObservationError(str(e)) from None
        overrides[field][r] = v


def _group_labels(hd: Header, body: list[TableRow]) -> dict:
    """Group column -> (codes per row, labels in first-seen order); labels already
    checked non-empty."""
    groups = {}
    for c in hd.groups:
        labels = [row.cells[c] for row in body]
        first_row: dict[str, str] = {}
        for row in body:
            first_row.setdefault(row.cells[c], row.label)
        uniq = GroupLabels(dict.fromkeys(labels), first_row)
        groups[c] = (np.array([uniq.index(x) for x in labels], np.int32), uniq)
    return groups


def load_observations(source: str | Path | pd.DataFrame | xr.Dataset) -> Observations:
    """Read and validate observations (see the module docstring).

    Args:
        source: a CSV path, or a pandas DataFrame or xarray Dataset with the CSV's columns
            (messages then name ``DataFrame`` or ``Dataset`` instead of the path;
            ``Observations.path`` is that name).

    Raises:
        ObservationError: one line naming the file, the row and the column.
    """
    table = read_table(source, what="observation", error=ObservationError)
    hd = parse_header(table.header, table.header_where)
    return _parse_rows(table, hd, table.rows)


def _parse_rows(table, hd: Header, rows) -> Observations:
    """The :class:`Observations` of ``rows`` (rows of ``table``, numbered as in it)."""
    n = len(rows)
    out = {k: np.full(n, np.nan) for k in _ARRAYS}
    overrides = {f: np.full(n, np.nan) for f in hd.overrides.values()}
    kind = np.full(n, -1, np.int32)
    for r, row in enumerate(rows):
        where, cell = table.where(row), row.cells
        k = _row_kind(hd, cell, out, r, where)
        _ROW_CHECKS[k](hd, cell, out, r, where)
        kind[r] = KIND_NAMES.index(k)
        for c in hd.groups:
            if cell[c] == "":
                raise ObservationError(f"{where}, column {c!r}: empty group label")
        _row_overrides(hd, cell, overrides, r, where)
    return Observations(
        kind=kind,
        **out,
        groups=_group_labels(hd, list(rows)),
        overrides=overrides,
        override_columns=dict(hd.overrides),
        path=table.source,
        sha256=table.sha256,
    )


def split_observations(
    source: str | Path | pd.DataFrame | xr.Dataset, by: str = "unit"
) -> dict[str, Observations | ObservationError]:
    """One table of several units' rows, split by the group column ``by``: label ->
    that unit's :class:`Observations` (the column ``by`` dropped from its groups), or
    the :class:`ObservationError` of its first bad row, so that one unit's bad data
    leave the others alone. Rows keep their numbers in the whole table, so a message
    names the row of the file. A table that cannot be read at all (its header, a row
    with a missing cell, a row with no label) raises.

    Raises:
        ObservationError: ``by`` is no group column of the header, a row has an empty
            ``by`` cell, or the table cannot be read (:func:`lrfcal._io.read_table`).
    """
    table = read_table(source, what="observation", error=ObservationError)
    if by not in GROUP_COLUMNS:
        raise ObservationError(
            f"{table.header_where}: --by {by!r}: not a group column ({', '.join(GROUP_COLUMNS)})"
        )
    if by not in table.header:
        raise ObservationError(f"{table.header_where}: no column {by!r} to split the rows by")
    units: dict[str, list[TableRow]] = {}
    for row in table.rows:
        label = row.cells[by]
        if label == "":
            raise ObservationError(f"{table.where(row)}, column {by!r}: empty group label")
        units.setdefault(label, []).append(row)
    header = tuple(c for c in table.header if c != by)
    hd = parse_header(header, table.header_where)
    out: dict[str, Observations | ObservationError] = {}
    for label, rows in units.items():
        try:
            out[label] = _parse_rows(table, hd, rows)
        except ObservationError as e:
            out[label] = e
    return out
