"""The demo end to end on a small catalogue, and its command-line checks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from exploration.demo import (
    Demo,
    DemoSettings,
    describe_clouds,
    grid_vertices,
    model_configs,
    random_pose,
    resolve_objects,
    role_descriptors,
)
from exploration.errors import ConfigError
from recognition.clouds import list_dataset


def test_resolve_objects() -> None:
    assert resolve_objects("mouse", 0) == ("mouse",)
    assert len(resolve_objects("all", 0)) == 15
    assert resolve_objects("random", 3) == resolve_objects("random", 3)
    assert {resolve_objects("random", s)[0] for s in range(20)} != {resolve_objects("random", 0)[0]}
    with pytest.raises(ConfigError, match="unknown object"):
        resolve_objects("teapot", 0)


def test_random_pose_is_on_the_table_in_reach() -> None:
    poses = np.array([random_pose((0, k)) for k in range(50)])
    assert poses[:, 0].min() >= 0.5 and poses[:, 0].max() <= 0.6
    assert np.abs(poses[:, 1]).max() <= 0.05
    assert len({tuple(p) for p in poses}) == 50


def test_defaults_follow_the_seed_and_quick_does_less(tmp_path: Path) -> None:
    full = DemoSettings.defaults(("mouse",), tmp_path, workers=2)
    quick = DemoSettings.defaults(("mouse",), tmp_path, quick=True, workers=2)
    assert (full.views, full.poses, full.step, full.dimension) == (40, 2, 0.01, 27)  # the seed's dataset, grid and GFK d
    assert full.touches * 15 > full.dimension  # GFK needs more target clouds than its dimension
    assert quick.views < full.views and quick.touches * 15 > quick.dimension and quick.step > full.step
    assert full.cache is not None and full.workers == 2


def test_the_models_share_clue_and_describe_each_modality_in_its_frame() -> None:
    configs = model_configs(27)
    assert list(configs) == ["tl-cmr-plus", "cmr", "tl-cmr"]
    assert configs["tl-cmr-plus"].type == "tl-cmr-plus" and configs["tl-cmr"].transfer_params["n_components"] == 27
    source, equalizer = role_descriptors(configs, "source")
    target, _ = role_descriptors(configs, "target")
    assert set(source) == set(target) == {"clue", "modal-clue"}
    assert source["modal-clue"].sensor == "camera" and target["modal-clue"].sensor == "skin"
    assert source["clue"].get_params() == target["clue"].get_params()
    assert equalizer is not None


def _plate(seed: int) -> np.ndarray:
    """A 6 x 3 cm plate 4 mm thick seen from above, tilted as in a camera frame, metres."""
    rng = np.random.default_rng(seed)
    top = np.column_stack([rng.uniform(-0.03, 0.03, 600), rng.uniform(-0.015, 0.015, 600), np.full(600, 0.004)])
    tilt = np.deg2rad(30)
    rotation = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    return top @ rotation.T + np.array([0.0, 0.0, 0.6])


def test_describe_clouds_fills_and_reads_the_descriptor_cache(tmp_path: Path) -> None:
    clouds = [_plate(1), _plate(2)]
    fresh = describe_clouds(clouds, "source")
    assert fresh["clue"].shape == (2, 640) and fresh["modal-clue"].shape == (2, 642)
    # the footprint extents (length, width in metres) close the modal descriptor: the plate's 6 x 3 cm, grown a
    # few millimetres by the equalization's upsampling at the edges
    extents = fresh["modal-clue"][:, -2:]
    assert np.all((extents[:, 0] > 0.058) & (extents[:, 0] < 0.07) & (extents[:, 1] > 0.028) & (extents[:, 1] < 0.042))
    cached = describe_clouds(clouds, "source", cache=tmp_path)
    assert any((tmp_path / "equalized").rglob("*.npy")) and any((tmp_path / "descriptors").rglob("*.npy"))
    again = describe_clouds(clouds, "source", cache=tmp_path)
    for name in fresh:
        assert np.allclose(cached[name], fresh[name]) and np.array_equal(again[name], cached[name])
    # a tactile cloud is described in the base frame: another modal descriptor than the camera's
    assert not np.allclose(describe_clouds(clouds, "target")["modal-clue"], fresh["modal-clue"])


def test_grid_vertices_orders_sessions_by_their_size() -> None:
    assert grid_vertices("mat", 0.0, 0.03) > grid_vertices("tweezers", 0.0, 0.03) > grid_vertices("hairpin", 0.0, 0.03)
    assert grid_vertices("ruler", 0.0, 0.01) > 2 * grid_vertices("ruler", 0.0, 0.02)
    assert grid_vertices("ruler", np.pi / 4, 0.02) > grid_vertices("ruler", 0.0, 0.02)  # a diagonal box is bigger


@pytest.mark.slow
def test_demo_on_three_objects(tmp_path: Path) -> None:
    catalog = ("allen_key", "small_tape", "ruler")
    settings = DemoSettings(
        objects=("small_tape",),
        output=tmp_path / "demo",
        seed=1,
        views=4,
        poses=2,
        touches=2,
        step=0.03,
        training_step=0.03,
        workers=2,
        cv_folds=2,
        catalog=catalog,
        dimension=4,
    )
    steps: list[tuple[str, int, int]] = []
    result = Demo(settings, step=lambda d, done, total: steps.append((d, done, total))).run()

    visual = list_dataset(tmp_path / "demo" / "visual")
    assert sorted({label for label, _ in visual}) == sorted(catalog) and len(visual) == 12
    tactile = list_dataset(tmp_path / "demo" / "tactile")
    assert len(tactile) == 6 and sorted({label for label, _ in tactile}) == sorted(catalog)
    assert {d for d, _, _ in steps} >= {"camera: visual dataset", "arm + skin: unlabelled touches", "training"}
    assert all(done <= total for _, done, total in steps)
    # every job of the shared pool is counted once: each step reaches its total exactly
    assert max(done for d, done, _ in steps if d == "camera: visual dataset") == 3
    assert max(done for d, done, _ in steps if d == "arm + skin: unlabelled touches") == 6

    [live] = result.live
    assert live.truth == "small_tape" and len(live.cloud) > 0
    assert set(live.predictions) == {"tl-cmr-plus", "cmr", "tl-cmr"}
    for prediction in live.predictions.values():
        assert prediction["label"] in catalog
        assert prediction["score"] == max(prediction["scores"].values())
    # the live cloud lies on the object's top (12 mm roll) above the table, in the base frame
    assert 0.0 < live.cloud[:, 2].min() and live.cloud[:, 2].max() < 0.02

    # the descriptors computed in the worker processes are the ones the saved models hold and recompute
    from recognition.model_io import load_model

    plus = load_model(tmp_path / "demo" / "models" / "tl-cmr-plus.npz")
    assert plus.config.type == "tl-cmr-plus" and plus.X_source.shape == (12, 642) and plus.X_target.shape == (6, 642)
    from recognition.improved import as_modal

    again = as_modal(plus).predict([live.cloud])
    assert again.labels[0] == live.predictions["tl-cmr-plus"]["label"]
    assert np.isclose(max(again.scores[0]), live.predictions["tl-cmr-plus"]["score"])
    cmr = load_model(tmp_path / "demo" / "models" / "cmr.npz")
    assert cmr.predict([live.cloud]).labels[0] == live.predictions["cmr"]["label"]

    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["n_visual"] == 12 and summary["n_tactile"] == 6
    cells = summary["table"]["results"]
    assert {(c["transfer"], c["classifier"]) for c in cells} >= {("none", "5nn"), ("gfk", "svm-rbf"), ("gfk", "3nn")}
    assert all(0.0 <= c["accuracy"] <= 1.0 for c in cells)
    [plus_cell] = summary["plus"]["results"]
    assert plus_cell["pipeline"] == "tl-cmr-plus" and plus_cell["n_scored"] == 6
    low, high = plus_cell["ci95"]
    assert low <= plus_cell["accuracy"] <= high
    seed_rows = [row for row in summary["comparison"] if row["seed"] is not None]
    assert [row["seed"] for row in seed_rows] == [0.773, 0.947, 0.893, 0.947, 0.987]
    assert seed_rows[3]["what"].startswith("tl-cmr-plus") and seed_rows[3]["ours"] == plus_cell["accuracy"]
    assert summary["live"][0]["tl-cmr-plus"]["label"] == live.predictions["tl-cmr-plus"]["label"]
    assert len(summary["training_sessions"]) == 6 and all(t["vertices"] > 0 for t in summary["training_sessions"])
    md = (tmp_path / "demo" / "summary.md").read_text()
    assert "77.3 %" in md and "small_tape" in md and "tl-cmr-plus" in md
    for png in ("overview.png", "visual-small_tape.png", "tactile-small_tape.png", "confusion-cmr.png", "confusion-tl-cmr.png",
                "confusion-tl-cmr-plus.png"):
        data = (tmp_path / "demo" / "figures" / png).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000
    for model in ("cmr", "tl-cmr", "tl-cmr-plus"):
        assert (tmp_path / "demo" / "models" / f"{model}.npz").is_file()
    assert (tmp_path / "demo" / "sessions" / "live" / "small_tape" / "session.mcap").is_file()


def _vtac(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "vtac", *args], capture_output=True, text=True, timeout=120)


def test_demo_refuses_a_non_empty_directory(tmp_path: Path) -> None:
    (tmp_path / "keep.txt").write_text("precious")
    result = _vtac("demo", "-o", str(tmp_path))
    assert result.returncode == 2 and "not empty" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert (tmp_path / "keep.txt").read_text() == "precious"


def test_demo_unknown_object(tmp_path: Path) -> None:
    result = _vtac("demo", "--object", "teapot", "-o", str(tmp_path / "d"))
    assert result.returncode == 2 and "unknown object" in result.stderr
    assert not (tmp_path / "d").exists()
