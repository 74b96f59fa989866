"""PCD and PLY files checked against their own headers before any of their points is trusted.

open3d reads what a header promises whether or not the body holds it: a PCD that declares 1000
points and holds 100 comes back as 1000 points of uninitialised memory (coordinates up to 1e281,
different on every read); a binary PLY cut to 300 bytes comes back as all its points. So the header
is parsed here and the body measured against it:

- binary bodies must hold exactly the bytes the header's point count and field sizes give (PCL and
  open3d write exactly that); ``binary_compressed`` PCD must hold the compressed size it records and
  decompress to the size the header gives;
- ASCII bodies are parsed here, one line per point with one token per field, and must hold exactly
  the declared number of points, the last line ended (a file cut inside a number is refused).

Every mismatch is a :class:`~recognition.errors.CloudError` naming the file, what the header
declares and what the body holds. Binary bodies are then decoded by open3d, and the number of
points it returns must be the declared one.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from recognition.errors import CloudError

_HEADER_LIMIT = 64 * 1024  # a header longer than this is not a header (both formats need a few hundred bytes)
_PCD_TYPES = {("F", 4), ("F", 8), ("I", 1), ("I", 2), ("I", 4), ("I", 8), ("U", 1), ("U", 2), ("U", 4), ("U", 8)}
_PLY_SIZES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
    "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
}
_PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")


def _head(path: Path) -> bytes:
    with open(path, "rb") as handle:
        return handle.read(_HEADER_LIMIT)


def _count(path: Path, key: str, text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise CloudError(f"{path}: header {key} is not an integer: {text!r}") from None
    if value < 0:
        raise CloudError(f"{path}: header {key} is negative: {value}")
    return value


def _ascii_rows(path: Path, body: bytes, n_rows: int, parse_row: Callable[[list[str], int], Any], what: str) -> list[Any]:
    """Apply ``parse_row(tokens, line_number)`` to the body's non-empty lines, which must number exactly ``n_rows``."""
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise CloudError(f"{path}: the ASCII body holds non-ASCII bytes") from None
    if text.strip() and not text.endswith(("\n", "\r")):  # every writer ends its last row: the file was cut
        raise CloudError(f"{path}: the ASCII body ends inside a line (the file is cut)")
    rows: list[Any] = []
    for line_number, line in enumerate(text.splitlines(), 1):
        tokens = line.split()
        if not tokens:
            continue
        if len(rows) == n_rows:
            raise CloudError(f"{path}: the header declares {n_rows} {what}, the body holds more (line {line_number} of the body)")
        rows.append(parse_row(tokens, line_number))
    if len(rows) != n_rows:
        raise CloudError(f"{path}: the header declares {n_rows} {what}, the body holds {len(rows)}")
    return rows


def _floats(path: Path, tokens: list[str], line_number: int) -> list[float]:
    try:
        return [float(v) for v in tokens]
    except ValueError:
        raise CloudError(f"{path}: line {line_number} of the body is not numbers: {' '.join(tokens)[:80]!r}") from None


def _read_open3d(path: Path, declared: int) -> np.ndarray:
    import open3d as o3d  # most of a second to import: only for the binary bodies it reads

    cloud = o3d.io.read_point_cloud(path, format="auto", remove_nan_points=False, remove_infinite_points=False)
    points = np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)
    if len(points) != declared:
        raise CloudError(f"{path}: the header declares {declared} points, the body decodes to {len(points)}")
    return points


# ---------------------------------------------------------------------------------------------------- PCD


@dataclass(frozen=True)
class PcdHeader:
    fields: tuple[str, ...]
    sizes: tuple[int, ...]
    counts: tuple[int, ...]
    points: int
    data: str  # ascii | binary | binary_compressed
    header_bytes: int

    @property
    def point_bytes(self) -> int:
        return sum(s * c for s, c in zip(self.sizes, self.counts, strict=True))

    def column(self, field: str) -> int:
        """Index of ``field``'s first value among the tokens of an ASCII row."""
        index = self.fields.index(field)
        return sum(self.counts[:index])


def parse_pcd_header(path: Path, head: bytes) -> PcdHeader:
    entries: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = head.find(b"\n", offset)
        if end < 0:
            raise CloudError(f"{path}: not a PCD file (no DATA line in its first {len(head)} bytes)")
        line = head[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        entries[key.upper()] = values
        if key.upper() == "DATA":
            break
    fields = tuple(entries.get("FIELDS", ()))
    if not {"x", "y", "z"} <= set(fields):
        raise CloudError(f"{path}: not a PCD file with x y z fields")
    sizes = [_count(path, "SIZE", v) for v in entries.get("SIZE", ())]
    types = [t.upper() for t in entries.get("TYPE", ())]
    counts = [_count(path, "COUNT", v) for v in entries.get("COUNT", ["1"] * len(fields))]
    if not len(sizes) == len(types) == len(counts) == len(fields):
        raise CloudError(
            f"{path}: PCD header has {len(fields)} FIELDS but {len(sizes)} SIZE, {len(types)} TYPE, {len(counts)} COUNT"
        )
    for field, size, kind, count in zip(fields, sizes, types, counts, strict=True):
        if (kind, size) not in _PCD_TYPES or count < 1:
            raise CloudError(f"{path}: PCD field {field} has TYPE {kind} SIZE {size} COUNT {count}, not a valid field")
    width = _count(path, "WIDTH", entries["WIDTH"][0]) if entries.get("WIDTH") else None
    height = _count(path, "HEIGHT", entries["HEIGHT"][0]) if entries.get("HEIGHT") else None
    if entries.get("POINTS"):
        points = _count(path, "POINTS", entries["POINTS"][0])
    elif width is not None and height is not None:
        points = width * height
    else:
        raise CloudError(f"{path}: PCD header declares neither POINTS nor WIDTH and HEIGHT")
    if width is not None and height is not None and width * height != points:
        raise CloudError(f"{path}: PCD header WIDTH x HEIGHT = {width} x {height} = {width * height}, but POINTS {points}")
    data = (entries["DATA"] or [""])[0].lower()
    if data not in ("ascii", "binary", "binary_compressed"):
        raise CloudError(f"{path}: PCD DATA {data!r} is not ascii, binary or binary_compressed")
    return PcdHeader(tuple(fields), tuple(sizes), tuple(counts), points, data, offset)


def read_pcd(path: Path) -> np.ndarray:
    """Points ``(N, 3)`` of a PCD file whose body matches its header (non-finite values kept)."""
    header = parse_pcd_header(path, _head(path))
    if header.data == "ascii":
        with open(path, "rb") as handle:
            handle.seek(header.header_bytes)
            body = handle.read()
        n_tokens = sum(header.counts)
        columns = [header.column(axis) for axis in ("x", "y", "z")]

        def row(tokens: list[str], line_number: int) -> list[float]:
            if len(tokens) != n_tokens:
                raise CloudError(
                    f"{path}: line {line_number} of the body holds {len(tokens)} value(s), the fields need {n_tokens}"
                )
            return _floats(path, [tokens[c] for c in columns], line_number)

        rows = _ascii_rows(path, body, header.points, row, "points")
        return np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    body_bytes = os.path.getsize(path) - header.header_bytes
    if header.data == "binary":
        expected = header.points * header.point_bytes
        if body_bytes != expected:
            raise CloudError(
                f"{path}: the header declares {header.points} points of {header.point_bytes} bytes ({expected} bytes), "
                f"the binary body holds {body_bytes} bytes"
            )
    else:
        with open(path, "rb") as handle:
            handle.seek(header.header_bytes)
            sizes = handle.read(8)
        if len(sizes) < 8:
            raise CloudError(f"{path}: the compressed body is cut before its sizes ({body_bytes} bytes)")
        compressed, uncompressed = struct.unpack("<II", sizes)
        if uncompressed != header.points * header.point_bytes:
            raise CloudError(
                f"{path}: the header declares {header.points} points ({header.points * header.point_bytes} bytes), "
                f"the compressed body decompresses to {uncompressed} bytes"
            )
        if body_bytes != 8 + compressed:
            raise CloudError(f"{path}: the compressed body records {compressed} bytes of data, the file holds {body_bytes - 8}")
    return _read_open3d(path, header.points)


# ---------------------------------------------------------------------------------------------------- PLY


@dataclass(frozen=True)
class PlyElement:
    name: str
    count: int
    properties: tuple[tuple[str, ...], ...]  # ("float", "x") or ("list", count type, item type, name)

    @property
    def fixed_bytes(self) -> int | None:
        """Bytes per binary entry, or None when a list property makes it vary."""
        if any(p[0] == "list" for p in self.properties):
            return None
        return sum(_PLY_SIZES[p[0]] for p in self.properties)


@dataclass(frozen=True)
class PlyHeader:
    format: str
    elements: tuple[PlyElement, ...]
    header_bytes: int

    @property
    def vertex(self) -> PlyElement:
        return next(e for e in self.elements if e.name == "vertex")


def parse_ply_header(path: Path, head: bytes) -> PlyHeader:
    if not head.startswith(b"ply"):
        raise CloudError(f"{path}: not a PLY file (missing 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise CloudError(f"{path}: not a PLY file (no end_header in its first {len(head)} bytes)")
    newline = head.find(b"\n", end)
    if newline < 0:
        raise CloudError(f"{path}: PLY header ends without a newline after end_header")
    lines = head[:end].decode("ascii", errors="replace").splitlines()[1:]
    fmt = None
    elements: list[PlyElement] = []
    for line in lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            elements.append(PlyElement(words[1], _count(path, f"element {words[1]}", words[2]), ()))
        elif words[0] == "property" and elements:
            valid = (len(words) == 3 and words[1] in _PLY_SIZES) or (
                len(words) == 5 and words[1] == "list" and words[2] in _PLY_SIZES and words[3] in _PLY_SIZES
            )
            if not valid:
                raise CloudError(f"{path}: PLY header line {line.strip()!r} is not a valid property")
            last = elements[-1]
            elements[-1] = PlyElement(last.name, last.count, (*last.properties, tuple(words[1:])))
        else:
            raise CloudError(f"{path}: PLY header line {line.strip()!r} is not valid")
    if fmt not in _PLY_FORMATS:
        raise CloudError(f"{path}: PLY format {fmt!r} is not one of {', '.join(_PLY_FORMATS)}")
    vertex = [e for e in elements if e.name == "vertex"]
    if not vertex:
        raise CloudError(f"{path}: PLY file without a vertex element")
    names = [p[-1] for p in vertex[0].properties]
    if not {"x", "y", "z"} <= set(names) or any(p[0] == "list" for p in vertex[0].properties if p[-1] in "xyz"):
        raise CloudError(f"{path}: PLY vertex element without scalar x y z properties")
    return PlyHeader(fmt, tuple(elements), newline + 1)


def read_ply(path: Path) -> np.ndarray:
    """Points ``(N, 3)`` of a PLY file whose body matches its header (non-finite values kept)."""
    header = parse_ply_header(path, _head(path))
    vertex = header.vertex
    if header.format == "ascii":
        with open(path, "rb") as handle:
            handle.seek(header.header_bytes)
            body = handle.read()
        total = sum(e.count for e in header.elements)
        skip = sum(e.count for e in header.elements[: header.elements.index(vertex)])
        names = [p[-1] for p in vertex.properties]
        columns = [names.index(axis) for axis in ("x", "y", "z")]
        if vertex.fixed_bytes is None:  # a list property makes the columns of x y z vary; rare enough to refuse plainly
            raise CloudError(f"{path}: ASCII PLY vertices with list properties are not supported")
        entry = iter(range(total))

        def row(tokens: list[str], line_number: int) -> list[float] | None:
            index = next(entry)
            if not skip <= index < skip + vertex.count:
                return None
            if len(tokens) != len(names):
                raise CloudError(
                    f"{path}: line {line_number} of the body holds {len(tokens)} value(s), the vertex needs {len(names)}"
                )
            return _floats(path, [tokens[c] for c in columns], line_number)

        rows = [r for r in _ascii_rows(path, body, total, row, "element entries") if r is not None]
        return np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    body_bytes = os.path.getsize(path) - header.header_bytes
    fixed_part = 0
    for element in header.elements:
        size = element.fixed_bytes
        if size is None:
            break  # entries of varying size (faces): what follows can only be bounded from below
        fixed_part += element.count * size
    else:
        if body_bytes != fixed_part:
            raise CloudError(
                f"{path}: the header declares {vertex.count} vertices ({fixed_part} bytes in all), "
                f"the binary body holds {body_bytes} bytes"
            )
    if body_bytes < fixed_part:
        raise CloudError(f"{path}: the header declares {vertex.count} vertices, the binary body is cut ({body_bytes} bytes)")
    return _read_open3d(path, vertex.count)
