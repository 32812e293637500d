"""The codebase's shape (issue 13): tests mirror the package, and files and functions stay
small enough to read.

* Every module ``src/lrfcal/<dir>/<name>.py`` has its test file
  ``tests/<dir>/test_<name>.py``, or that of its family ``tests/<dir>/test_<stem>.py``
  where ``<stem>`` is the name before the first underscore (``scene_parse`` →
  ``test_scene.py``, ``plan_io`` → ``test_plan.py``), or an entry in :data:`COVERED_BY`
  naming the test file that exercises it, which must then mention the module.
* No file in ``src/`` is over :data:`MAX_FILE_LINES` lines and no function over
  :data:`MAX_FUNCTION_LINES`, unless a ``Size:`` line at the top of the module's (or the
  function's) docstring says why.
"""

from __future__ import annotations

import ast
import pathlib

import pytest
from conftest import ROOT

SRC = ROOT / "src" / "lrfcal"
TESTS = ROOT / "tests"
MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 80

#: Modules tested from another file, and the text in that file that shows it.
COVERED_BY: dict[str, tuple[str, str]] = {
    # the command modules are run through lrfcal.cli.main, as the README shows them
    **{
        f"cli/{cmd}.py": ("tests/test_cli.py", needle)
        for cmd, needle in [
            ("calibrate", '"calibrate"'),
            ("common", "one_line"),
            ("forecast", '"forecast"'),
            ("paths", "check_paths"),
            ("range", '"range"'),
            ("report", '"report"'),
            ("sbc", '"sbc"'),
            ("simulate", '"simulate"'),
        ]
    },
    "cli/bench.py": ("tests/test_benchmarks.py", '"bench"'),
    # the whole demo command is CI's last step (the README's first command)
    "cli/demo.py": (".ci/run", "make demo"),
    "cli/compare.py": ("tests/decisions/test_compare.py", '"compare"'),
    "cli/design.py": ("tests/decisions/test_design.py", '"design"'),
    "cli/plan.py": ("tests/decisions/test_plan.py", '"plan"'),
    "_io.py": ("tests/test_cli.py", "atomic"),
    "decisions/climatology.py": ("tests/decisions/test_availability.py", "climatology"),
    "decisions/target.py": ("tests/decisions/test_plan.py", "parse_target"),
    "effects/atmosphere.py": ("tests/effects/test_components.py", "Atmosphere"),
    "effects/beam.py": ("tests/effects/test_components.py", "GaussianBeam"),
    "effects/fading.py": ("tests/effects/test_components.py", "LognormalFading"),
    "effects/closed_form.py": ("tests/test_rmax.py", "bracket"),
    "effects/orientation.py": ("tests/test_link.py", "cos_phi"),
    "effects/target.py": ("tests/effects/test_components.py", "EllipseTarget"),
    "effects/transmitter.py": ("tests/test_scene.py", "pulse_width_ns"),
    "plots.py": ("tests/test_forecast.py", "lrfcal.plots"),
    "report.py": ("tests/test_notebooks.py", "lrfcal.report"),
    "simulate.py": ("tests/test_journeys.py", "simulate"),
    "inference/samplers.py": ("tests/inference/test_calibrate.py", "sampler"),
    "inference/samplers_nuts.py": ("tests/inference/test_calibrate.py", "nuts"),
    "inference/samplers_emcee.py": ("tests/inference/test_calibrate.py", "emcee"),
    "units.py": ("tests/test_link.py", "photon_energy"),
    "errors.py": ("tests/test_forecast.py", "ForecastError"),
    "range_report.py": ("tests/effects/test_receiver.py", "range_report"),
    "version.py": ("tests/inference/test_calibrate.py", "lrfcal_version"),
    "notebook_cells.py": ("tests/test_notebooks.py", "notebooks"),
    "notebook_run.py": ("tests/test_notebooks.py", "execute_notebook"),
    "notebook_report.py": ("tests/test_notebooks.py", "calibration_report"),
    "notebook_papers.py": ("tests/test_notebooks.py", "kruapech2010"),
    "notebook_bench.py": ("tests/test_notebooks.py", "accuracy_vs_time"),
    "notebook_decisions.py": ("tests/test_notebooks.py", "decisions"),
}


def _modules() -> list[str]:
    return sorted(
        str(p.relative_to(SRC))
        for p in SRC.rglob("*.py")
        if p.name not in ("__init__.py", "__main__.py")
    )


def _test_files(module: str) -> list[pathlib.Path]:
    rel = pathlib.Path(module)
    name = rel.stem.lstrip("_")
    folder = TESTS / rel.parent
    return [folder / f"test_{name}.py", folder / f"test_{name.split('_')[0]}.py"]


@pytest.mark.parametrize("module", _modules())
def test_every_module_has_a_test_file(module):
    if any(p.is_file() for p in _test_files(module)):
        return
    assert module in COVERED_BY, (
        f"src/lrfcal/{module}: no tests/{pathlib.Path(module).parent}/test_<name>.py; "
        "write one, or add the module to COVERED_BY with the test file that covers it"
    )
    path, needle = COVERED_BY[module]
    text = (ROOT / path).read_text()
    assert needle in text, f"{path} is said to cover {module} but never mentions {needle!r}"


def test_covered_by_names_only_modules_without_their_own_test_file():
    for module in COVERED_BY:
        assert (SRC / module).is_file(), f"COVERED_BY: no module src/lrfcal/{module}"
        assert not any(p.is_file() for p in _test_files(module)), (
            f"COVERED_BY: {module} has its own test file now; drop the entry"
        )


def _has_reason(doc: str | None) -> bool:
    return bool(doc) and any(ln.strip().startswith("Size:") for ln in doc.splitlines())


@pytest.mark.parametrize("module", _modules())
def test_files_and_functions_are_small_or_say_why(module):
    path = SRC / module
    text = path.read_text()
    tree = ast.parse(text)
    n = len(text.splitlines())
    if n > MAX_FILE_LINES:
        assert _has_reason(ast.get_docstring(tree)), (
            f"src/lrfcal/{module}: {n} lines (limit {MAX_FILE_LINES}) and no 'Size:' reason "
            "in its module docstring"
        )
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            length = node.end_lineno - node.lineno + 1
            if length > MAX_FUNCTION_LINES:
                assert _has_reason(ast.get_docstring(node)), (
                    f"src/lrfcal/{module}:{node.lineno} {node.name}: {length} lines (limit "
                    f"{MAX_FUNCTION_LINES}) and no 'Size:' reason in its docstring"
                )
