"""The accuracy-vs-time notebook: one Pareto figure per knob from ``lrfcal bench``'s CSVs."""

from __future__ import annotations

from nbformat.v4 import new_code_cell, new_markdown_cell

from lrfcal.notebook_cells import SETUP, build_notebook, params_cell

__all__ = ["accuracy_vs_time"]


def accuracy_vs_time(**params):
    """What accuracy costs: one Pareto figure per knob from the CSVs of ``lrfcal bench``.

    Reads the columns by name (``benchmarks/README.md``): a CSV without them is an error
    naming the file. Needs the repository's ``benchmarks/`` folder (as ``lrfcal bench``).
    """
    p = {"bench_dir": "bench-results"} | params
    md, code = new_markdown_cell, new_code_cell
    cells = [
        md(
            "# What accuracy costs\n\nReads the CSV files that `lrfcal bench --out DIR` "
            "writes (one schema for every knob, `benchmarks/README.md`) and draws, per knob, "
            "the time per item against the error, log-log, with lrfcal's default ringed "
            "and each baseline's time as a dashed line."
        ),
        params_cell(p),
        code(
            SETUP
            + """
import sys, pathlib
try:
    import benchmarks.schema
except ImportError:  # not run from the repository root: the editable install's root
    sys.path.insert(0, str(pathlib.Path(lrfcal.__file__).resolve().parents[2]))
from benchmarks.pareto import pareto_figure
from benchmarks.schema import COLUMNS
from benchmarks.table import markdown, read_dir

tables = read_dir(bench_dir)  # every column by name; a missing one names the file
print(f"{len(tables)} benchmark tables in {bench_dir}: {', '.join(tables)}")
print("columns read:", ", ".join(COLUMNS))"""
        ),
        md("## The numbers"),
        code("display(Markdown(markdown(tables)))"),
        md(
            "## One trade-off per knob\n\nx: seconds per item (the item is named on the "
            "axis), y: the error the CSV names; each point is labelled with its setting."
        ),
        code("""shown = 0
for knob, rows in tables.items():
    fig = pareto_figure(rows)
    ax = fig.axes[0]
    print(f"{knob}: x = {ax.get_xlabel()!r}; y = {ax.get_ylabel()!r}")
    plt.show()
    shown += 1
print(f"{shown} trade-off plots")"""),
    ]
    return build_notebook(cells, "Accuracy vs time")
