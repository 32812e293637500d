"""The project's notebooks, built from code.

``python -m lrfcal.notebooks --write`` regenerates ``notebooks/*.ipynb`` (without
outputs; ``make notebooks`` runs it and also executes them and saves the README figure);
the tests check that the committed files are current and execute each one at small
settings. Each notebook's first cell holds its parameters.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import nbformat

from lrfcal.notebook_bench import accuracy_vs_time
from lrfcal.notebook_cells import SETUP, build_notebook, params_cell
from lrfcal.notebook_decisions import decisions
from lrfcal.notebook_papers import kruapech2010, voxtel2018
from lrfcal.notebook_report import REPORT_DEFAULTS, calibration_report

__all__ = [
    "calibration_report",
    "kruapech2010",
    "voxtel2018",
    "accuracy_vs_time",
    "decisions",
    "build_notebook",
    "params_cell",
    "SETUP",
    "REPORT_DEFAULTS",
    "ALL",
    "write_all",
]


ALL = {
    "calibration_report": calibration_report,
    "kruapech2010": kruapech2010,
    "voxtel2018": voxtel2018,
    "accuracy_vs_time": accuracy_vs_time,
    "decisions": decisions,
}


def write_all(directory: Path) -> list[Path]:
    """Write every notebook, without outputs, into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for name, build in ALL.items():
        path = directory / f"{name}.ipynb"
        nbformat.write(build(), str(path))
        out.append(path)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="regenerate (and optionally execute) notebooks")
    ap.add_argument("--dir", default="notebooks")
    ap.add_argument(
        "--execute-all",
        action="store_true",
        help="also execute each notebook and write executed HTML copies and the "
        "README figure to notebooks/executed/",
    )
    args = ap.parse_args(argv)
    paths = write_all(Path(args.dir))
    print("wrote", ", ".join(str(p) for p in paths))
    if args.execute_all:
        from lrfcal._io import atomic_text
        from lrfcal.notebook_run import execute_notebook, to_html

        exe = Path(args.dir) / "executed"
        for name, build in ALL.items():
            kw = (
                {"figure_path": str(Path(args.dir) / "figures" / "report_forecast.png")}
                if name == "calibration_report"
                else {}
            )
            if name == "accuracy_vs_time" and not Path("bench-results").is_dir():
                print("skipping accuracy_vs_time: no bench-results/ (run `make bench` first)")
                continue
            nb = build(**kw)
            print(f"executing {name} ...", flush=True)
            execute_notebook(nb, timeout=1800)
            atomic_text(exe / f"{name}.html", to_html(nb))
        print(f"executed copies in {exe}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
