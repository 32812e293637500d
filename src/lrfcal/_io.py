"""Output files are written whole or not at all: a temporary file beside the target,
then an atomic rename. One helper serves every writer in the package."""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from lrfcal.errors import OutputWriteError

__all__ = ["atomic_write", "atomic_text", "atomic_bytes", "atomic_netcdf", "bundled_file"]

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


def bundled_file(rel: str) -> Path:
    """A bundled model/data file: from the working directory, else the source tree."""
    p = Path(rel)
    if p.exists():
        return p
    here = Path(__file__).resolve().parents[2] / rel
    return here if here.exists() else p
