"""Output files are written whole or not at all: a temporary file beside the target,
then an atomic rename. One helper serves every writer in the package.

Tables (observations, plan candidates, climatologies) are read by one reader,
:func:`read_table`, from a CSV file, a pandas DataFrame or an xarray Dataset."""

from __future__ import annotations

import csv
import dataclasses
import errno
import hashlib
import io
import math
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from lrfcal.errors import OutputWriteError

__all__ = [
    "set_cf_attributes",
    "atomic_write",
    "atomic_text",
    "atomic_bytes",
    "atomic_netcdf",
    "read_table",
    "Table",
    "TableRow",
    "cell_text",
    "row_label",
    "HASH_RULE",
    "MEMORY_SOURCES",
]

#: errno values that mean the system, not the writer, refused the write: the write is
#: reported as an :class:`~lrfcal.errors.OutputWriteError` naming the file and the reason.
SYSTEM_WRITE_ERRORS = frozenset(
    {
        errno.ENOSPC,  # no space left on device
        errno.EDQUOT,  # disk quota exceeded
        errno.EFBIG,  # file too large (a file-size limit, ulimit -f)
        errno.EACCES,  # permission denied
        errno.EPERM,  # operation not permitted
        errno.EROFS,  # read-only file system
        errno.EIO,  # input/output error
    }
)


def set_cf_attributes(ds, lookup: Callable[[str, bool], tuple | None]) -> None:
    """Give every variable and coordinate of the xarray Dataset ``ds``, in place, the CF
    ``units`` (when not None) and ``long_name`` that ``lookup(name, is_coordinate)``
    returns as ``(units, long_name)``; one it returns None for is left as it is."""
    for name, var in ds.variables.items():
        found = lookup(str(name), name in ds.coords)
        if found is None:
            continue
        units, long_name = found
        if units is not None:
            var.attrs["units"] = units
        var.attrs["long_name"] = long_name


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it into place.

    The temporary name keeps the target's suffix (some writers pick the format from it);
    on any failure, Ctrl-C (KeyboardInterrupt) and SystemExit included, the temporary
    file is removed and ``path`` is untouched. The result gets the usual permissions
    (0666 minus the umask), not mkstemp's 0600. Missing parent folders are created (the
    CLI refuses a missing folder before it starts; see README, "Command line").

    A write the system refuses (:data:`SYSTEM_WRITE_ERRORS`: no space left, a file-size
    limit, permissions, a read-only file system, an I/O error) raises
    :class:`~lrfcal.errors.OutputWriteError`, one line naming ``path`` and the reason.
    """
    path = Path(path)
    existed = path.exists()
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.stem}.", suffix=path.suffix or ".tmp", dir=path.parent
        )
        os.close(fd)
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        if e.errno not in SYSTEM_WRITE_ERRORS or isinstance(e, OutputWriteError):
            raise
        reason = os.strerror(e.errno).lower()
        kept = "left as before" if existed else "not written"
        raise OutputWriteError(e.errno, f"{reason} writing {path}; {path} {kept}", str(path)) from e
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return path


def atomic_bytes(path: str | Path, data: bytes | memoryview) -> Path:
    """Write ``data`` to ``path`` atomically, flushed to the disk before the rename (so a
    file system that reports a full disk late, at close or sync, still fails here)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())

    return atomic_write(path, write)


def atomic_netcdf(path: str | Path, obj, **to_netcdf_kw) -> Path:
    """Write an xarray Dataset or DataTree to netCDF-4 at ``path`` atomically.

    The file is built in memory (h5netcdf) and then written with :func:`atomic_bytes`:
    HDF5 never writes to the disk itself, so a full disk or a file-size limit is one
    :class:`~lrfcal.errors.OutputWriteError`, not an HDF5 error stack and a crash when
    the half-written file is closed at exit."""
    to_netcdf_kw.setdefault("engine", "h5netcdf")
    return atomic_bytes(path, obj.to_netcdf(None, **to_netcdf_kw))


def atomic_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


# ------------------------------------------------------------------ the one row reader
#: Names of in-memory tables: messages say them in place of a file path, and a
#: provenance record keeps them as they are (they are not files).
MEMORY_SOURCES = ("DataFrame", "Dataset")

# A '#' inside a cell is refused rather than read as a comment: "clear  # bad day" would
# otherwise be a new condition label (its own α) or, cut at the '#', hide a typo.
HASH_RULE = (
    "'#' inside a cell (comments must be whole lines starting with '#'; "
    "labels and numbers cannot contain '#')"
)


def row_label(number: int, line: int) -> str:
    """'row N' (header = row 1), with the file line where it differs."""
    return f"row {number}" + (f" (line {line})" if line != number else "")


@dataclasses.dataclass(frozen=True)
class TableRow:
    """One data row: its number (the header is row 1; blank and comment lines are not
    rows), its file line (the number again for an in-memory table) and its cells
    (column -> stripped text, ``""`` for an empty cell)."""

    number: int
    line: int
    cells: dict[str, str]

    @property
    def label(self) -> str:
        return row_label(self.number, self.line)


@dataclasses.dataclass(frozen=True)
class Table:
    """A table read by :func:`read_table`: the source's display name (the path as
    given, ``DataFrame`` or ``Dataset``), the sha256 of its content, the header (stripped
    column names, file order) and the data rows."""

    source: str
    sha256: str
    header: tuple[str, ...]
    header_line: int
    rows: tuple[TableRow, ...]

    @property
    def header_where(self) -> str:
        """``"<source>: row 1 (header)"`` for header messages."""
        return f"{self.source}: {row_label(1, self.header_line)} (header)"

    def where(self, row: TableRow) -> str:
        """``"<source>: row N"`` for the messages about one row."""
        return f"{self.source}: {row.label}"


def cell_text(value) -> str:
    """The text of one in-memory cell, as a CSV of the table would hold it: ``""`` for a
    missing value (None, NaN, pandas NA and NaT: an empty cell, as ``read_csv`` reads
    one), an integer in decimal, a float in the shortest text that reads back to the same
    value of its dtype (``str``: 0.1 for a float32 0.1, not 0.10000000149011612),
    ``True``/``False`` for a bool (not a number), any other value its ``str``."""
    import numbers

    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, bytes):
        return value.decode("utf-8", "backslashreplace")
    if type(value).__name__ in ("bool", "bool_"):
        return str(bool(value))
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return "" if math.isnan(float(value)) else str(value)
    pd = sys.modules.get("pandas")
    if pd is not None and pd.api.types.is_scalar(value) and pd.isna(value):
        return ""
    return str(value)


def read_table(source, *, what: str, error: type[Exception]) -> Table:
    """Read the rows of a CSV file, a pandas DataFrame or an xarray Dataset.

    A file: UTF-8 (a BOM is dropped); blank lines and lines whose first non-blank
    character is ``#`` are comments, not rows; one CSV record per line. A DataFrame:
    its columns (the index is not read: ``reset_index()`` first to keep it). A Dataset:
    its data variables, one dimension (the rows) shared by all (coordinates are not
    read: ``reset_coords()`` first to keep them). In-memory cells become text by
    :func:`cell_text`, so every check on a cell is the file's.

    Checked here, for every source alike: the header's names (stripped) hold no ``#``
    and none appears twice; there is at least one data row; every row has one cell per
    column; no cell holds ``#`` (:data:`HASH_RULE`). The sha256 is of the file's bytes,
    or of the in-memory table written as CSV text (its header and cell texts).

    Args:
        what: the table's noun in messages (``observation``, ``candidate``, ...).
        error: the exception class raised, one line naming the source, row and column.
    """
    if _is_type(source, "pandas", "DataFrame"):
        name = "DataFrame"
        columns = [(c, source.iloc[:, j].array) for j, c in enumerate(source.columns)]
        head, body, digest = _memory_rows(name, columns, len(source), what, error)
    elif _is_type(source, "xarray", "Dataset"):
        name = "Dataset"
        head, body, digest = _memory_rows(name, *_dataset_columns(source, error), what, error)
    elif isinstance(source, (str, os.PathLike)):
        name = str(source)
        head, body, digest = _file_rows(Path(source), what, error)
    else:
        raise error(
            f"{what} table: expected a CSV path, a pandas DataFrame or an xarray Dataset, "
            f"got {type(source).__name__}"
        )
    (hline, hcells), rows = head, []
    header = tuple(h.strip() for h in hcells)
    hwhere = f"{name}: {row_label(1, hline)} (header)"
    for h in header:
        if "#" in h:
            raise error(f"{hwhere}, column {h!r}: {HASH_RULE}")
    for h in header:
        if header.count(h) > 1:
            raise error(f"{hwhere}, column {h!r}: appears twice in the header")
    if not body:
        raise error(f"{hwhere}: no data rows after the header")
    for number, (line, cells) in enumerate(body, start=2):
        where = f"{name}: {row_label(number, line)}"
        k, m = len(cells), len(header)
        if k != m:
            what_cells = (
                f"column {header[k]!r}: missing cell"
                if k < m
                else f"extra cells after the last column, {header[-1]!r}"
            )
            raise error(
                f"{where}: {k} cell{'s' if k != 1 else ''}, the header has {m} ({what_cells})"
            )
        row = {c: v.strip() for c, v in zip(header, cells, strict=True)}
        for c, v in row.items():
            if "#" in v:
                raise error(f"{where}, column {c!r}: {v!r}: {HASH_RULE}")
        rows.append(TableRow(number, line, row))
    return Table(name, digest, header, hline, tuple(rows))


def _is_type(obj, module: str, name: str) -> bool:
    # without importing the library: an object of it exists only if it is loaded
    mod = sys.modules.get(module)
    return mod is not None and isinstance(obj, getattr(mod, name))


def _file_rows(path: Path, what: str, error):
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise error(f"{path}: cannot read the {what} file ({e.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise error(
            f"{path}: line {line}: not UTF-8 text (byte {e.start}); save the CSV as UTF-8"
        ) from None
    lines = [
        (i + 1, ln)
        for i, ln in enumerate(text.splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise error(f"{path}: empty file (no header, no {what} rows)")
    rows = []
    for number, (line, ln) in enumerate(lines, start=1):
        try:
            rows.append((line, next(csv.reader([ln], strict=True))))
        except csv.Error as e:
            raise error(f"{path}: {row_label(number, line)}: not valid CSV ({e})") from None
    return rows[0], rows[1:], hashlib.sha256(raw).hexdigest()


def _dataset_columns(ds, error):
    names = list(ds.data_vars)
    dims = ds[names[0]].dims if names else ()
    for v in names:
        if len(ds[v].dims) != 1 or ds[v].dims != dims:
            raise error(
                f"Dataset: variable {v!r} has dimensions {ds[v].dims}; every variable of a "
                "table has the one dimension of its rows"
            )
    return [(v, ds[v].values) for v in names], (ds.sizes[dims[0]] if names else 0)


def _memory_rows(name: str, columns, n: int, what: str, error):
    if not columns:
        raise error(f"{name}: empty (no columns, no {what} rows)")
    header = [cell_text(c) for c, _ in columns]
    texts = [[cell_text(v) for v in values] for _, values in columns]
    body = [(i + 2, [col[i] for col in texts]) for i in range(n)]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(cells for _, cells in body)
    return (1, header), body, hashlib.sha256(buf.getvalue().encode("utf-8")).hexdigest()
