"""lrfcal.cluster.dask_client: the one way fleets and site maps get a dask client.

Expected values are the documented contract: no client and no workers -> None (the run
stays in this process); a bad ``workers`` or both options -> one-line ClusterError; a
missing dask -> MissingExtraError naming ``lrfcal[distributed]``; an address that does
not answer -> ClusterError naming it. The running-cluster cases (a LocalCluster of
worker processes, a caller's client left open) are in the fleet and site-map cluster
tests, which get their clusters from this helper.
"""

from __future__ import annotations

import socket
import sys

import pytest

from lrfcal import cluster
from lrfcal.cluster import dask_client
from lrfcal.errors import ClusterError, LrfcalError, MissingExtraError


def test_neither_option_runs_in_this_process():
    with dask_client(needed_by="a test") as c:
        assert c is None


@pytest.mark.parametrize("workers", [0, -1, 1.5, True, "2"])
def test_a_bad_worker_count_is_one_line(workers):
    with pytest.raises(ClusterError, match=r"^workers: expected an integer >= 1, got "):
        with dask_client(workers=workers, needed_by="a test"):
            pass


def test_a_client_and_workers_together_are_refused():
    with pytest.raises(ClusterError, match="not both"):
        with dask_client("tcp://127.0.0.1:1", 2, needed_by="a test"):
            pass


def test_without_dask_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(MissingExtraError, match=r"lrfcal\[distributed\]") as e:
        with dask_client(workers=2, needed_by="fleet calibration on a dask cluster"):
            pass
    assert "fleet calibration on a dask cluster" in str(e.value)
    assert isinstance(e.value, LrfcalError) and "\n" not in str(e.value)


def test_an_address_that_does_not_answer_is_named(monkeypatch):
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1)
        address = f"tcp://127.0.0.1:{port}"
        with pytest.raises(ClusterError, match=rf"^scheduler {address}: cannot connect"):
            with dask_client(address, needed_by="a test"):
                pass
