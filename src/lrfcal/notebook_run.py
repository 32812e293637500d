"""Running notebooks: execute one in a fresh kernel (nbclient) and export it as
self-contained HTML (nbconvert; figures embedded as data URIs).

The layer below both :mod:`lrfcal.notebooks` (which builds the notebooks) and
:mod:`lrfcal.report` (which renders the calibration report), so neither imports the other
to run a notebook.
"""

from __future__ import annotations

import os

from lrfcal.errors import LrfcalError

__all__ = ["ReportError", "execute_notebook", "to_html"]


class ReportError(LrfcalError, RuntimeError):
    """A report could not be produced; the message names the failing cell."""


def _first_error(nb):
    for i, cell in enumerate(nb.cells):
        for out in cell.get("outputs", []):
            if out.get("output_type") == "error":
                first = (cell.source.strip().splitlines() or [""])[0][:60]
                return i, first, out.get("ename", ""), out.get("evalue", "")
    return None


def execute_notebook(nb, *, timeout: int = 600, cwd: str | None = None):
    """Execute in a fresh kernel; raise ReportError naming the first failing cell."""
    from nbclient import NotebookClient

    client = NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        # the kernel's own log (e.g. "Kernel is running over TCP without encryption": a
        # local kernel on loopback) is not the user's business: only errors
        extra_arguments=["--log-level=ERROR"],
        allow_errors=True,
        resources={"metadata": {"path": cwd or os.getcwd()}},
    )
    client.execute()
    err = _first_error(nb)
    if err is not None:
        i, first, ename, evalue = err
        raise ReportError(f"cell {i} ({first!r}) failed: {ename}: {evalue}")
    return nb


def to_html(nb, *, hide_code: bool = False) -> str:
    """Self-contained HTML (figures embedded as data URIs); ``hide_code`` for customers."""
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(template_name="lab")
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    exporter.exclude_input = hide_code
    body, _ = exporter.from_notebook_node(nb)
    return body
