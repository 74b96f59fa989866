"""Descriptors of many clouds: equalize once per cloud, compute every requested descriptor, in parallel, cached.

:func:`compute_descriptors` is what training, recognition and evaluation call.
Cache look-ups happen in the calling process; only the misses go to a process
pool (``forkserver`` start method: no fork of a process that already runs
BLAS or open3d threads), or to any :class:`concurrent.futures.Executor` given
(a Dask cluster's ``Client.get_executor()``; :func:`run_chunks` is the one submission
loop of both). Each cloud is equalized at most once per call (and
its equalized form is cached too), then every descriptor missing for it is
computed from the same equalized cloud. Results do not depend on the number of
workers: descriptors are deterministic functions of cloud and parameters.
"""

from __future__ import annotations

import hashlib
import importlib
import multiprocessing
import os
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from recognition.cache import DescriptorCache, cloud_digest
from recognition.cloud_checks import check_recognisable
from recognition.errors import RecognitionError, RecognitionWarning, WorkerError
from recognition.transfer._base import single_threaded_blas

# Below this many clouds to compute, starting worker processes costs more than it saves.
_MIN_PARALLEL_JOBS = 8

_Job = tuple[int, np.ndarray, bool, tuple[str, ...], str, Any]
# index, equalized cloud, descriptors, error (type, message), the project warnings raised for it (type, message)
_Outcome = tuple[int, "np.ndarray | None", dict[str, np.ndarray], "tuple[str, str] | None", list[tuple[type[Warning], str]]]


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _equalize(equalizer: Any, points: np.ndarray) -> np.ndarray:
    return np.asarray(equalizer.transform([points])[0], dtype=np.float64)


def _compute_chunk(jobs: list[_Job], equalizer: Any | None, descriptors: Mapping[str, Any]) -> list[_Outcome]:
    """Worker body: equalize (unless already equalized) and describe each cloud of the chunk."""
    with single_threaded_blas():
        return _compute_chunk_unlimited(jobs, equalizer, descriptors)


def _compute_chunk_unlimited(jobs: list[_Job], equalizer: Any | None, descriptors: Mapping[str, Any]) -> list[_Outcome]:
    outcomes: list[_Outcome] = []
    for index, points, is_equalized, wanted, where, geometry in jobs:
        equalized: np.ndarray | None = None
        # Project warnings go back with the outcome: the caller says which cloud, in its own process.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RecognitionWarning)
            try:
                if equalizer is not None and not is_equalized:
                    equalized = _equalize(equalizer, points)
                    points = equalized
                vectors = {name: np.asarray(_describe(descriptors[name], points, geometry), dtype=np.float64) for name in wanted}
            except RecognitionError as exc:
                error = (type(exc).__module__ + ":" + type(exc).__qualname__, str(exc))
                outcomes.append((index, None, {}, error, _forwarded(caught)))
                continue
            except Exception as exc:
                # Not an input problem but a defect: keep its type and traceback, say which cloud triggered it.
                exc.add_note(f"while computing {', '.join(wanted)} for {where}")
                raise
        outcomes.append((index, equalized, vectors, None, _forwarded(caught)))
    return outcomes


def _forwarded(caught: list[warnings.WarningMessage]) -> list[tuple[type[Warning], str]]:
    """The project warnings of ``caught``; any other warning is shown as it would have been."""
    notes: list[tuple[type[Warning], str]] = []
    for w in caught:
        if issubclass(w.category, RecognitionWarning):
            notes.append((w.category, str(w.message)))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return notes


def _describe(descriptor: Any, points: np.ndarray, geometry: Any) -> np.ndarray:
    """One descriptor vector; descriptors that declare ``uses_geometry`` also get the cloud's geometry."""
    if getattr(descriptor, "uses_geometry", False):
        return np.asarray(descriptor.compute(points, geometry))
    return np.asarray(descriptor.compute(points))


def _digest(points: np.ndarray, geometry: Any) -> str:
    """Cache key of a cloud: its points, and its geometry when it has one (the same points mean another frame)."""
    digest = cloud_digest(points)
    if geometry is None:
        return digest
    return digest[:48] + hashlib.sha256(geometry.identity().encode()).hexdigest()[:16]


def _equalizer_module(equalizer: Any | None) -> list[str]:
    return [type(equalizer).__module__] if equalizer is not None else []


def _reraise(error: tuple[str, str], where: str) -> None:
    module_name, _, qualname = error[0].partition(":")
    cls: Any = RecognitionError
    try:
        candidate = getattr(importlib.import_module(module_name), qualname)
        if isinstance(candidate, type) and issubclass(candidate, RecognitionError):
            cls = candidate
    except (ImportError, AttributeError):
        pass
    raise cls(f"{where}: {error[1]}")


def compute_descriptors(
    clouds: Sequence[np.ndarray],
    descriptors: Mapping[str, Any],
    equalizer: Any | None = None,
    *,
    workers: int | None = 1,
    cache: DescriptorCache | None = None,
    progress: bool = False,
    names: Sequence[str | Path] | None = None,
    description: str = "descriptors",
    geometries: Sequence[Any] | None = None,
    executor: Executor | None = None,
) -> dict[str, np.ndarray]:
    """Descriptor matrices of ``clouds``, one ``(len(clouds), dim)`` array per descriptor name.

    Parameters
    ----------
    clouds : sequence of (N, 3) arrays
        Raw clouds in metres.
    descriptors : mapping name -> descriptor
        Objects with ``compute(points) -> (dim,)`` and ``get_params()``.
    equalizer : optional
        Object with ``transform(list_of_clouds) -> list_of_clouds``, applied
        before every descriptor; ``None`` skips equalization.
    workers : int or None
        Processes; ``None`` uses every core, 1 computes in this process.
    cache : DescriptorCache, optional
        ``None`` bypasses the cache.
    progress : bool
        Show a progress bar on stderr.
    names : sequence, optional
        Where each cloud came from, used in error messages.
    geometries : sequence of CloudGeometry or None, optional
        What is known of each cloud's frame (:mod:`recognition.geometry`), for descriptors that
        declare ``uses_geometry``; the others ignore it.
    executor : concurrent.futures.Executor, optional
        Where the misses are computed instead of a local process pool of ``workers`` (e.g. a Dask
        ``Client.get_executor()``); the same function runs per chunk of clouds either way, so the
        values are the same.
    """
    n = len(clouds)
    if geometries is not None and len(geometries) != n:
        raise RecognitionError(f"{n} clouds but {len(geometries)} geometries")
    geometry_of = list(geometries) if geometries is not None else [None] * n
    results: dict[str, list[np.ndarray | None]] = {name: [None] * n for name in descriptors}
    rows = _CachedRows(cache, clouds, geometry_of, descriptors, equalizer)

    def where(index: int) -> str:
        return str(names[index]) if names is not None else f"cloud {index}"

    jobs = _planned_jobs(clouds, rows, results, where, geometry_of)

    def absorb(outcomes: list[_Outcome]) -> None:
        for index, equalized, vectors, error, notes in outcomes:
            for category, note in notes:
                warnings.warn(category(f"{where(index)}: {note}"), stacklevel=3)
            if error is not None:
                _reraise(error, where(index))
            rows.store(index, equalized, vectors)
            for name, vector in vectors.items():
                results[name][index] = vector

    n_workers = default_workers() if workers is None else max(1, int(workers))
    with _progress_bar(progress, description, n) as advance:
        advance(n - len(jobs))
        if executor is None and (n_workers == 1 or len(jobs) < _MIN_PARALLEL_JOBS):
            for job in jobs:
                absorb(_compute_chunk([job], equalizer, descriptors))
                advance(1)
        else:
            chunk = max(1, min(16, len(jobs) // (n_workers * 4)))
            chunks = [jobs[i : i + chunk] for i in range(0, len(jobs), chunk)]
            with _given_or_local(executor, n_workers, len(chunks), equalizer) as pool:
                for done, outcomes in run_chunks(pool, _compute_chunk, chunks, equalizer, dict(descriptors)):
                    absorb(outcomes)
                    advance(len(done))
    return {
        name: np.vstack([v for v in vectors if v is not None]) if n else np.zeros((0, getattr(descriptors[name], "dim", 0)))
        for name, vectors in results.items()
    }


class _CachedRows:
    """What the cache holds for one call: each cloud's digest, the descriptors' and the equalized clouds' namespaces."""

    def __init__(self, cache: DescriptorCache | None, clouds: Sequence[np.ndarray], geometry_of: list[Any],
                 descriptors: Mapping[str, Any], equalizer: Any | None) -> None:
        self.cache = cache
        self.digests = [_digest(points, geometry_of[i]) for i, points in enumerate(clouds)] if cache is not None else []
        self.spaces = {name: cache.descriptor_namespace(name, d, equalizer) for name, d in descriptors.items()} if cache else {}
        self.equalized_space = cache.equalized_namespace(equalizer) if cache is not None and equalizer is not None else None

    def vector(self, name: str, index: int) -> np.ndarray | None:
        return self.cache.load(self.spaces[name], self.digests[index]) if self.cache is not None else None

    def equalized(self, index: int) -> np.ndarray | None:
        if self.equalized_space is None or self.cache is None:
            return None
        stored = self.cache.load(self.equalized_space, self.digests[index])
        return stored if stored is not None and stored.ndim == 2 and stored.shape[1] == 3 else None

    def store(self, index: int, equalized: np.ndarray | None, vectors: Mapping[str, np.ndarray]) -> None:
        if self.cache is None:
            return
        if equalized is not None and self.equalized_space is not None:
            self.cache.store(self.equalized_space, self.digests[index], equalized)
        for name, vector in vectors.items():
            self.cache.store(self.spaces[name], self.digests[index], vector)


def _planned_jobs(
    clouds: Sequence[np.ndarray], rows: _CachedRows, results: dict[str, list[np.ndarray | None]],
    where: Callable[[int], str], geometry_of: list[Any],
) -> list[_Job]:
    """The clouds with descriptors the cache lacks, on their equalized cloud where the cache has it; ``results``
    takes the cached vectors. Every cloud is checked first."""
    for index, points in enumerate(clouds):  # before any work: a degenerate cloud would still get a descriptor
        check_recognisable(points, where(index))
    jobs: list[_Job] = []
    for index, points in enumerate(clouds):
        missing: list[str] = []
        for name in results:
            vector = rows.vector(name, index)
            if vector is None:
                missing.append(name)
            else:
                results[name][index] = vector
        if not missing:
            continue
        stored = rows.equalized(index)
        source, is_equalized = (stored, True) if stored is not None else (np.asarray(points, dtype=np.float64), False)
        jobs.append((index, source, is_equalized, tuple(missing), where(index), geometry_of[index]))
    return jobs


def local_executor(workers: int, equalizer: Any | None = None) -> ProcessPoolExecutor:
    """The local process pool descriptors are computed in (``forkserver``: no fork of a process running BLAS threads)."""
    context = multiprocessing.get_context("forkserver")
    # Import the heavy modules once in the fork server, not once per worker.
    context.set_forkserver_preload(["recognition.features", "recognition.descriptors", *_equalizer_module(equalizer)])
    return ProcessPoolExecutor(max_workers=workers, mp_context=context)


def _given_or_local(
    executor: Executor | None, workers: int, n_chunks: int, equalizer: Any | None
) -> AbstractContextManager[Executor]:
    if executor is not None:
        return nullcontext(executor)  # the caller's: not shut down here
    return local_executor(min(workers, n_chunks), equalizer)


def run_chunks(
    executor: Executor, function: Callable[..., Any], chunks: Sequence[Sequence[Any]], *args: Any, in_flight: int | None = None
) -> Iterator[tuple[Sequence[Any], Any]]:
    """``(chunk, function(chunk, *args))`` for every chunk, in the order they finish.

    At most ``in_flight`` chunks (default: all) are submitted at a time, so a long run holds
    only those chunks' inputs and results, not the whole dataset's. Pending chunks are
    cancelled if the consumer stops or an error is raised.

    Raises
    ------
    WorkerError
        If the local process pool broke (a worker died or could not start).
    """
    limit = len(chunks) if in_flight is None else max(1, in_flight)
    queue = iter(chunks)
    pending: dict[Future[Any], Sequence[Any]] = {}

    def submit_next() -> None:
        for chunk in queue:
            pending[executor.submit(function, chunk, *args)] = chunk
            return

    for _ in range(limit):
        submit_next()
    try:
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                chunk = pending.pop(future)
                result = future.result()
                submit_next()
                yield chunk, result
    except BrokenProcessPool as exc:
        raise WorkerError(
            "descriptor worker processes died or could not start (a script that computes descriptors with "
            "workers > 1 must guard its entry point with `if __name__ == \"__main__\":`; workers=1 computes "
            "in-process)"
        ) from exc
    finally:
        for future in pending:
            future.cancel()


class _progress_bar:
    """Context manager yielding ``advance(k)``; a rich progress bar on stderr when enabled."""

    def __init__(self, enabled: bool, description: str, total: int) -> None:
        self.enabled, self.description, self.total = enabled and total > 0, description, total
        self._progress: Any = None
        self._task: Any = None

    def __enter__(self) -> Any:
        if not self.enabled:
            return lambda k: None
        # rich's progress machinery, a sixth of a second to import: only when a bar is shown
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self._progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self._progress.start()
        self._task = self._progress.add_task(self.description, total=self.total)

        def advance(k: int) -> None:
            if k:
                self._progress.advance(self._task, k)

        return advance

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()
