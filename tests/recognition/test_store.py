"""Feature stores: the Parquet layout, atomic parts, sorted streaming reads, version refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recognition.errors import StoreError, StoreVersionError
from recognition.store import FeatureStore, StoreRows, make_manifest, read_features


def _manifest(dim: int = 3) -> dict:
    return make_manifest(
        pipeline="touch-bridge-gfk", role="source", config={"descriptor": "touch-shape"},
        descriptor={"class": "x.Y", "params": {"cell": 0.002}}, equalizer=None, dim=dim, dataset="/data",
    )


def _rows(names: list[str], seed: int, dim: int = 3) -> StoreRows:
    values = np.random.default_rng(seed).normal(size=(len(names), dim))
    return StoreRows(names, [n.split("/")[0] for n in names], [f"h-{n}" for n in names], values)


def test_rows_come_back_exactly_sorted_by_path_whatever_the_order_of_the_parts(tmp_path: Path) -> None:
    store = FeatureStore(tmp_path / "s")
    manifest = _manifest()
    store.create(manifest)
    late, early = _rows(["b/1.pcd", "b/0.pcd"], 1), _rows(["a/0.pcd"], 2)
    store.write_part(late, manifest)
    store.write_part(early, manifest)
    features = read_features(tmp_path / "s")
    assert features.paths == ["a/0.pcd", "b/0.pcd", "b/1.pcd"]
    assert features.labels == ["a", "b", "b"] and features.digests == ["h-a/0.pcd", "h-b/0.pcd", "h-b/1.pcd"]
    np.testing.assert_array_equal(features.X, np.vstack([early.values, late.values[1], late.values[0]]))
    assert store.keys() == {"a/0.pcd": "h-a/0.pcd", "b/0.pcd": "h-b/0.pcd", "b/1.pcd": "h-b/1.pcd"}


def test_a_part_has_the_documented_columns(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    store = FeatureStore(tmp_path)
    manifest = _manifest()
    store.create(manifest)
    table = pq.read_table(store.write_part(_rows(["a/0.pcd"], 0), manifest))
    assert table.column_names == ["path", "label", "content_sha256", "descriptor", "params", "values"]
    assert table.column("descriptor").to_pylist() == ["touch-shape"]
    assert json.loads(table.column("params")[0].as_py()) == {"cell": 0.002}
    values_type = table.schema.field("values").type
    assert values_type.list_size == 3 and str(values_type.value_type) == "double"


def test_leftovers_of_an_interrupted_write_are_not_rows(tmp_path: Path) -> None:
    store = FeatureStore(tmp_path)
    manifest = _manifest()
    store.create(manifest)
    store.write_part(_rows(["a/0.pcd"], 0), manifest)
    (tmp_path / ".tmp-0badc0de-part-000001-0badc0de.parquet").write_bytes(b"PAR1 half a file")
    assert read_features(tmp_path).paths == ["a/0.pcd"]


def test_a_store_of_another_descriptor_version_is_refused_naming_both(tmp_path: Path) -> None:
    store = FeatureStore(tmp_path)
    manifest = {**_manifest(), "descriptor_version": "0.0.1"}
    store.create(manifest)
    with pytest.raises(StoreVersionError, match=r"descriptor version 0\.0\.1, this is descriptor version \S+"):
        read_features(tmp_path)


def test_a_part_copied_from_a_store_of_another_version_is_refused(tmp_path: Path) -> None:
    old, new = FeatureStore(tmp_path / "old"), FeatureStore(tmp_path / "new")
    old_manifest = {**_manifest(), "descriptor_version": "0.0.1"}
    old.create(old_manifest)
    part = old.write_part(_rows(["a/0.pcd"], 0), old_manifest)
    new.create(_manifest())
    part.rename(tmp_path / "new" / part.name)
    with pytest.raises(StoreVersionError, match="0.0.1"):
        read_features(tmp_path / "new")


def test_one_path_twice_is_kept_once_when_equal_and_refused_when_not(tmp_path: Path) -> None:
    store = FeatureStore(tmp_path)
    manifest = _manifest()
    store.create(manifest)
    rows = _rows(["a/0.pcd"], 0)
    store.write_part(rows, manifest)
    store.write_part(rows, manifest)
    assert read_features(tmp_path).paths == ["a/0.pcd"]
    store.write_part(_rows(["a/0.pcd"], 5), manifest)
    with pytest.raises(StoreError, match="appears twice with different values"):
        read_features(tmp_path)


def test_not_a_store(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="not a feature store"):
        read_features(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match="unreadable store manifest"):
        read_features(tmp_path)
