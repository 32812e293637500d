"""The example scenes, data files and notebooks that ship with lrfcal.

They are found inside the installed package (``importlib.resources``), so they work from
any folder, after ``pip install lrfcal`` as in a source checkout::

    from lrfcal import examples

    examples.path("kruapech2010.toml")        # a Path to the bundled scene file
    examples.names("data")                    # the bundled data files, by name
    ref_a = examples.load("ref_a")            # reference problem (a), loaded:
    lrfcal.calibrate(ref_a.scene, ref_a.observations, ref_a.priors)

The lookup is explicit: only these functions look inside the package. A path a user
gives a command or a loader (``lrfcal range kruapech2010.toml``,
``lrfcal.load_scene("models/kruapech2010.toml")``) is read as that path, never replaced
by a bundled file of the same name.

In the repository the files live once, in ``models/``, ``data/`` and ``notebooks/`` at its
top; the wheel carries them as package data, ``lrfcal/_bundled/<folder>/`` (the
``[tool.setuptools]`` mapping in ``pyproject.toml``). An editable install or ``src/`` on
``sys.path`` has no such folder, and the files are read from the checkout's top.

Importing this module imports nothing of the numeric stack; :func:`load` imports the
scene and observation readers when it is called.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import fnmatch
from importlib import resources
from pathlib import Path

from lrfcal.errors import ExampleError

TYPE_CHECKING = False  # (not typing's: this module stays light to import)
if TYPE_CHECKING:
    from lrfcal.inference.observations import Observations
    from lrfcal.inference.priors import Prior
    from lrfcal.scene.scene import Scene

__all__ = [
    "FOLDERS",
    "SHIPPED",
    "PROBLEMS",
    "Problem",
    "Example",
    "root",
    "names",
    "path",
    "scenes",
    "load",
]

#: the bundled folders, as in the repository
FOLDERS = ("models", "data", "notebooks")

#: the files of each folder that ship (the ``[tool.setuptools.package-data]`` patterns
#: of ``lrfcal._bundled.<folder>`` in ``pyproject.toml``; a test keeps the two equal)
SHIPPED: dict[str, tuple[str, ...]] = {
    "models": ("*.toml",),
    "data": ("*.csv", "*.json", "*.nc", "README.md"),
    "notebooks": ("*.ipynb", "README.md"),
}

#: the package-data folder inside the installed package
_BUNDLED = "_bundled"


@dataclasses.dataclass(frozen=True)
class Problem:
    """A bundled calibration problem: its files, by name (see ``data/README.md``)."""

    description: str
    scene: str
    data: str
    priors: str
    truth: str | None = None


#: the bundled calibration problems, for :func:`load`
PROBLEMS: dict[str, Problem] = {
    "ref_a": Problem(
        "reference problem (a): 24 simulated maximum ranges of the Kruapech (2010) LRF "
        "and NATO target in three visibility conditions",
        "kruapech2010.toml",
        "ref_a_kruapech_visibility.csv",
        "kruapech2010_priors.toml",
        "ref_a_kruapech_visibility.truth.json",
    ),
    "ref_b": Problem(
        "reference problem (b): a composite target in haze, point and interval-censored "
        "rows in two conditions",
        "composite_haze.toml",
        "ref_b_composite_censored.csv",
        "composite_haze_priors.toml",
        "ref_b_composite_censored.csv.truth.json",
    ),
    "ref_c": Problem(
        "reference problem (c): detection counts of the Kruapech (2010) LRF at fixed ranges",
        "kruapech2010.toml",
        "ref_c_kruapech_trials.csv",
        "kruapech2010_trials_priors.toml",
        "ref_c_kruapech_trials.csv.truth.json",
    ),
    "table1": Problem(
        "Kruapech & Widjaja (2010) Table 1: the five printed ranges as observations, one "
        "operational coefficient C per row",
        "kruapech2010.toml",
        "kruapech2010_table1_obs.csv",
        "kruapech2010_table1_priors.toml",
    ),
}


@dataclasses.dataclass(frozen=True)
class Example:
    """A loaded bundled problem (:func:`load`): what :func:`lrfcal.calibrate` takes, the
    true parameters of a simulated one, and the files it was read from."""

    name: str
    description: str
    scene: Scene
    observations: Observations
    priors: dict[str, Prior]
    truth: dict | None
    paths: dict[str, Path]


_extracted = contextlib.ExitStack()  # a zipped install: its files, extracted once
atexit.register(_extracted.close)
_root: Path | None = None


def _checkout() -> Path | None:
    """The source checkout's top folder, when lrfcal is imported from its ``src/``."""
    src = Path(__file__).resolve().parent.parent
    top = src.parent
    if src.name == "src" and all((top / f).is_dir() for f in FOLDERS):
        return top
    return None


def root() -> Path:
    """The folder that holds ``models/``, ``data/`` and ``notebooks/``: the installed
    package's ``_bundled`` folder, else (an editable install, ``src/`` on ``sys.path``) the
    top of the source checkout."""
    global _root
    if _root is None:
        bundled = resources.files("lrfcal") / _BUNDLED
        if bundled.is_dir():
            found = _extracted.enter_context(resources.as_file(bundled))
        else:
            found = _checkout()
        if found is None:
            raise ExampleError(
                f"lrfcal's example files are missing: no {_BUNDLED}/ folder in the installed "
                "package and no source checkout around it; reinstall lrfcal"
            )
        _root = Path(found)
    return _root


def _shipped(folder: str, name: str) -> bool:
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in SHIPPED[folder])


def _files(folder: str) -> list[Path]:
    d = root() / folder
    return sorted(p for p in d.iterdir() if p.is_file() and _shipped(folder, p.name))


def names(folder: str | None = None) -> list[str]:
    """The bundled files of ``folder`` (``"models"``, ``"data"``, ``"notebooks"``) by file
    name, or of every folder as ``"<folder>/<name>"``."""
    if folder is None:
        return [f"{f}/{p.name}" for f in FOLDERS for p in _files(f)]
    if folder not in FOLDERS:
        raise ExampleError(
            f"no bundled folder {folder!r}; the folders are {', '.join(map(repr, FOLDERS))}"
        )
    return [p.name for p in _files(folder)]


def path(name: str) -> Path:
    """The bundled file ``name``: a file name (``"kruapech2010.toml"``) or, where a name
    is in more than one folder, ``"<folder>/<name>"`` (``"data/README.md"``).

    An unknown or ambiguous name is an :class:`~lrfcal.errors.ExampleError` that says
    which names there are."""
    name = str(name)
    folder, _, base = name.rpartition("/")
    if folder:
        if folder not in FOLDERS or base not in names(folder):
            raise ExampleError(_unknown(name))
        return root() / folder / base
    found = [f for f in FOLDERS if base in names(f)]
    if len(found) > 1:
        raise ExampleError(
            f"{name!r} is in more than one bundled folder: say which, "
            + " or ".join(repr(f"{f}/{base}") for f in found)
        )
    if not found:
        raise ExampleError(_unknown(name))
    return root() / found[0] / base


def _unknown(name: str) -> str:
    import difflib

    every = names()
    if "/" not in name:  # a bare name is matched against the bare names
        every = sorted({n.rpartition("/")[2] for n in every})
    close = difflib.get_close_matches(name, every, 3)
    hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
    return f"no bundled example file {name!r}{hint} (lrfcal.examples.names() lists them)"


def scenes() -> list[Path]:
    """The bundled scene files (``models/*.toml`` that are not ``*_priors.toml``)."""
    return [p for p in _files("models") if not p.name.endswith("_priors.toml")]


def load(name: str) -> Example:
    """A bundled calibration problem (:data:`PROBLEMS`: ``"ref_a"``, ``"ref_b"``,
    ``"ref_c"``, ``"table1"``), loaded: its scene, observations and priors, and its true
    parameters where it was simulated."""
    import json

    from lrfcal.inference.observations import load_observations
    from lrfcal.inference.priors import load_priors
    from lrfcal.scene.parse import load_scene

    problem = PROBLEMS.get(name)
    if problem is None:
        raise ExampleError(
            f"no bundled problem {name!r}; the problems are " + ", ".join(map(repr, PROBLEMS))
        )
    paths = {
        kind: path(getattr(problem, kind))
        for kind in ("scene", "data", "priors", "truth")
        if getattr(problem, kind)
    }
    truth = json.loads(paths["truth"].read_text(encoding="utf-8")) if "truth" in paths else None
    return Example(
        name=name,
        description=problem.description,
        scene=load_scene(paths["scene"]),
        observations=load_observations(paths["data"]),
        priors=load_priors(paths["priors"]),
        truth=truth,
        paths=paths,
    )
