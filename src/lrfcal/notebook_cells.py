"""What every notebook shares: the set-up cell, the parameters cell and the builder
(stable cell ids, so regenerating a notebook gives an identical file)."""

from __future__ import annotations

from nbformat.v4 import new_code_cell, new_notebook

__all__ = ["SETUP", "params_cell", "build_notebook"]

SETUP = """\
%matplotlib inline
import warnings
warnings.filterwarnings("ignore", message="IProgress not found")
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import jax.numpy as jnp
import matplotlib.pyplot as plt
from IPython.display import Markdown, display
import lrfcal"""


def params_cell(params: dict):
    """The first cell: the notebook's parameters (tagged ``parameters``)."""
    lines = ["# Parameters (this cell is rewritten by `lrfcal report` and the tests)"]
    lines += [f"{k} = {v!r}" for k, v in params.items()]
    cell = new_code_cell("\n".join(lines))
    cell.metadata["tags"] = ["parameters"]
    return cell


def build_notebook(cells, title: str):
    """A notebook of ``cells`` with stable cell ids (regenerating gives identical files)."""
    for i, cell in enumerate(cells):
        cell.id = f"cell-{i:02d}"  # stable ids: regenerating gives identical files
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    nb.metadata["title"] = title
    return nb
