"""On-disk cache of equalized clouds and descriptors, keyed by cloud content and parameters.

Layout under the cache root (``$XDG_CACHE_HOME/vtac``, default ``~/.cache/vtac``)::

    descriptors/<name>-<key>/params.json          what the key stands for (for people)
    descriptors/<name>-<key>/<h[:2]>/<h>.npy      one (dim,) float64 vector per cloud
    equalized/<key>/params.json
    equalized/<key>/<h[:2]>/<h>.npy               one equalized (M, 3) cloud per input cloud

``h`` is the SHA-256 of the raw input cloud (shape and little-endian float64
bytes), ``key`` the first 16 hex digits of the SHA-256 of the canonical JSON of
{cache format, software version, descriptor class and parameters, equalizer
class and parameters or null}. Changing any parameter or the software version
therefore starts a fresh namespace; stale namespaces are never read. Files are
written to a temporary name and renamed, so concurrent writers and interrupted
runs leave no half-written entry. Arrays are read with ``allow_pickle=False``.

Every entry is verified: after the ``.npy`` bytes (which ``np.load`` still reads
alone) comes a trailer ``vtac-sha256:<64 hex digits>``, the SHA-256 of the entry's
namespace, its name ``h`` and its ``.npy`` bytes. An entry whose values were
replaced, whose bytes were damaged, or that was copied under another name fails
the check: it counts as a miss (recomputed and rewritten) and is reported with a
:class:`~recognition.errors.CacheWarning`.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import warnings
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from recognition.errors import CacheError, CacheWarning

CACHE_FORMAT = 2  # 2: entries carry a SHA-256 trailer
_TRAILER_TAG = b"vtac-sha256:"
_TRAILER_SIZE = len(_TRAILER_TAG) + 64


def software_version() -> str:
    """Installed version of the ``vtac`` distribution (recorded in models, part of cache keys)."""
    try:
        return version("vtac")
    except PackageNotFoundError:
        return "0.0.0+unknown"


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/vtac``, or ``~/.cache/vtac`` when the variable is unset or empty."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vtac"


def cloud_digest(points: np.ndarray) -> str:
    """SHA-256 (hex) of a cloud's shape and float64 little-endian coordinates."""
    array = np.ascontiguousarray(points, dtype="<f8")
    digest = hashlib.sha256(f"{array.shape}".encode())
    digest.update(array.tobytes())
    return digest.hexdigest()


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in sorted(value.items())}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


#: classes that moved, by the path they were first recorded under (caches and feature stores made before stay valid)
RECORDED_PATHS = {
    "recognition.descriptors.modal.ModalDescriptor": "recognition.improved.ModalDescriptor",
    "recognition.descriptors.modal.ModalConcat": "recognition.improved.ModalConcat",
}


def estimator_identity(estimator: Any | None) -> dict[str, Any] | None:
    """Class path and parameters of a descriptor or equalizer, JSON-ready (``None`` stays ``None``)."""
    if estimator is None:
        return None
    cls = type(estimator)
    path = f"{cls.__module__}.{cls.__qualname__}"
    return {"class": RECORDED_PATHS.get(path, path), "params": _jsonable(estimator.get_params())}


def _key(identity: dict[str, Any]) -> str:
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class DescriptorCache:
    """Descriptor and equalized-cloud store under ``root`` (default :func:`default_cache_dir`).

    Parameters
    ----------
    root : path, optional
        Cache directory; created on first write.
    """

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()

    # -- namespaces ---------------------------------------------------------------------------

    def descriptor_namespace(self, name: str, descriptor: Any, equalizer: Any | None) -> Path:
        identity = {
            "format": CACHE_FORMAT,
            "version": software_version(),
            "descriptor": estimator_identity(descriptor),
            "equalizer": estimator_identity(equalizer),
        }
        return self._namespace(self.root / "descriptors" / f"{name}-{_key(identity)}", identity)

    def equalized_namespace(self, equalizer: Any) -> Path:
        identity = {"format": CACHE_FORMAT, "version": software_version(), "equalizer": estimator_identity(equalizer)}
        return self._namespace(self.root / "equalized" / _key(identity), identity)

    def _namespace(self, directory: Path, identity: dict[str, Any]) -> Path:
        manifest = directory / "params.json"
        if not manifest.exists():
            try:
                directory.mkdir(parents=True, exist_ok=True)
                self._atomic_write(manifest, json.dumps(identity, indent=2, sort_keys=True).encode())
            except OSError as exc:
                raise CacheError(f"cannot use the descriptor cache at {self.root}: {exc}") from None
        return directory

    # -- entries ------------------------------------------------------------------------------

    @staticmethod
    def _entry(namespace: Path, digest: str) -> Path:
        return namespace / digest[:2] / f"{digest}.npy"

    @staticmethod
    def _seal(namespace: Path, digest: str, body: bytes) -> bytes:
        """The trailer of an entry: what binds its bytes to its name."""
        seal = hashlib.sha256(f"{namespace.name}/{digest}\0".encode())
        seal.update(body)
        return _TRAILER_TAG + seal.hexdigest().encode()

    def load(self, namespace: Path, digest: str) -> np.ndarray | None:
        """The stored array, or ``None`` when absent or when it fails verification (then with a :class:`CacheWarning`)."""
        path = self._entry(namespace, digest)
        try:
            with open(path, "rb") as handle:
                data = handle.read()
        except FileNotFoundError:
            return None
        except OSError as exc:
            return self._reject(path, f"unreadable ({exc.strerror or exc})")
        body, trailer = data[:-_TRAILER_SIZE], data[-_TRAILER_SIZE:]
        if len(data) <= _TRAILER_SIZE or trailer != self._seal(namespace, digest, body):
            return self._reject(path, "its values do not match the hash stored with them (poisoned or damaged)")
        try:
            array = np.load(io.BytesIO(body), allow_pickle=False)
        except (ValueError, EOFError) as exc:
            return self._reject(path, f"not an array ({exc})")
        if not isinstance(array, np.ndarray) or array.dtype != np.float64 or not np.isfinite(array).all():
            return self._reject(path, "not a finite float64 array")
        return array

    @staticmethod
    def _reject(path: Path, why: str) -> None:
        warnings.warn(CacheWarning(f"descriptor cache entry {path}: {why}; recomputed"), stacklevel=3)
        return None

    def store(self, namespace: Path, digest: str, array: np.ndarray) -> None:
        path = self._entry(namespace, digest)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            buffer = io.BytesIO()
            np.save(buffer, np.ascontiguousarray(array, dtype=np.float64), allow_pickle=False)
            body = buffer.getvalue()
            self._atomic_write(path, body + self._seal(namespace, digest, body))
        except OSError as exc:
            raise CacheError(f"cannot write to the descriptor cache at {self.root}: {exc}") from None

    @staticmethod
    def _atomic_write(path: Path, data: bytes) -> None:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as handle:
                handle.write(data)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
