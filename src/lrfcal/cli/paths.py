"""Output-path rules (README, "Command line"), checked by main() before any work:

* an output never resolves to an input of the same command (same path, symlink or
  hard link: os.path.samefile);
* a file output has the suffix of the format written, and its folder must exist and be
  writable (it is not created: a mistyped folder is an error, not a new folder);
* a folder output (sbc, bench, demo --out DIR) is created with its parents; the nearest
  existing folder above it must be writable;
* no file the command writes (side files such as simulate's ``.truth.json`` and the files
  inside a folder output included) is an existing folder;
* ``-`` (:data:`~lrfcal.cli.common.STDOUT`) is standard output, for a file output that
  may be CSV (forecast, design, plan, compare and simulate ``--out -``): no path rules.

Each command module declares ``PATHS = (input flags, file outputs (flag, suffixes or
None), folder output flag, files written into that folder)``. An input flag may hold a
list (``nargs="+"``, e.g. compare's ``posteriors``): every path in it is an input.
"""

from __future__ import annotations

import os
from pathlib import Path

from lrfcal.cli.common import STDOUT, flag
from lrfcal.errors import UserError

#: command -> its PATHS (filled by lrfcal.cli.build_parser from the command modules)
PATH_RULES: dict[str, tuple] = {}


def rules_for(args) -> tuple | None:
    """The PATHS of ``args.cmd``: a command whose outputs depend on its options (calibrate
    ``--by``: a folder) declares a function of the arguments."""
    rules = PATH_RULES.get(args.cmd)
    return rules(args) if callable(rules) else rules


#: The suffixes of a file output that is a figure: any format matplotlib writes.
FIGURE = "figure"


def check_figure_suffix(name: str, path: Path) -> None:
    """A figure output must have a suffix matplotlib writes (.png, .pdf, .svg, ...)."""
    from matplotlib.figure import Figure

    kinds = Figure().canvas.get_supported_filetypes()
    if path.suffix.lower().lstrip(".") not in kinds:
        raise UserError(
            f"{name}: unknown suffix {path.suffix or '(none)'!r} "
            f"(use one of {', '.join('.' + k for k in sorted(kinds))})"
        )


def same_file(a: Path, b: Path) -> bool:
    try:
        if os.path.samefile(a, b):
            return True
    except OSError:  # one of them does not exist (yet)
        pass
    return a.resolve() == b.resolve()


def probe_writable(folder: Path) -> str | None:
    """None if a file can be created in ``folder``, else why not (tries one and removes it:
    this also catches read-only file systems and ACLs that os.access misses)."""
    import tempfile

    try:
        fd, tmp = tempfile.mkstemp(prefix=".lrfcal-probe-", dir=folder)
    except OSError as e:
        return e.strerror or type(e).__name__
    os.close(fd)
    os.unlink(tmp)
    return None


#: What an input flag's file is called in the messages (default: the flag's own name).
INPUT_NOUNS = {"posterior": "posterior", "posteriors": "posterior"}


def input_files(args, input_flags) -> list[tuple[str, Path]]:
    """(flag, path) of every input file given; a list-valued flag gives one per path."""
    out = []
    for f in input_flags:
        v = getattr(args, f, None)
        for item in v if isinstance(v, (list, tuple)) else [v]:
            if item:
                out.append((f, Path(item)))
    return out


def simulate_truth(args) -> Path | None:
    """Where ``lrfcal simulate`` writes the truth: ``--truth``, else beside ``--out``
    (``OUT.truth.json``); None after ``--out -`` without ``--truth``."""
    if args.truth:
        return Path(args.truth)
    if not args.out or args.out == STDOUT:
        return None
    out = Path(args.out)
    return out.with_name(out.name + ".truth.json")


def output_files(args) -> list[tuple[str, Path]]:
    """(flag, path) of every file the command will write (the simulate truth file too);
    standard output (``-``) is not a file."""
    rules = rules_for(args)
    if rules is None:
        return []
    _inputs, files, folder, inside = rules
    out = [(flag(f), Path(v)) for f, _suf in files if (v := getattr(args, f, None)) and v != STDOUT]
    if args.cmd == "simulate" and not args.truth and (truth := simulate_truth(args)):
        out.append(("--out", truth))
    if folder and getattr(args, folder, None):
        out += [(flag(folder), Path(getattr(args, folder)) / name) for name in inside]
    return out


def check_paths(args) -> None:
    """Apply the output-path rules above; a breach is a UserError, before any work."""
    rules = rules_for(args)
    if rules is None:
        return
    input_flags, files, folder, _inside = rules
    inputs = input_files(args, input_flags)
    for f, path in inputs:
        if path.is_dir():  # h5py would answer a folder with a page of HDF5 internals
            noun = INPUT_NOUNS.get(f, f)
            kind = "a posterior .nc file" if noun == "posterior" else f"a {noun} file"
            raise UserError(f"{path}: is a folder, not {kind}")
    for oflag, opath in output_files(args):
        for iflag, ipath in inputs:
            if same_file(opath, ipath):
                raise UserError(
                    f"{oflag}: {opath} is the input {INPUT_NOUNS.get(iflag, iflag)} file "
                    f"{ipath}; refusing to "
                    "overwrite an input (choose another output name)"
                )
    for f, suffixes in files:
        v = getattr(args, f, None)
        if not v:
            continue
        if v == STDOUT:
            if not (isinstance(suffixes, tuple) and ".csv" in suffixes):
                raise UserError(
                    f"{flag(f)}: '-' (standard output) is only for a CSV table; give a file name"
                )
            continue
        path = Path(v)
        if path.is_dir():
            raise UserError(f"{flag(f)}: {path}: is a folder; give a file name")
        if suffixes == FIGURE:
            check_figure_suffix(flag(f), path)
        elif suffixes and path.suffix.lower() not in suffixes:
            raise UserError(
                f"{flag(f)}: {path}: expected a {' or '.join(suffixes)} file "
                f"(lrfcal {args.cmd} writes {' or '.join(FORMATS[x] for x in suffixes[:2])})"
            )
        parent = path.absolute().parent
        if not parent.is_dir():
            what = "is not a folder" if parent.exists() else "does not exist (create it first)"
            raise UserError(f"{flag(f)}: {path}: the folder {parent} {what}")
        why = probe_writable(parent)
        if why:
            raise UserError(f"{flag(f)}: {path}: cannot write in {parent} ({why})")
    if folder and getattr(args, folder, None):
        d = Path(getattr(args, folder))
        if d.exists() and not d.is_dir():
            raise UserError(f"{flag(folder)}: {d}: is a file, not a folder")
        top = d.absolute()
        while not top.exists():
            top = top.parent
        if not top.is_dir():
            raise UserError(f"{flag(folder)}: {d}: {top} is a file, not a folder")
        why = probe_writable(top)
        if why:
            raise UserError(f"{flag(folder)}: {d}: cannot write in {top} ({why})")
    for oflag, opath in output_files(args):  # side files and the files inside a folder
        if opath.is_dir():
            raise UserError(
                f"{oflag}: {opath} is a folder, where lrfcal {args.cmd} writes a file "
                "(move it away or choose another output name)"
            )


FORMATS = {".nc": "netCDF", ".csv": "CSV", ".html": "HTML", ".htm": "HTML", ".json": "JSON"}
