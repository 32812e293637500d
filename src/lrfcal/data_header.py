"""Observation CSV headers: which column is a range, a count, a group or an override.

:func:`parse_header` sorts the header of an observations file (DESIGN.md, Observations)
into a :class:`Header`; :mod:`lrfcal.data` then parses each row by its kind. The
primitives both use (:class:`ObservationError`, :func:`parse_float`) live here.
"""

from __future__ import annotations

import dataclasses
import math

from lrfcal import schema
from lrfcal.errors import LrfcalError
from lrfcal.scene import SceneError, resolve_field

__all__ = [
    "ObservationError",
    "Header",
    "parse_header",
    "header_cells",
    "parse_float",
    "split_unit",
    "GROUP_COLUMNS",
    "RANGE_COLUMNS",
    "RANGE_TARGET",
    "HASH_RULE",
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

# A '#' inside a cell is refused rather than read as a comment: "clear  # bad day" would
# otherwise be a new condition label (its own α) or, cut at the '#', hide a typo.
HASH_RULE = (
    "'#' inside a cell (comments must be whole lines starting with '#'; "
    "labels and numbers cannot contain '#')"
)


class ObservationError(LrfcalError, ValueError):
    """Bad observation input; the message names the file, row and column."""


def parse_float(text: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ObservationError(f"{where}: not a number: {text!r}") from None
    if not math.isfinite(v):
        raise ObservationError(f"{where}: must be finite, got {text!r}")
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


def header_cells(cells: list[str], where: str) -> list[str]:
    """The stripped header cells (ObservationError for a '#' in one)."""
    header = [h.strip() for h in cells]
    for h in header:
        if "#" in h:
            raise ObservationError(f"{where}, column {h!r}: {HASH_RULE}")
    return header


def parse_header(cells: list[str], where: str) -> Header:
    """Sort the header cells into range, count, group and override columns.

    Args:
        cells: the header row's cells.
        where: ``"<file>: row 1 (header)"`` for the messages.

    Raises:
        ObservationError: naming the column.
    """
    header = header_cells(cells, where)
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise ObservationError(f"{where}, column {dup!r}: appears twice in the header")
    hd = Header(header, {}, {}, [], [])
    for col in header:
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
