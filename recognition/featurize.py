"""Featurize a dataset into a feature store (:mod:`recognition.store`), resumably, on any executor.

:func:`featurize_dataset` lists ``DIR/<label>/*.pcd``, leaves out the clouds the store already
holds, and sends the rest in batches of file paths to a :class:`concurrent.futures.Executor`:
the local process pool of :mod:`recognition.features`, or a Dask cluster's
``Client.get_executor()`` (:mod:`recognition.cluster`). Every batch runs :func:`describe_files`
(read, check, equalize, describe: the same code :func:`~recognition.features.compute_descriptors`
runs), so the values do not depend on where they were computed. Each finished batch becomes one
part file at once, so a run that is interrupted, or whose workers die, keeps every finished row,
and running it again completes the store.

Workers read the clouds themselves: on a cluster, the dataset must be at the same path on
every worker (a shared or replicated file system).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recognition.cache import estimator_identity
from recognition.cloud_checks import check_recognisable
from recognition.clouds import list_dataset, load_points
from recognition.errors import PipelineConfigError, RecognitionError, StoreError
from recognition.features import (
    _compute_chunk,
    _digest,
    _forwarded,
    _progress_bar,
    default_workers,
    local_executor,
    run_chunks,
)
from recognition.geometry import read_geometry
from recognition.pipeline import make_config, make_equalizer, pipeline_entry
from recognition.store import FeatureStore, StoreRows, make_manifest

#: clouds per batch: one task and one part file each (at ~10-200 ms a cloud, seconds of work per task)
DEFAULT_BATCH = 64

# per cloud: relative path, label, content digest, vector (or None), error text (or None), project warnings
_FileOutcome = tuple[str, str, str, "np.ndarray | None", "str | None", list[tuple[type[Warning], str]]]


@dataclass(frozen=True)
class Featurizer:
    """What a store is computed with: the pipeline's descriptor for one role, and its equalizer."""

    pipeline: str
    role: str
    config: Mapping[str, Any]
    name: str
    descriptor: Any
    equalizer: Any | None

    def manifest(self, dataset: str) -> dict[str, Any]:
        identity = estimator_identity(self.descriptor)
        assert identity is not None
        return make_manifest(
            pipeline=self.pipeline, role=self.role, config=self.config, descriptor=identity,
            equalizer=estimator_identity(self.equalizer), dim=int(self.descriptor.dim), dataset=dataset,
        )


@dataclass
class FeaturizeReport:
    """What a run did."""

    total: int = 0  # clouds in the dataset
    skipped: int = 0  # already in the store
    written: int = 0  # rows added now
    parts: int = 0  # part files added now
    failed: list[str] = field(default_factory=list)  # "path: why" of clouds that could not be described


def describe_files(
    files: Sequence[tuple[str, str]], root: str, name: str, descriptor: Any, equalizer: Any | None
) -> list[_FileOutcome]:
    """Worker body: read, check and describe each ``(relative path, label)`` of ``root``.

    A cloud that cannot be read or described is reported in its outcome (error text) and the
    others go on; anything else is a defect and raised.
    """
    outcomes: list[_FileOutcome] = []
    uses_geometry = getattr(descriptor, "uses_geometry", False)
    for relative, label in files:
        path = Path(root) / relative
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                points = load_points(path)
                check_recognisable(points, str(path))
                geometry = read_geometry(path) if uses_geometry else None
            except RecognitionError as exc:
                outcomes.append((relative, label, "", None, str(exc), _forwarded(caught)))
                continue
        digest = _digest(points, geometry)
        [(_, _, vectors, error, notes)] = _compute_chunk(
            [(0, points, False, (name,), str(path), geometry)], equalizer, {name: descriptor}
        )
        message = None if error is None else f"{path}: {error[1]}"
        outcomes.append((relative, label, digest, vectors.get(name), message, notes))
    return outcomes


def pending_files(root: Path, store: FeatureStore) -> tuple[list[tuple[str, str]], int]:
    """``(relative path, label)`` of the clouds of ``root`` not yet in ``store``, and how many are."""
    done = store.keys() if store.exists() else {}
    todo = []
    for label, path in list_dataset(root):
        relative = path.relative_to(root).as_posix()
        if relative not in done:
            todo.append((relative, label))
    return todo, len(done)


def featurize_dataset(
    directory: str | Path,
    store_root: str | Path,
    featurizer: Featurizer,
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    batch_size: int = DEFAULT_BATCH,
    progress: bool = False,
    on_part: Callable[[Path], None] | None = None,
    fresh: bool = False,
) -> FeaturizeReport:
    """Describe every cloud of ``directory`` not yet in the store at ``store_root``.

    The store must be new or hold the same featurizer's rows (checked by the caller, see
    :func:`check_store`); it is created if absent. ``executor`` runs the batches (default: a
    local process pool of ``workers``, in this process when 1); ``on_part(path)`` is told of
    every part file written. ``fresh`` removes the rows a store holds first (``--force``).
    """
    root = Path(directory)
    store = FeatureStore(store_root)
    manifest = featurizer.manifest(str(root.resolve()))
    if fresh:
        store.create(manifest)
    todo, skipped = pending_files(root, store)
    if not store.exists():
        store.create(manifest)
    else:
        manifest = store.manifest()
    report = FeaturizeReport(total=len(todo) + skipped, skipped=skipped)
    batches = [todo[i : i + max(1, batch_size)] for i in range(0, len(todo), max(1, batch_size))]
    # absolute: a cluster's workers do not run in this process's working directory
    args = (str(root.resolve()), featurizer.name, featurizer.descriptor, featurizer.equalizer)
    n_workers = default_workers() if workers is None else max(1, workers)

    def commit(outcomes: list[_FileOutcome]) -> None:
        kept = [o for o in outcomes if o[3] is not None]
        for relative, _, _, _, error, notes in outcomes:
            for category, note in notes:
                warnings.warn(category(f"{root / relative}: {note}"), stacklevel=4)
            if error is not None:
                report.failed.append(error)
        if kept:
            rows = StoreRows(
                [o[0] for o in kept], [o[1] for o in kept], [o[2] for o in kept], np.vstack([o[3] for o in kept])  # type: ignore[misc]
            )
            path = store.write_part(rows, manifest)
            report.written += len(kept)
            report.parts += 1
            if on_part is not None:
                on_part(path)

    with _progress_bar(progress, "featurize", report.total) as advance:
        advance(skipped)
        if executor is None and n_workers == 1:
            for batch in batches:
                commit(describe_files(batch, *args))
                advance(len(batch))
            return report
        pool = executor if executor is not None else local_executor(min(n_workers, max(1, len(batches))), featurizer.equalizer)
        slots = n_workers if executor is None else _executor_slots(executor, n_workers)
        try:
            # two batches per slot in flight: workers never wait for the next, the client holds few results
            for done, outcomes in run_chunks(pool, describe_files, batches, *args, in_flight=2 * slots):
                commit(outcomes)
                advance(len(done))
        finally:
            if executor is None:
                pool.shutdown(wait=True, cancel_futures=True)
    return report


def _executor_slots(executor: Executor, default: int) -> int:
    """Tasks a Dask executor's cluster runs at once (its threads), else ``default``."""
    client = getattr(executor, "_client", None)
    if client is None:
        return default
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # noqa: BLE001 - a cluster that cannot say: the default is only a pacing hint
        return default


def check_store(store_root: str | Path, featurizer: Featurizer, directory: str | Path, *, overwrite: bool = False) -> None:
    """Refuse, before any work, a store that holds rows of another pipeline, role, descriptor or version.

    With ``overwrite`` any store passes: :func:`featurize_dataset` with ``fresh=True`` then starts it afresh.
    """
    store = FeatureStore(store_root)
    root = Path(store_root)
    if root.exists() and not root.is_dir():
        raise StoreError(f"{root}: exists and is not a store directory")
    if root.is_dir() and not store.exists() and any(root.iterdir()):
        raise StoreError(f"{root}: a non-empty directory that is not a feature store")
    if not store.exists() or overwrite:
        return
    held = store.manifest()
    wanted = featurizer.manifest("")
    for key in ("pipeline", "role", "descriptor", "equalizer", "dim"):
        if held.get(key) != wanted[key]:
            raise StoreError(
                f"{root}: holds {held.get(key)!r} as {key}, this run computes {wanted[key]!r} "
                "(give --force to start the store afresh, or another -o)"
            )


def make_featurizer(
    pipeline: str, role: str, *, equalize: bool = True, cell_geometries: Sequence[Any] | None = None
) -> Featurizer:
    """The descriptor ``pipeline`` gives clouds of ``role``, adapted to the cell ``cell_geometries`` describe.

    ``cell_geometries`` are the tactile clouds' geometries (``None`` each where unknown), as
    ``vtac train`` adapts a pipeline to its ``--target`` clouds; ``None``: the nominal cell.
    """
    if role not in ("source", "target"):
        raise PipelineConfigError(f"role must be 'source' or 'target', got {role!r}")
    entry = pipeline_entry(pipeline)
    config = make_config(entry.name, equalize=equalize)
    if cell_geometries is not None:
        config = entry.adapt(config, cell_geometries)
    # the transfer's parameters are not the store's business: they are fitted by vtac train
    config = config.replace(transfer_params={})
    return Featurizer(
        pipeline=entry.name, role=role, config=config.to_dict(), name=config.descriptor,
        descriptor=entry.make_descriptor(config, role), equalizer=make_equalizer(config),
    )
