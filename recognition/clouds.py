"""Point-cloud I/O and the dataset layout.

A cloud is an ``(N, 3)`` float64 array of points in metres. Supported files:

``.pcd``, ``.ply``
    ASCII or binary, read only once the body matches the header
    (:mod:`recognition.pcd_ply`; binary bodies decoded by open3d).
``.xyz``, ``.txt``
    plain text, ``x y z`` per line (extra columns ignored, ``#`` comments allowed).
``.npy``
    a NumPy ``(N, 3)`` array.

Reading validates: non-finite points are dropped and counted, an empty result
or a file that is not a cloud raises :class:`~recognition.errors.CloudError`
naming the file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from tokenize import TokenError

import numpy as np

from outputs import atomic_output, check_output
from recognition.errors import CloudError, DatasetError
from recognition.pcd_ply import read_pcd, read_ply

CLOUD_SUFFIXES = (".pcd", ".ply", ".xyz", ".txt", ".npy")


@dataclass(frozen=True)
class LoadedCloud:
    """A cloud read from disk together with what validation removed."""

    path: Path
    points: np.ndarray  # (N, 3) float64, metres, all finite
    n_dropped: int  # non-finite points removed while reading


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise CloudError(f"{path}: unknown cloud format {suffix or '(none)'!r}; expected one of {', '.join(CLOUD_SUFFIXES)}")
    return suffix


def _read_raw(path: Path, suffix: str) -> np.ndarray:
    if suffix in (".xyz", ".txt"):
        rows: list[list[float]] = []
        with open(path, encoding="utf-8", errors="strict") as handle:
            for line_number, line in enumerate(handle, 1):
                text = line.split("#", 1)[0].replace(",", " ").split()
                if not text:
                    continue
                if len(text) < 3:
                    raise CloudError(f"{path}:{line_number}: expected 'x y z', got {line.strip()!r}")
                try:
                    rows.append([float(v) for v in text[:3]])
                except ValueError:
                    raise CloudError(f"{path}:{line_number}: not a number in {line.strip()!r}") from None
        return np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    if suffix == ".npy":
        try:
            with open(path, "rb") as handle:
                array = np.load(handle, allow_pickle=False)
                trailing = len(handle.read(1))
        except (ValueError, OSError, EOFError, SyntaxError, TokenError) as exc:  # numpy parses the header as Python
            raise CloudError(f"{path}: not a NumPy array file ({type(exc).__name__}: {exc})") from None
        if not isinstance(array, np.ndarray):
            raise CloudError(f"{path}: not a NumPy array file (an archive of several arrays)")
        if trailing:  # np.load ignores them: a file written over, or two files joined
            raise CloudError(f"{path}: bytes follow the array the header declares")
        if array.ndim != 2 or array.shape[1] != 3 or not np.issubdtype(array.dtype, np.number):
            raise CloudError(f"{path}: expected a numeric (N, 3) array, got shape {array.shape} of {array.dtype}")
        return array.astype(np.float64)
    # .pcd / .ply: the body is checked against the header first (open3d trusts the header blindly).
    return read_ply(path) if suffix == ".ply" else read_pcd(path)


def read_cloud(path: str | os.PathLike[str]) -> LoadedCloud:
    """Read and validate one cloud.

    Raises
    ------
    CloudError
        If the file is missing, not a cloud, or holds no finite point.
    """
    path = Path(path)
    if path.is_dir():
        raise CloudError(f"{path}: is a directory, not a cloud file")
    suffix = _suffix(path)
    if not path.exists():
        raise CloudError(f"{path}: no such file")
    if not path.is_file():
        raise CloudError(f"{path}: not a regular file (a device, pipe or socket), not a cloud file")
    try:
        raw = _read_raw(path, suffix)
    except CloudError:
        raise
    except (OSError, UnicodeDecodeError, ValueError, RuntimeError) as exc:
        raise CloudError(f"{path}: cannot read cloud ({exc})") from None
    finite = np.isfinite(raw).all(axis=1)
    points = np.ascontiguousarray(raw[finite])
    if len(points) == 0:
        what = "only non-finite points" if len(raw) else "no points"
        raise CloudError(f"{path}: empty cloud ({what})")
    return LoadedCloud(path=path, points=points, n_dropped=int(len(raw) - len(points)))


def load_points(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a cloud and return its finite points, ``(N, 3)`` metres."""
    return read_cloud(path).points


def write_cloud(path: str | os.PathLike[str], points: np.ndarray, *, overwrite: bool = True) -> Path:
    """Write ``(N, 3)`` points (metres) in the format given by the file suffix.

    The file is written atomically (:func:`outputs.atomic_output`): an existing file is
    never left half-written, and replaced only with ``overwrite``; a special file is never
    written to.
    """
    path = Path(path)
    suffix = _suffix(path)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudError(f"{path}: can only write (N, 3) points, got shape {points.shape}")
    with atomic_output(path, overwrite=overwrite) as tmp:
        if suffix in (".xyz", ".txt"):
            np.savetxt(tmp, points, fmt="%.9g")
        elif suffix == ".npy":
            with open(tmp, "wb") as handle:
                np.save(handle, points, allow_pickle=False)
        else:
            import open3d as o3d  # most of a second to import: only where a cloud is written through it

            cloud = o3d.geometry.PointCloud()
            cloud.points = o3d.utility.Vector3dVector(points)
            if not o3d.io.write_point_cloud(tmp, cloud, write_ascii=False):
                raise CloudError(f"{path}: open3d could not write the cloud")
    return path


def check_cloud_output(path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Check before any work that ``path`` may be written as a cloud: a known suffix and a safe output path."""
    _suffix(Path(path))
    return check_output(path, overwrite=overwrite)


@dataclass(frozen=True)
class CloudSummary:
    """What ``vtac info`` reports for a cloud."""

    path: str
    points: int
    dropped: int
    bbox_min: list[float]
    bbox_max: list[float]
    extent: list[float]
    centroid: list[float]


def summarize(cloud: LoadedCloud) -> CloudSummary:
    pts = cloud.points
    low, high = pts.min(axis=0), pts.max(axis=0)
    return CloudSummary(
        path=str(cloud.path),
        points=len(pts),
        dropped=cloud.n_dropped,
        bbox_min=low.tolist(),
        bbox_max=high.tolist(),
        extent=(high - low).tolist(),
        centroid=pts.mean(axis=0).tolist(),
    )


def list_dataset(directory: str | os.PathLike[str]) -> list[tuple[str, Path]]:
    """List a dataset laid out as ``DIR/<label>/<anything>.<ext>``.

    Returns ``(label, path)`` pairs sorted by label then path. Hidden files and the
    geometry sidecars of clouds (:mod:`recognition.geometry`) are
    ignored.

    Raises
    ------
    DatasetError
        If the directory is missing, holds no label folder, a label folder is
        empty, or a file has an unknown extension.
    """
    root = Path(directory)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset directory")
    pairs: list[tuple[str, Path]] = []
    label_dirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not label_dirs:
        raise DatasetError(f"{root}: no label folders (expected {root}/<label>/<cloud>.pcd)")
    for label_dir in label_dirs:
        files = sorted(p for p in label_dir.iterdir() if p.is_file() and not p.name.startswith("."))
        if not files:
            raise DatasetError(f"{label_dir}: empty class folder")
        names = {file.name for file in files}
        for file in files:
            if file.suffix.lower() == ".json" and any(f"{file.stem}{suffix}" in names for suffix in CLOUD_SUFFIXES):
                continue  # the geometry sidecar of the cloud beside it (recognition.geometry)
            if file.suffix.lower() not in CLOUD_SUFFIXES:
                raise DatasetError(
                    f"{file}: unknown extension {file.suffix!r} in dataset (expected {', '.join(CLOUD_SUFFIXES)})"
                )
            pairs.append((label_dir.name, file))
    return pairs
