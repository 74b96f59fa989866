"""Fuzzing the cloud reader: damaged PCD, PLY, XYZ and NPY files give a CloudError (or OSError), never a traceback.

Each example writes a valid cloud file and damages it: cut it, append bytes, change the point count
its header declares, overwrite or flip bytes, or replace a header token. Reading must return a cloud
or raise :class:`~recognition.errors.CloudError`; and a file that no longer holds what its header
declares (cut, extended, count changed) must be refused, never read as a cloud. Overwritten body
bytes may legitimately read as other coordinates, so for them only the absence of a traceback is
checked.

``VTAC_FUZZ_EXAMPLES`` sets the examples per test (default 100, a few seconds);
``bench/fuzz_files.py`` runs 10,000.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from recognition.clouds import read_cloud, write_cloud
from recognition.errors import CloudError

EXAMPLES = int(os.environ.get("VTAC_FUZZ_EXAMPLES", "100"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# (suffix, encoding): what write_cloud writes, and the ASCII variants open3d writes.
FORMATS = [(".pcd", "binary"), (".pcd", "ascii"), (".pcd", "compressed"), (".ply", "binary"), (".ply", "ascii"),
           (".xyz", "text"), (".npy", "binary")]
HEADED = {".pcd", ".ply", ".npy"}  # formats whose header says how much data follows


def valid_file(directory: Path, suffix: str, encoding: str, points: np.ndarray) -> bytes:
    path = directory / f"valid{suffix}"
    if encoding in ("ascii", "compressed"):
        import open3d as o3d

        cloud = o3d.geometry.PointCloud()
        cloud.points = o3d.utility.Vector3dVector(points)
        assert o3d.io.write_point_cloud(str(path), cloud, write_ascii=encoding == "ascii", compressed=encoding == "compressed")
    else:
        write_cloud(path, points)
    return path.read_bytes()


def header_end(data: bytes, suffix: str) -> int:
    """Offset of the first body byte."""
    if suffix == ".pcd":
        start = data.index(b"\nDATA ")
        return data.index(b"\n", start + 1) + 1
    if suffix == ".ply":
        return data.index(b"end_header\n") + len(b"end_header\n")
    if suffix == ".npy":
        return 10 + int.from_bytes(data[8:10], "little")  # format 1.0: magic, version, uint16 header length
    return 0


def declared_count_changed(data: bytes, suffix: str, delta: int) -> bytes | None:
    """The file with its declared point count changed by ``delta`` (None when it has no count to change)."""
    if suffix == ".pcd":
        match = re.search(rb"POINTS (\d+)", data)
        width = re.search(rb"WIDTH (\d+)", data)
        assert match and width
        n = int(match.group(1)) + delta
        data = data[: width.start()] + b"WIDTH %d" % n + data[width.end():]
        match = re.search(rb"POINTS (\d+)", data)
        assert match
        return data[: match.start()] + b"POINTS %d" % n + data[match.end():]
    if suffix == ".ply":
        match = re.search(rb"element vertex (\d+)", data)
        assert match
        return data[: match.start()] + b"element vertex %d" % (int(match.group(1)) + delta) + data[match.end():]
    if suffix == ".npy":
        end = header_end(data, suffix)
        header = data[10:end]
        match = re.search(rb"'shape': \((\d+), 3\)", header)
        assert match
        text = (header[: match.start()] + b"'shape': (%d, 3)" % (int(match.group(1)) + delta) + header[match.end():]).rstrip()
        if len(text) + 1 > len(header):
            return None
        return data[:10] + text + b" " * (len(header) - len(text) - 1) + b"\n" + data[end:]
    return None


def read_outcome(directory: Path, suffix: str, data: bytes) -> np.ndarray | CloudError:
    path = directory / f"damaged{suffix}"
    path.write_bytes(data)
    try:
        return read_cloud(path).points
    except CloudError as exc:
        assert str(path) in str(exc), f"the error does not name the file: {exc}"
        return exc


def cloud_points(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.05, 0.05, (n, 3)) + [0.5, 0.0, 0.02]


damage = st.one_of(
    st.tuples(st.just("cut"), st.floats(0.0, 1.0, exclude_max=True)),
    st.tuples(st.just("append"), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("count"), st.integers(-50, 50).filter(lambda d: d != 0)),
    st.tuples(st.just("overwrite"), st.floats(0.0, 1.0, exclude_max=True), st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("flip"), st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 7)),
    st.tuples(st.just("header"), st.integers(0, 40), st.sampled_from(
        [b"", b"0", b"-1", b"99999999999", b"nan", b"x", b"F", b"binary", b"ascii", b"binary_compressed", b"\xff",
         b"double", b"list uchar int", b"element face 3", b"\n"]
    )),
)


@FUZZ
@given(fmt=st.sampled_from(FORMATS), seed=st.integers(0, 2**16), n=st.integers(4, 300), how=damage)
def test_damaged_cloud_files_are_refused_or_read_never_crash(fmt: tuple[str, str], seed: int, n: int, how: tuple) -> None:
    suffix, encoding = fmt
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        data = valid_file(directory, suffix, encoding, cloud_points(seed, n))
        body = header_end(data, suffix)
        kind = how[0]
        must_refuse = False
        if kind == "cut":
            at = int(how[1] * len(data))
            damaged = data[:at]
            # a headed file cut anywhere no longer holds what it declares (an ASCII one cut after whitespace only: the same)
            must_refuse = suffix in HEADED and data[at:].strip() != b""
        elif kind == "append":
            damaged = data + how[1]
            must_refuse = suffix in HEADED and (encoding != "ascii" or how[1].strip() != b"")
        elif kind == "count":
            changed = declared_count_changed(data, suffix, how[1])
            if changed is None:
                return
            damaged = changed
            must_refuse = True
        elif kind == "overwrite":
            at = int(how[1] * len(data))
            damaged = data[:at] + how[2] + data[at + len(how[2]):]
        elif kind == "flip":
            at = int(how[1] * len(data))
            damaged = data[:at] + bytes([data[at] ^ (1 << how[2])]) + data[at + 1:]
        else:
            tokens = [m.span() for m in re.finditer(rb"\S+", data[:body])]
            if not tokens:
                return
            start, end = tokens[how[1] % len(tokens)]
            damaged = data[:start] + how[2] + data[end:]
        outcome = read_outcome(directory, suffix, damaged)
        event(f"{kind}: {'refused' if isinstance(outcome, CloudError) else 'read'}")
        if must_refuse:
            assert isinstance(outcome, CloudError), f"{kind} {suffix} {encoding}: damaged, yet read as {len(outcome)} points"
        if isinstance(outcome, np.ndarray):
            assert outcome.ndim == 2 and outcome.shape[1] == 3 and len(outcome) > 0
            assert np.isfinite(outcome).all()


@FUZZ
@given(suffix=st.sampled_from([".pcd", ".ply", ".xyz", ".npy"]), prefix=st.sampled_from(
    [b"", b"# .PCD v0.7\nFIELDS x y z\n", b"ply\nformat ascii 1.0\nelement vertex 3\n", b"\x93NUMPY\x01\x00", b"0 0 0\n"]
), noise=st.binary(max_size=512))
def test_arbitrary_bytes_never_crash_the_reader(suffix: str, prefix: bytes, noise: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        outcome = read_outcome(Path(tmp), suffix, prefix + noise)
        if isinstance(outcome, np.ndarray):
            assert outcome.shape[1] == 3 and np.isfinite(outcome).all()


@pytest.mark.parametrize("fmt", FORMATS, ids=["-".join(f) for f in FORMATS])
def test_the_valid_files_read_back(tmp_path: Path, fmt: tuple[str, str]) -> None:
    suffix, encoding = fmt
    points = cloud_points(0, 50)
    outcome = read_outcome(tmp_path, suffix, valid_file(tmp_path, suffix, encoding, points))
    assert isinstance(outcome, np.ndarray)
    np.testing.assert_allclose(outcome, points, atol=1e-6)
