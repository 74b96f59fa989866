"""Featurizing into a store: the same values in-process, on the local pool and on a Dask cluster; resuming after a death."""

from __future__ import annotations

import os
import signal
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from recognition.errors import WorkerError
from recognition.evaluate import describe_config_dataset
from recognition.featurize import featurize_dataset, make_featurizer
from recognition.pipeline import make_config
from recognition.store import FeatureStore, read_features
from tests.recognition.test_pipeline import write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("featurize") / "visual", "visual", 8, seed=3)


@pytest.fixture(scope="module")
def reference(dataset: Path, tmp_path_factory: pytest.TempPathFactory):  # -> recognition.store.Features
    """The store computed in this process, one cloud at a time."""
    root = tmp_path_factory.mktemp("reference") / "store"
    featurize_dataset(dataset, root, make_featurizer("touch-bridge-gfk", "source"), workers=1, batch_size=5)
    return read_features(root)


def test_the_store_holds_what_training_computes_from_the_clouds(dataset: Path, reference) -> None:
    X, labels = describe_config_dataset(make_config("touch-bridge-gfk"), dataset, "source", workers=1)
    assert reference.labels == labels and len(reference.paths) == 32
    assert reference.paths[0] == "box/000.pcd"
    np.testing.assert_array_equal(reference.X, X)
    assert reference.manifest["role"] == "source" and reference.manifest["descriptor"]["params"]["sensor"] == "camera"


def test_a_rerun_adds_nothing_and_a_new_cloud_only_itself(dataset: Path, reference, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "visual"
    shutil.copytree(dataset, copy)
    featurizer = make_featurizer("touch-bridge-gfk", "source")
    first = featurize_dataset(copy, tmp_path / "s", featurizer, workers=1, batch_size=8)
    assert (first.written, first.skipped, first.parts) == (32, 0, 4)
    again = featurize_dataset(copy, tmp_path / "s", featurizer, workers=1)
    assert (again.written, again.skipped, again.parts) == (0, 32, 0)
    shutil.copyfile(copy / "box" / "000.pcd", copy / "box" / "100.pcd")
    third = featurize_dataset(copy, tmp_path / "s", featurizer, workers=1)
    assert (third.written, third.skipped) == (1, 32)
    features = read_features(tmp_path / "s")
    np.testing.assert_array_equal(features.X[features.paths.index("box/100.pcd")], features.X[0])


def test_local_processes_give_the_same_values_bit_for_bit(dataset: Path, reference, tmp_path: Path) -> None:
    featurize_dataset(dataset, tmp_path / "s", make_featurizer("touch-bridge-gfk", "source"), workers=2, batch_size=3)
    local = read_features(tmp_path / "s")
    assert local.paths == reference.paths and local.digests == reference.digests
    np.testing.assert_array_equal(local.X, reference.X)


def test_a_cloud_that_cannot_be_described_is_reported_and_the_others_stored(dataset: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "visual"
    shutil.copytree(dataset, copy)
    (copy / "plate" / "003.pcd").write_text("not a cloud\n")
    report = featurize_dataset(copy, tmp_path / "s", make_featurizer("touch-bridge-gfk", "source"), workers=1)
    assert report.written == 31 and len(report.failed) == 1 and "plate/003.pcd" in report.failed[0]
    assert "plate/003.pcd" not in read_features(tmp_path / "s").paths


def test_a_local_worker_killed_mid_run_loses_no_finished_row_and_a_rerun_completes(
    dataset: Path, reference, tmp_path: Path
) -> None:
    featurizer = make_featurizer("touch-bridge-gfk", "source")
    parts: list[Path] = []
    with ProcessPoolExecutor(max_workers=2) as pool:

        def kill_a_worker(part: Path) -> None:
            parts.append(part)
            if len(parts) == 2:
                os.kill(next(iter(pool._processes)), signal.SIGKILL)

        with pytest.raises(WorkerError, match="died"):
            featurize_dataset(dataset, tmp_path / "s", featurizer, executor=pool, batch_size=1, on_part=kill_a_worker)
    kept = read_features(tmp_path / "s")
    assert 2 <= len(kept.paths) < 32
    for path, values in zip(kept.paths, kept.X, strict=True):  # what was finished is there, and exact
        np.testing.assert_array_equal(values, reference.X[reference.paths.index(path)])
    rerun = featurize_dataset(dataset, tmp_path / "s", featurizer, workers=1)
    assert rerun.skipped == len(kept.paths) and rerun.written == 32 - len(kept.paths)
    np.testing.assert_array_equal(read_features(tmp_path / "s").X, reference.X)


@pytest.fixture(scope="module")
def dask_client():  # -> distributed.Client
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None, silence_logs=50
    )
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_a_dask_cluster_of_two_worker_processes_gives_the_same_values_bit_for_bit(
    dataset: Path, reference, tmp_path: Path, dask_client
) -> None:
    featurizer = make_featurizer("touch-bridge-gfk", "source")
    with dask_client.get_executor(pure=False) as executor:
        report = featurize_dataset(dataset, tmp_path / "s", featurizer, executor=executor, batch_size=2)
    assert report.written == 32 and report.parts == 16
    on_dask = read_features(tmp_path / "s")
    assert on_dask.paths == reference.paths and on_dask.digests == reference.digests
    np.testing.assert_array_equal(on_dask.X, reference.X)
    assert on_dask.manifest["descriptor"] == reference.manifest["descriptor"]


def test_a_dask_worker_killed_mid_run_is_replaced_and_the_store_completes(
    dataset: Path, reference, tmp_path: Path, dask_client
) -> None:
    featurizer = make_featurizer("touch-bridge-gfk", "source")
    killed: list[int] = []

    def kill_a_worker(part: Path) -> None:
        if not killed:
            pid = next(iter(dask_client.run(os.getpid).values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    with dask_client.get_executor(pure=False) as executor:
        report = featurize_dataset(dataset, tmp_path / "s", featurizer, executor=executor, batch_size=1, on_part=kill_a_worker)
    assert killed and report.written == 32 and not report.failed
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)  # the worker really died
    store = read_features(tmp_path / "s")
    np.testing.assert_array_equal(store.X, reference.X)
    assert len(FeatureStore(tmp_path / "s").parts()) == 32


def test_compute_descriptors_takes_the_cluster_as_it_takes_the_local_pool(dataset: Path, reference, dask_client) -> None:
    from recognition.evaluate import load_dataset_clouds
    from recognition.features import compute_descriptors

    clouds, _, paths = load_dataset_clouds(dataset)
    featurizer = make_featurizer("touch-bridge-gfk", "source")
    with dask_client.get_executor(pure=False) as executor:
        on_dask = compute_descriptors(clouds, {featurizer.name: featurizer.descriptor}, None, executor=executor, names=paths,
                                      geometries=[None] * len(clouds))[featurizer.name]
    np.testing.assert_array_equal(on_dask, reference.X)


def test_vtac_featurize_on_the_scheduler_of_a_running_cluster(
    dataset: Path, reference, tmp_path: Path, dask_client, capsys: pytest.CaptureFixture[str]
) -> None:
    from vtac.cli import main

    address = dask_client.scheduler.address
    on_cluster = ["--scheduler", address, "--batch-size", "4", "--quiet"]
    assert main(["featurize", str(dataset), "-o", str(tmp_path / "s"), *on_cluster]) == 0
    assert "32 of 32 clouds (32 added now" in capsys.readouterr().out
    np.testing.assert_array_equal(read_features(tmp_path / "s").X, reference.X)
    assert main(["featurize", str(dataset), "-o", str(tmp_path / "s"), "--scheduler", address, "--workers", "2"]) == 2
    assert "--workers sets local processes" in capsys.readouterr().err
