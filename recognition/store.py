"""Feature stores: the descriptors of a whole dataset as a directory of Parquet part files.

Layout of a store ``STORE/``::

    manifest.json            what every row was computed with (below)
    part-<n>-<token>.parquet one batch of rows, written atomically (temporary name, fsync, rename)

``manifest.json`` holds ``format`` ("vtac-features"), ``format_version``, ``descriptor_version``
(the vtac version that computed the values: a descriptor's numbers may change between
versions, as the descriptor cache's keys assume), ``pipeline``, ``role`` ("source": visual,
"target": tactile), ``config`` (the :class:`~recognition.composition.PipelineConfig` the
descriptors were computed for, as a dict), ``descriptor`` (class path and parameters of the
descriptor object, with its role's sensor), ``equalizer`` (the same, or null), ``dim``, and
``dataset`` (the directory featurized, for people).

Every part file has the columns

============== ======================= ==================================================
column         type                    meaning
============== ======================= ==================================================
path           string                  the cloud file, relative to the dataset directory
label          string                  its class folder
content_sha256 string                  SHA-256 of the cloud's float64 points (and geometry)
descriptor     string                  descriptor name (``touch-shape``, ``clue``, ...)
params         string                  the descriptor's parameters, canonical JSON
values         fixed_size_list<double> the descriptor vector, ``dim`` values
============== ======================= ==================================================

and repeats ``descriptor_version`` in its Parquet key-value metadata, so a part copied from
another store is recognised. Rows are only ever added: a part is complete or absent, and a
cloud already in the store is not described again (resuming is the default). Readers
(:func:`read_features`) go part by part, in batches, into one preallocated matrix, and
return rows sorted by path, whatever order the parts were written in.
"""

from __future__ import annotations

import json
import os
import re
import secrets
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from outputs import atomic_output, atomic_write_text
from recognition.cache import software_version
from recognition.errors import StoreError, StoreVersionError

STORE_FORMAT = "vtac-features"
STORE_FORMAT_VERSION = 1
MANIFEST = "manifest.json"
_PART = re.compile(r"^part-\d{6}-[0-9a-f]{8}\.parquet$")
# Rows read per Arrow batch: bounds what a reader holds beside the matrix it fills (~44 values x 8 B x 4096 rows).
READ_BATCH_ROWS = 4096


@dataclass(frozen=True)
class StoreRows:
    """Rows to add to a store: one per described cloud."""

    paths: list[str]
    labels: list[str]
    digests: list[str]
    values: np.ndarray  # (n, dim) float64


@dataclass(frozen=True)
class Features:
    """What a store holds, sorted by path."""

    manifest: dict[str, Any]
    paths: list[str]
    labels: list[str]
    digests: list[str]
    X: np.ndarray  # (n, dim) float64

    @property
    def config(self) -> dict[str, Any]:
        return dict(self.manifest["config"])


def make_manifest(
    *, pipeline: str, role: str, config: Mapping[str, Any], descriptor: Mapping[str, Any], equalizer: Mapping[str, Any] | None,
    dim: int, dataset: str,
) -> dict[str, Any]:
    """The manifest of a new store (see the module docstring)."""
    return {
        "format": STORE_FORMAT, "format_version": STORE_FORMAT_VERSION, "descriptor_version": software_version(),
        "pipeline": pipeline, "role": role, "config": dict(config), "descriptor": dict(descriptor),
        "equalizer": None if equalizer is None else dict(equalizer), "dim": int(dim), "dataset": dataset,
    }


def _pyarrow() -> tuple[Any, Any]:
    # pyarrow starts its allocator and thread pools on import: only in processes that read or write a store
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


class FeatureStore:
    """A store directory, opened for reading or for adding rows.

    Parameters
    ----------
    root : path
        The store directory.
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    # -- manifest -------------------------------------------------------------------------------

    def exists(self) -> bool:
        return (self.root / MANIFEST).is_file()

    def manifest(self) -> dict[str, Any]:
        """The store's manifest, checked: refused if another format or descriptor version wrote it."""
        path = self.root / MANIFEST
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise StoreError(f"{self.root}: not a feature store (no {MANIFEST}; vtac featurize writes one)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise StoreError(f"{path}: unreadable store manifest ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != STORE_FORMAT:
            raise StoreError(f"{path}: not a vtac feature store manifest")
        if data.get("format_version") != STORE_FORMAT_VERSION:
            raise StoreVersionError(
                f"{self.root}: store format version {data.get('format_version')!r} is not the supported {STORE_FORMAT_VERSION}"
            )
        check_version(self.root, data.get("descriptor_version"))
        missing = {"pipeline", "role", "config", "descriptor", "dim"} - set(data)
        if missing:
            raise StoreError(f"{path}: store manifest lacks {', '.join(sorted(missing))}")
        return data

    def create(self, manifest: Mapping[str, Any]) -> None:
        """Start an empty store (the directory may exist; a manifest there is replaced, its parts removed)."""
        self.root.mkdir(parents=True, exist_ok=True)
        for part in self.parts():
            part.unlink()
        atomic_write_text(self.root / MANIFEST, json.dumps(dict(manifest), indent=1, sort_keys=True) + "\n")

    # -- parts ----------------------------------------------------------------------------------

    def parts(self) -> list[Path]:
        """The complete part files, by name (temporaries of an interrupted write are not parts)."""
        if not self.root.is_dir():
            return []
        return sorted(p for p in self.root.iterdir() if _PART.match(p.name))

    def write_part(self, rows: StoreRows, manifest: Mapping[str, Any]) -> Path:
        """Add ``rows`` as one new part file, atomically; returns its path."""
        pa, pq = _pyarrow()
        dim = int(manifest["dim"])
        values = np.ascontiguousarray(rows.values, dtype=np.float64)
        if values.shape != (len(rows.paths), dim):
            raise StoreError(f"{self.root}: {values.shape} values for {len(rows.paths)} rows of dimension {dim}")
        descriptor = str(manifest["config"]["descriptor"])
        params = json.dumps(manifest["descriptor"].get("params", {}), sort_keys=True, separators=(",", ":"))
        table = pa.table(
            {
                "path": pa.array(rows.paths, pa.string()),
                "label": pa.array(rows.labels, pa.string()),
                "content_sha256": pa.array(rows.digests, pa.string()),
                "descriptor": pa.array([descriptor] * len(rows.paths), pa.string()),
                "params": pa.array([params] * len(rows.paths), pa.string()),
                "values": pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), pa.float64()), dim),
            }
        ).replace_schema_metadata({"vtac-descriptor-version": str(manifest["descriptor_version"])})
        number = len(self.parts())
        path = self.root / f"part-{number:06d}-{secrets.token_hex(4)}.parquet"
        with atomic_output(path, overwrite=False) as temporary:
            pq.write_table(table, temporary, compression="zstd")
        return path

    def _check_part(self, path: Path, parquet: Any, manifest: Mapping[str, Any]) -> None:
        metadata = parquet.schema_arrow.metadata or {}
        written = metadata.get(b"vtac-descriptor-version", b"").decode() or None
        check_version(path, written, expected=str(manifest["descriptor_version"]))
        names = set(parquet.schema_arrow.names)
        if not {"path", "label", "content_sha256", "values"} <= names:
            raise StoreError(f"{path}: not a part of a feature store (columns {sorted(names)})")

    def keys(self) -> dict[str, str]:
        """``{path: content_sha256}`` of every row, reading only those two columns."""
        _, pq = _pyarrow()
        manifest = self.manifest()
        found: dict[str, str] = {}
        for part in self.parts():
            parquet = self._open(part, pq)
            self._check_part(part, parquet, manifest)
            for batch in parquet.iter_batches(batch_size=READ_BATCH_ROWS, columns=["path", "content_sha256"]):
                found.update(zip(batch.column(0).to_pylist(), batch.column(1).to_pylist(), strict=True))
        return found

    @staticmethod
    def _open(part: Path, pq: Any) -> Any:
        try:
            return pq.ParquetFile(part)
        except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
            raise StoreError(f"{part}: unreadable part file ({exc})") from None

    def iter_batches(self) -> Iterator[tuple[list[str], list[str], list[str], np.ndarray]]:
        """``(paths, labels, digests, values)`` per Arrow batch of every part, in part order."""
        _, pq = _pyarrow()
        manifest = self.manifest()
        dim = int(manifest["dim"])
        for part in self.parts():
            parquet = self._open(part, pq)
            self._check_part(part, parquet, manifest)
            columns = ["path", "label", "content_sha256", "values"]
            for batch in parquet.iter_batches(batch_size=READ_BATCH_ROWS, columns=columns):
                flat = batch.column(3).flatten().to_numpy(zero_copy_only=False)
                values = np.asarray(flat, dtype=np.float64).reshape(-1, dim)
                if len(values) != batch.num_rows or not np.isfinite(values).all():
                    raise StoreError(f"{part}: values are not {batch.num_rows} finite vectors of dimension {dim}")
                yield batch.column(0).to_pylist(), batch.column(1).to_pylist(), batch.column(2).to_pylist(), values

    def count(self) -> int:
        """Rows in the store, from the part footers (no data read)."""
        _, pq = _pyarrow()
        return sum(self._open(part, pq).metadata.num_rows for part in self.parts())


def check_version(where: object, found: Any, expected: str | None = None) -> None:
    """Refuse values computed by another descriptor version, naming both."""
    expected = expected if expected is not None else software_version()
    if found != expected:
        raise StoreVersionError(
            f"{where}: features computed by descriptor version {found}, this is descriptor version {expected} "
            "(featurize the dataset again, into a new store or with --force)"
        )


def read_features(root: str | os.PathLike[str]) -> Features:
    """Every row of a store, sorted by path, into one ``(n, dim)`` float64 matrix.

    Parts are read in Arrow batches of :data:`READ_BATCH_ROWS` rows into a matrix allocated
    once from the footers' row counts, so reading holds the matrix and one batch, never a
    table of the whole store. A path present twice (two runs on one store) is kept once if
    both rows agree, refused otherwise.
    """
    store = FeatureStore(root)
    manifest = store.manifest()
    total = store.count()
    dim = int(manifest["dim"])
    X = np.empty((total, dim), dtype=np.float64)
    paths: list[str] = []
    labels: list[str] = []
    digests: list[str] = []
    row = 0
    for batch_paths, batch_labels, batch_digests, values in store.iter_batches():
        X[row : row + len(values)] = values
        row += len(values)
        paths.extend(batch_paths)
        labels.extend(batch_labels)
        digests.extend(batch_digests)
    if row != total:
        raise StoreError(f"{store.root}: the part footers count {total} rows, the parts hold {row}")
    order = sorted(range(total), key=paths.__getitem__)
    keep: list[int] = []
    for index in order:
        if keep and paths[keep[-1]] == paths[index]:
            if digests[keep[-1]] != digests[index] or not np.array_equal(X[keep[-1]], X[index]):
                raise StoreError(f"{store.root}: {paths[index]} appears twice with different values")
            continue
        keep.append(index)
    return Features(manifest, [paths[i] for i in keep], [labels[i] for i in keep], [digests[i] for i in keep], X[keep])
