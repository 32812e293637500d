"""Site maps (lrfcal.decisions.sitemap), in this process.

Every expected number is the single-site lrfcal.decisions.availability.availability on
the same site's readings (the missing ones left out): an exact identity, compared bit
for bit. A Zarr store written chunk by chunk, interrupted and resumed, must equal the
in-memory map exactly.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import xarray as xr
from conftest import DATA

from lrfcal.decisions import sitemap
from lrfcal.decisions.availability import availability
from lrfcal.decisions.climatology import Climatology
from lrfcal.decisions.sitemap import availability_map, read_sites, synthetic_sites
from lrfcal.errors import ClimatologyError, ForecastError, MissingExtraError

DRAWS = 300  # as tests/decisions/test_availability.py: the same compiled programs
GRID = np.geomspace(500.0, 8000.0, 40)
SITES = synthetic_sites(5, 60, seed=7)


@pytest.fixture(scope="module")
def in_process(ref_posterior_path):
    return availability_map(ref_posterior_path, SITES, None, GRID, max_draws=DRAWS, chunk=2)


def test_each_site_is_the_single_site_availability_bit_for_bit(ref_posterior_path, in_process):
    vis = SITES["visibility_km"].values
    assert np.isnan(vis).any()  # the set exercises missing readings
    for i in range(SITES.sizes["site"]):
        ok = ~np.isnan(vis[i])
        clim = Climatology(
            {"visibility_km": vis[i, ok]},
            np.ones(ok.sum()),
            "one",
            tuple(map(str, range(ok.sum()))),
        )
        one = availability(ref_posterior_path, clim, None, GRID, max_draws=DRAWS)
        site = in_process.isel(site=i)
        for k in sitemap.MAP_CURVES + ("range_at_availability_quantiles",):
            np.testing.assert_array_equal(site[k].values, one[k].values, err_msg=k)
        assert int(site["readings"]) == ok.sum()
    assert in_process["lat"].equals(SITES["lat"])
    assert in_process.attrs["method"] == "exact extinction CDF"
    assert in_process["availability"].attrs["units"] == "1"
    assert in_process["range_m"].attrs["units"] == "m"


def test_default_grid_is_the_single_site_grid_of_the_extreme_readings(ref_posterior_path):
    sites = SITES.isel(site=[0, 1])
    m = availability_map(ref_posterior_path, sites, max_draws=DRAWS)
    vis = sites["visibility_km"].values
    ext = np.array([np.nanmin(vis), np.nanmax(vis)])
    one = availability(
        ref_posterior_path,
        Climatology({"visibility_km": ext}, np.ones(2), "x", ("a", "b")),
        max_draws=DRAWS,
    )
    np.testing.assert_array_equal(m["range_m"].values, one["range_m"].values)


def _bad(**change):
    ds = SITES.copy(deep=True)
    for k, v in change.items():
        ds[k] = v
    return ds


def _weights(value, site=2, time=3):
    w = np.ones((5, 60))
    w[site, time] = value
    return (("site", "time"), w)


@pytest.mark.parametrize(
    ("sites", "match"),
    [
        (SITES.rename({"site": "station"}), "no 'site' dimension"),
        (_bad(weight=_weights(-1.0)), r"site 2, field 'weight', time 3: must be finite and >= 0"),
        (_bad(weight=_weights(np.nan)), r"site 2, field 'weight', time 3"),
        (
            _bad(
                weight=(
                    ("site", "time"),
                    np.where(np.arange(5)[:, None] == 4, 0.0, np.ones((5, 60))),
                )
            ),
            "site 4: no reading of positive weight",
        ),
        (_bad(fog=(("site", "time"), np.ones((5, 60)))), "fog: not a scene field"),
        (
            _bad(visibility_km=(("site", "time"), np.full((5, 60), np.inf))),
            "site 0, field 'visibility_km', time 0: infinite",
        ),
        (_bad(visibility_km=(("site",), np.ones(5))), "no climatology field"),
    ],
)
def test_bad_site_sets_are_one_line_naming_the_site_and_field(sites, match):
    with pytest.raises(ClimatologyError, match=match) as e:
        read_sites(sites)
    assert "\n" not in str(e.value)


def test_reading_out_of_range_names_site_field_and_time(ref_posterior_path):
    vis = SITES["visibility_km"].values.copy()
    vis[3, 10] = -2.0
    with pytest.raises(ClimatologyError, match=r"site 3, time 10: visibility_km: value -2"):
        availability_map(ref_posterior_path, _bad(visibility_km=(("site", "time"), vis)))


def test_zarr_store_interrupted_and_resumed_equals_the_uninterrupted_map(
    ref_posterior_path, in_process, tmp_path, monkeypatch
):
    out = tmp_path / "map.zarr"
    run = dict(max_draws=DRAWS, chunk=2, out=out)
    calls, block = [], sitemap._site_block

    def counting(*arrays, **kw):
        calls.append(arrays[-1].tolist())
        return block(*arrays, **kw)

    monkeypatch.setattr(sitemap, "_site_block", counting)
    write = sitemap._Store.write

    def stop_at_second(self, i, ds):
        if i == 1:
            raise KeyboardInterrupt
        write(self, i, ds)

    monkeypatch.setattr(sitemap._Store, "write", stop_at_second)
    with pytest.raises(KeyboardInterrupt):
        availability_map(ref_posterior_path, SITES, None, GRID, **run)
    assert not out.exists() and (tmp_path / "map.zarr.partial").is_dir()
    monkeypatch.setattr(sitemap._Store, "write", write)
    calls.clear()
    resumed = availability_map(ref_posterior_path, SITES, None, GRID, resume=True, **run)
    assert calls == [[2, 3], [4]]  # chunk 0 was done; chunk 1 was computed, not marked
    assert resumed.identical(in_process)
    assert out.is_dir() and not (tmp_path / "map.zarr.partial").exists()
    whole = availability_map(
        ref_posterior_path, SITES, None, GRID, **{**run, "out": tmp_path / "w.zarr"}
    )
    assert xr.open_zarr(out).load().identical(xr.open_zarr(tmp_path / "w.zarr").load())
    assert whole.identical(in_process)


def test_resume_refuses_a_store_of_other_settings(ref_posterior_path, tmp_path, monkeypatch):
    out = tmp_path / "map.zarr"

    def stop(self, i, ds):
        raise KeyboardInterrupt

    monkeypatch.setattr(sitemap._Store, "write", stop)
    with pytest.raises(KeyboardInterrupt):
        availability_map(ref_posterior_path, SITES, None, GRID, max_draws=DRAWS, out=out)
    with pytest.raises(ForecastError, match="made with other inputs or settings"):
        availability_map(ref_posterior_path, SITES, None, GRID, max_draws=200, out=out, resume=True)


def test_netcdf_output_is_the_map(ref_posterior_path, in_process, tmp_path):
    out = availability_map(
        ref_posterior_path, SITES, None, GRID, max_draws=DRAWS, chunk=2, out=tmp_path / "m.nc"
    )
    assert xr.load_dataset(tmp_path / "m.nc").identical(out)


def test_without_the_extra_workers_are_one_line_naming_it(
    ref_posterior_path, monkeypatch, tmp_path
):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(MissingExtraError, match=r"lrfcal\[distributed\]") as e:
        availability_map(ref_posterior_path, SITES, None, GRID, max_draws=DRAWS, workers=2)
    assert "\n" not in str(e.value)
    monkeypatch.setitem(sys.modules, "zarr", None)
    with pytest.raises(MissingExtraError, match="zarr"):
        availability_map(ref_posterior_path, SITES, out=tmp_path / "m.zarr")


def test_bundled_site_set_is_its_generator():
    have = xr.load_dataset(DATA / "sites_synthetic.nc")
    assert have.identical(synthetic_sites())
    assert "SYNTHETIC" in have.attrs["title"]


def test_cli_map_writes_the_map(ref_posterior_path, in_process, tmp_path, capsys):
    from lrfcal.cli import main

    sites = tmp_path / "sites.nc"
    SITES.to_netcdf(sites)
    out = tmp_path / "map.nc"
    argv = ["map", str(ref_posterior_path), "--sites", str(sites), "--out", str(out)]
    argv += ["--ranges-km", "0.5:8:0.5", "--max-draws", str(DRAWS), "--chunk", "2"]
    assert main([*argv, "--no-progress", "--plot", str(tmp_path / "map.png")]) == 0
    ds = xr.load_dataset(out)
    assert ds.sizes["site"] == 5 and "posterior_gate" in ds.attrs
    said = capsys.readouterr().out
    assert "range reached 90% of the time" in said and f"wrote {tmp_path / 'map.png'}" in said
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([*argv, "--plot", str(tmp_path / "map.xyz")]) == 2  # before any work


def test_cli_map_refuses_bad_options_in_one_line(ref_posterior_path, tmp_path, capsys, monkeypatch):
    from lrfcal.cli import main

    base = ["map", str(ref_posterior_path), "--sites", str(DATA / "sites_synthetic.nc")]
    assert main([*base, "--out", str(tmp_path / "m.csv")]) == 2
    assert "expected a .zarr store or a .nc file" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "m.nc"), "--resume"]) == 2
    assert "--resume: needs --out MAP.zarr" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main([*base, "--out", str(tmp_path / "m.nc"), "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert "lrfcal[distributed]" in err and err.count("\n") == 1
