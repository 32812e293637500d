"""``lrfcal calibrate --by unit``: one posterior file per unit in the --out folder and
the fleet summary table; a unit with a bad row is a line of the table (and exit 1), not
the end of the run; fleet options without --by are refused."""

import csv

import numpy as np
import pandas as pd
import pytest
from conftest import DATA, MODELS

from lrfcal.cli import main
from lrfcal.inference.fleet import SUMMARY_COLUMNS
from lrfcal.inference.posterior import read_posterior

#: numpyro samples in this module: standard dtype promotion (tests/conftest.py).
DTYPE_PROMOTION = "standard"

SCENE = MODELS / "kruapech2010.toml"
PRIORS = MODELS / "kruapech2010_priors.toml"
REF_A = DATA / "ref_a_kruapech_visibility.csv"
TINY = ["--chains", "2", "--warmup", "60", "--draws", "60", "--no-progress"]


def test_calibrate_by_unit_writes_a_file_per_unit_and_the_summary(tmp_path, capsys):
    base = pd.read_csv(REF_A, comment="#")
    parts = []
    for unit, n in (("A-1", 24), ("A 2", 20), ("bad", 22)):
        df = base.iloc[:n].copy()
        df.insert(0, "unit", unit)
        parts.append(df)
    fleet = pd.concat(parts, ignore_index=True)
    fleet.loc[44 + 3, "max_range_m"] = 0.0  # unit bad's 4th row: file row 49
    data = tmp_path / "fleet.csv"
    fleet.to_csv(data, index=False)
    out = tmp_path / "fleet"
    argv = ["calibrate", str(SCENE), str(data), "--priors", str(PRIORS), "--by", "unit"]
    assert main([*argv, *TINY, "--out", str(out)]) == 1  # a unit did not calibrate
    err = capsys.readouterr().err
    assert f"error: unit bad: {data}: row 49, column 'max_range_m'" in err
    assert sorted(p.name for p in out.iterdir()) == ["A-1.nc", "A_2.nc", "fleet_summary.csv"]
    with open(out / "fleet_summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == SUMMARY_COLUMNS
    assert [r["unit"] for r in rows] == ["A-1", "A 2", "bad"]
    assert [r["n_rows"] for r in rows] == ["24", "20", ""]
    assert rows[2]["error"].startswith(f"{data}: row 49, column 'max_range_m'")
    dt = read_posterior(out / "A_2.nc")
    assert dt["observed_data"].sizes["point"] == 20
    c = dt["posterior"]["C"].values.ravel()
    assert float(rows[1]["C_median"]) == pytest.approx(np.median(c), rel=1e-12)


def test_fleet_options_need_by(tmp_path, capsys):
    argv = ["calibrate", str(SCENE), str(REF_A), "--out", str(tmp_path / "p.nc")]
    assert main([*argv, "--workers", "2"]) == 2
    assert "--workers: only with --by" in capsys.readouterr().err
    assert main([*argv, "--batch-size", "2"]) == 2  # was ignored without --by
    assert "--batch-size: only with --by" in capsys.readouterr().err
    assert not (tmp_path / "p.nc").exists()


@pytest.mark.parametrize("command", ["calibrate", "map"])
def test_scheduler_and_workers_together_are_a_usage_error(tmp_path, capsys, command):
    """One option group in both commands: argparse refuses the pair before any work."""
    if command == "calibrate":
        argv = ["calibrate", str(SCENE), str(REF_A), "--by", "unit", "--out", str(tmp_path)]
    else:
        argv = ["map", str(tmp_path / "p.nc"), "--sites", "s.nc", "--out", "m.zarr"]
    with pytest.raises(SystemExit) as e:
        main([*argv, "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"])
    assert e.value.code == 2
    assert "argument --workers: not allowed with argument --scheduler" in capsys.readouterr().err


def test_a_bad_by_column_or_clashing_unit_files_are_refused_before_any_work(tmp_path, capsys):
    """Checked before the run starts (no 'calibrating ...' line): a --by column the table
    lacks; two units whose labels give one file name (``a/b`` and ``a_b`` both
    ``a_b.nc``: the second would overwrite the first)."""
    data = tmp_path / "fleet.csv"
    data.write_text("unit,max_range_m,visibility_km\na/b,3400,20\na_b,3300,20\nc,3350,20\n")
    argv = ["calibrate", str(SCENE), str(data), "--by", "condition", "--out", str(tmp_path / "f")]
    assert main([*argv, *TINY]) == 2
    err = capsys.readouterr().err
    header = f"error: {data}: row 1 (header)"
    assert err.splitlines() == [f"{header}: no column 'condition' to split the rows by"]
    argv[argv.index("condition")] = "unit"
    assert main([*argv, *TINY]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith("error: --by unit: units 'a/b' and 'a_b'")
    assert not list((tmp_path / "f").glob("*.nc"))


def test_a_fleet_table_without_by_says_its_units_are_calibrated_together(tmp_path, capsys):
    """A table with a unit column given without --by is one system (the column is in no
    prior): a note on stderr says so and names --by; the condition column gets none."""
    base = pd.read_csv(REF_A, comment="#")
    fleet = pd.concat([base.assign(unit="U1"), base.assign(unit="U2")], ignore_index=True)
    data = tmp_path / "fleet.csv"
    fleet.to_csv(data, index=False)
    argv = ["calibrate", str(SCENE), str(data), "--priors", str(PRIORS), "--sampler", "map"]
    assert main([*argv, "--out", str(tmp_path / "p.nc")]) == 0
    notes = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("note:")]
    assert notes == [
        f"note: {data}: column 'unit' (2 labels) is in no prior: its rows are calibrated "
        "together as one system (--by unit calibrates each label on its own; a prior with "
        'per = "unit" gives each its own value)'
    ]
