"""dask.distributed, the optional engine behind fleets and site maps.

:func:`lrfcal.inference.fleet.calibrate_many` and
:func:`lrfcal.decisions.sitemap.availability_map` (and the CLI's ``--scheduler`` /
``--workers``) get their client from :func:`dask_client`: a client the caller made, a
running scheduler's address, or a new local cluster of worker processes. Without any of
them the work runs in this process and dask is never imported. dask comes with the
``lrfcal[distributed]`` extra; :func:`distributed_module` says so in one line when it
is missing.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from lrfcal.errors import ClusterError, MissingExtraError

__all__ = ["EXTRA", "dask_client", "distributed_module"]

#: The optional extra that brings dask.distributed (and zarr for site-map stores).
EXTRA = "distributed"

#: Seconds a client waits for a scheduler address to answer.
CONNECT_TIMEOUT_S = 30


def distributed_module(needed_by: str):
    """The ``distributed`` module, or :class:`~lrfcal.errors.MissingExtraError` naming
    ``lrfcal[distributed]`` and ``needed_by`` (what wanted it)."""
    try:
        import dask  # noqa: F401
        import distributed
    except ImportError as e:
        raise MissingExtraError(EXTRA, [e.name or "distributed"], needed_by) from None
    return distributed


@contextlib.contextmanager
def dask_client(client: Any = None, workers: int | None = None, *, needed_by: str) -> Iterator:
    """A dask.distributed client for a run, or None (the run stays in this process).

    Args:
        client: a ``distributed.Client`` (used, left open), or a scheduler address such
            as ``"tcp://host:8786"`` (connected, closed at the end).
        workers: instead of ``client``: start a ``LocalCluster`` of that many worker
            processes, one thread each, and close it at the end.
        needed_by: what the client is for, in the missing-extra message.

    Raises:
        ClusterError: both given, a ``workers`` that is not an integer >= 1, or an
            address that does not answer within :data:`CONNECT_TIMEOUT_S`.
        MissingExtraError: dask.distributed is not installed.
    """
    if client is None and workers is None:
        yield None
        return
    if client is not None and workers is not None:
        raise ClusterError("give a client (or scheduler address) or workers, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)):
        raise ClusterError(f"workers: expected an integer >= 1, got {workers!r}")
    if workers is not None and workers < 1:
        raise ClusterError(f"workers: expected an integer >= 1, got {workers}")
    dd = distributed_module(needed_by)
    if client is not None and not isinstance(client, str):
        yield client
        return
    with contextlib.ExitStack() as stack:
        if isinstance(client, str):
            try:
                c = stack.enter_context(dd.Client(client, timeout=f"{CONNECT_TIMEOUT_S}s"))
            except (OSError, TimeoutError, ValueError) as e:
                raise ClusterError(f"scheduler {client}: cannot connect ({e})") from None
        else:
            cluster = stack.enter_context(
                dd.LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                )
            )
            c = stack.enter_context(dd.Client(cluster))
        yield c
