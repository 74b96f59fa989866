"""A Dask distributed cluster as a :class:`concurrent.futures.Executor` for descriptor work.

:func:`dask_executor` connects to a running scheduler (``dask scheduler`` / ``dask worker``,
or a Kubernetes ``DaskCluster`` of the Dask operator: see ``docs/scale.md``) and yields its
``Client.get_executor()``, which :func:`recognition.featurize.featurize_dataset` and
:func:`recognition.features.compute_descriptors` take as they take the local process pool.

Dask's scheduler re-runs the tasks of a worker that dies on the others (up to its
``distributed.scheduler.allowed-failures``, 3 by default); what finished before is already in
the store. Errors of the cluster become :class:`~recognition.errors.ClusterError`, one line.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from typing import Any

from recognition.errors import ClusterError

#: seconds to wait for a scheduler to answer before giving up
CONNECT_TIMEOUT = 8.0


@contextmanager
def dask_executor(address: str, *, timeout: float = CONNECT_TIMEOUT) -> Iterator[Executor]:
    """An executor on the Dask cluster whose scheduler is at ``address`` (``tcp://HOST:PORT``).

    Raises
    ------
    ClusterError
        If the scheduler does not answer within ``timeout`` seconds, or the cluster fails a task
        on every worker it tried (a worker killed by each of them).
    """
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - a runtime dependency, kept for installs without it
        raise ClusterError(f"--scheduler needs Dask's distributed package ({exc})") from None
    client = _connect(Client, address, timeout)
    try:
        # pure=False: every batch is its own task (nothing to deduplicate, and no hashing of the descriptor's arguments)
        with client.get_executor(pure=False) as executor:
            try:
                yield executor
            except ImportError as exc:  # raised on a worker that unpickled a batch: vtac is not installed there
                raise ClusterError(f"a worker of the Dask cluster at {address} cannot import the project ({exc}); "
                                   "install vtac on every worker") from None
            except Exception as exc:
                if _is_cluster_failure(exc):
                    raise ClusterError(f"the Dask cluster at {address} lost the work: {_first_line(exc)}") from None
                raise
    finally:
        client.close(timeout=timeout)


def _connect(client_class: Any, address: str, timeout: float) -> Any:
    try:
        return client_class(address, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:  # distributed raises OSError/TimeoutError; a bad URL ValueError
        raise ClusterError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s ({_first_line(exc)})") from None


def _is_cluster_failure(exc: BaseException) -> bool:
    """An error the cluster raised (a worker killed every time, a lost connection), not one of the work itself."""
    module = type(exc).__module__ or ""
    return module.startswith("distributed") or isinstance(exc, (TimeoutError, ConnectionError))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
