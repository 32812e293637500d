"""Site maps on a dask.distributed LocalCluster of two worker processes.

Expected: the in-process map of the same inputs, bit for bit (the sites share one draw
subset and nothing random depends on the worker), also when a worker dies mid-run
(the scheduler recomputes its chunks on the other).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from lrfcal.cluster import dask_client
from lrfcal.decisions import sitemap
from lrfcal.decisions.sitemap import availability_map, synthetic_sites

distributed = pytest.importorskip("distributed")

DRAWS = 300
GRID = np.geomspace(500.0, 8000.0, 40)
SITES = synthetic_sites(20, 60, seed=11)


@pytest.fixture(scope="module")
def client():
    with dask_client(workers=2, needed_by="the cluster tests") as c:
        yield c


@pytest.fixture(scope="module")
def in_process(ref_posterior_path):
    return availability_map(ref_posterior_path, SITES, None, GRID, max_draws=DRAWS, chunk=4)


def test_two_workers_give_the_in_process_map_bit_for_bit(ref_posterior_path, in_process, client):
    m = availability_map(
        ref_posterior_path, SITES, None, GRID, max_draws=DRAWS, chunk=4, client=client
    )
    assert m.identical(in_process)


def test_a_worker_killed_mid_run_still_gives_every_site(
    ref_posterior_path, in_process, client, tmp_path, monkeypatch
):
    write, killed = sitemap._Store.write, []

    def kill_after_first(self, i, ds):
        write(self, i, ds)
        if not killed:  # one chunk in, the others queued or running: one worker dies
            victim = sorted(client.scheduler_info()["workers"])[0]

            async def die():  # a coroutine: client.run without waiting for the answer
                os._exit(1)

            client.run(die, workers=[victim], wait=False)
            killed.append(victim)

    monkeypatch.setattr(sitemap._Store, "write", kill_after_first)
    out = tmp_path / "map.zarr"
    m = availability_map(
        ref_posterior_path, SITES, None, GRID, max_draws=DRAWS, chunk=4, client=client, out=out
    )
    assert killed
    assert m.sizes["site"] == SITES.sizes["site"] and not np.isnan(m["availability"]).any()
    assert m.identical(in_process)
