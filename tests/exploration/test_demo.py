"""The demo end to end on a small catalogue, and its command-line checks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from exploration.errors import ConfigError
from exploration.sessiondir import read_recorded_session
from recognition.clouds import list_dataset
from recognition.geometry import CloudGeometry, read_geometry
from recognition.shape import SHAPE_DIM
from vtac.app.demo import Demo
from vtac.app.demo_jobs import describe_clouds, grid_vertices, live_cell_geometry, model_configs, role_descriptors
from vtac.app.demo_types import MODELS, PRIMARY_MODEL, DemoSettings, random_pose, resolve_objects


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


def test_touch_bridge_is_the_primary_model_beside_the_three_others() -> None:
    assert MODELS == ("touch-bridge-gfk", "tl-cmr-plus", "cmr", "tl-cmr") and PRIMARY_MODEL == "touch-bridge-gfk"


def test_touch_bridge_is_adapted_to_the_live_grid_and_skin() -> None:
    from recognition.pipeline import pipeline_entry

    configs = model_configs(27, 0.02)
    assert list(configs) == list(MODELS)
    bridge = configs["touch-bridge-gfk"]
    assert bridge.type == "touch-bridge-gfk" and bridge.descriptor == "touch-shape" and not bridge.equalize
    # a GFK fitted with the unlabelled touches' features, d = 10 whatever the one live geometry it is adapted to
    assert pipeline_entry(bridge.type).uses_target and bridge.transfer == "gfk" and bridge.transfer_params == {"n_components": 10}
    # the live sessions' grid, not the unlabelled touches' coarser one, and the skin the live session reports
    live = live_cell_geometry(0.02)
    assert live.sensor == "skin" and live.grid_step == pytest.approx(0.02) and live.skin is not None
    assert bridge.descriptor_params["grid_step"] == pytest.approx(0.02)
    assert (bridge.descriptor_params["pitch"], bridge.descriptor_params["rows"], bridge.descriptor_params["cols"]) == (
        live.skin.pitch, live.skin.rows, live.skin.cols)
    # the live session's contact threshold and press policy: the virtual press stops as the live one does
    assert live.press is not None and bridge.descriptor_params["beta"] == pytest.approx(live.skin.beta)
    assert (bridge.descriptor_params["total_force"], bridge.descriptor_params["module_force_max"],
            bridge.descriptor_params["extra_depth"]) == (live.press.total_force, live.press.module_force_max,
                                                         live.press.extra_depth)
    assert model_configs(27, 0.01)["touch-bridge-gfk"].descriptor_params["grid_step"] == pytest.approx(0.01)
    # adapting it again to coarser touches keeps the live grid
    coarse = CloudGeometry(sensor="skin", skin=live.skin, grid_step=0.03)
    assert pipeline_entry("touch-bridge-gfk").adapt(bridge, [coarse]).descriptor_params["grid_step"] == pytest.approx(0.02)


def test_the_models_share_clue_and_describe_each_modality_in_its_frame() -> None:
    configs = model_configs(27)
    assert configs["tl-cmr-plus"].type == "tl-cmr-plus" and configs["tl-cmr"].transfer_params["n_components"] == 27
    source = role_descriptors(configs, "source")
    target = role_descriptors(configs, "target")
    # two groups: touch-shape on the raw cloud with its geometry, then CLUE and modal-clue on one equalized cloud
    assert [set(g.descriptors) for g in source] == [set(g.descriptors) for g in target] == [
        {"touch-shape"}, {"clue", "modal-clue"}]
    (raw, equalized), (raw_target, equalized_target) = source, target
    assert raw.equalizer is None and raw.uses_geometry and raw_target.uses_geometry
    assert equalized.equalizer is not None and not equalized.uses_geometry
    assert raw.descriptors["touch-shape"].sensor == "camera" and raw_target.descriptors["touch-shape"].sensor == "skin"
    assert raw.descriptors["touch-shape"].grid_step == pytest.approx(0.01)
    assert equalized.descriptors["modal-clue"].sensor == "camera" and equalized_target.descriptors["modal-clue"].sensor == "skin"
    assert equalized.descriptors["clue"].get_params() == equalized_target.descriptors["clue"].get_params()


def test_models_equalizing_one_descriptor_two_ways_are_refused() -> None:
    from recognition.pipeline import make_config

    configs = {"a": make_config("cmr"), "b": make_config("cmr", equalize=False)}
    with pytest.raises(ConfigError, match="two ways"):
        role_descriptors(configs, "source")


_TILT = np.deg2rad(30)
# the table frame (z up) in the camera's frame: the camera 0.6 m away, looking down at the table at 30 degrees
_ROTATION = np.array([[1, 0, 0], [0, np.cos(_TILT), -np.sin(_TILT)], [0, np.sin(_TILT), np.cos(_TILT)]]) @ np.diag([1, -1, -1])
_SHIFT = np.array([0.0, 0.0, 0.6])


def _plate(seed: int) -> np.ndarray:
    """The top of a 6 x 3 cm plate 4 mm thick on the table, seen from above, in the camera's frame, metres."""
    rng = np.random.default_rng(seed)
    top = np.column_stack([rng.uniform(-0.03, 0.03, 600), rng.uniform(-0.015, 0.015, 600), np.full(600, 0.004)])
    return top @ _ROTATION.T + _SHIFT


def _plate_geometry(table_below: float = 0.0) -> CloudGeometry:
    """The camera geometry of :func:`_plate`: the table ``table_below`` m under the plate's bottom."""
    up = _ROTATION[:, 2]
    return CloudGeometry(sensor="camera", frame="camera", up=tuple(float(v) for v in up),  # type: ignore[arg-type]
                         table_offset=float(-_SHIFT @ up + table_below), sensor_position=(0.0, 0.0, 0.0))


def _files(root: Path) -> set[Path]:
    return set(root.rglob("*.npy")) if root.exists() else set()


def test_describe_clouds_describes_touch_shape_with_the_geometry_and_caches_it_by_geometry(tmp_path: Path) -> None:
    from recognition.shape import HEIGHT_EDGES

    assert HEIGHT_EDGES[1] < 0.004  # the plate's 4 mm top is above the first height bin
    clouds = [_plate(1), _plate(2)]
    on_table = [_plate_geometry(), _plate_geometry()]
    raised = [_plate_geometry(0.01), _plate_geometry(0.01)]  # the same points, 1 cm higher above the table
    fresh = describe_clouds(clouds, "source", geometries=on_table)
    assert fresh["touch-shape"].shape == (2, SHAPE_DIM)
    higher = describe_clouds(clouds, "source", geometries=raised)
    assert not np.allclose(higher["touch-shape"], fresh["touch-shape"])  # the geometry reaches touch-shape
    assert np.array_equal(higher["clue"], fresh["clue"])  # and only touch-shape

    cached = describe_clouds(clouds, "source", cache=tmp_path, geometries=on_table)
    assert np.array_equal(cached["touch-shape"], fresh["touch-shape"])
    described, equalized = _files(tmp_path / "descriptors"), _files(tmp_path / "equalized")
    assert len(described) == 2 * 3 and len(equalized) == 2
    cached_raised = describe_clouds(clouds, "source", cache=tmp_path, geometries=raised)
    # another geometry is another cache entry for touch-shape, not the first one read back ...
    assert np.array_equal(cached_raised["touch-shape"], higher["touch-shape"])
    new_files = _files(tmp_path / "descriptors") - described
    assert len(new_files) == 2
    # ... while CLUE and modal-clue are cached from the points alone: the new entries are touch-shape's only
    assert {f.relative_to(tmp_path / "descriptors").parts[0].startswith("touch-shape-") for f in new_files} == {True}
    assert _files(tmp_path / "equalized") == equalized
    # and read back from the cache, not computed again
    assert np.array_equal(describe_clouds(clouds, "source", cache=tmp_path, geometries=raised)["touch-shape"],
                          cached_raised["touch-shape"])


def test_describe_clouds_fills_and_reads_the_descriptor_cache(tmp_path: Path) -> None:
    clouds = [_plate(1), _plate(2)]
    geometries = [_plate_geometry(), _plate_geometry()]
    fresh = describe_clouds(clouds, "source", geometries=geometries)
    assert fresh["clue"].shape == (2, 640) and fresh["modal-clue"].shape == (2, 642)
    assert fresh["touch-shape"].shape == (2, SHAPE_DIM)
    # the footprint extents (length, width in metres) close the modal descriptor: the plate's 6 x 3 cm, grown a
    # few millimetres by the equalization's upsampling at the edges
    extents = fresh["modal-clue"][:, -2:]
    assert np.all((extents[:, 0] > 0.058) & (extents[:, 0] < 0.07) & (extents[:, 1] > 0.028) & (extents[:, 1] < 0.042))
    cached = describe_clouds(clouds, "source", cache=tmp_path, geometries=geometries)
    assert any((tmp_path / "equalized").rglob("*.npy")) and any((tmp_path / "descriptors").rglob("*.npy"))
    again = describe_clouds(clouds, "source", cache=tmp_path, geometries=geometries)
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
        step=0.02,  # the live grid, finer than the unlabelled touches': touch-bridge is adapted to it
        training_step=0.03,
        workers=2,
        cv_folds=2,
        catalog=catalog,
        dimension=4,
        stop_at=None,  # the seed's behaviour (vtac demo --full-grid): every model on the whole live cloud
    )
    steps: list[tuple[str, int, int]] = []
    result = Demo(settings, step=lambda d, done, total: steps.append((d, done, total))).run()

    visual = list_dataset(tmp_path / "demo" / "visual")
    assert sorted({label for label, _ in visual}) == sorted(catalog) and len(visual) == 12
    tactile = list_dataset(tmp_path / "demo" / "tactile")
    assert len(tactile) == 6 and sorted({label for label, _ in tactile}) == sorted(catalog)
    # every cloud has its geometry sidecar: the camera's table plane and position, the session's cell
    for _, path in visual:
        geometry = read_geometry(path)
        assert geometry is not None and geometry.sensor == "camera" and geometry.has_table
        assert geometry.sensor_position == (0.0, 0.0, 0.0) and np.array_equal(geometry.sensor_pose, np.eye(4))
    for _, path in tactile:
        geometry = read_geometry(path)
        assert geometry is not None and geometry.sensor == "skin" and geometry.grid_step == pytest.approx(0.03)
    assert {d for d, _, _ in steps} >= {"camera: visual dataset", "arm + skin: unlabelled touches", "training"}
    assert all(done <= total for _, done, total in steps)
    # every job of the shared pool is counted once: each step reaches its total exactly
    assert max(done for d, done, _ in steps if d == "camera: visual dataset") == 3
    assert max(done for d, done, _ in steps if d == "arm + skin: unlabelled touches") == 6

    # the cell was calibrated first, as on a new cell, and every session took its table and camera from it
    calibration = result.cell_calibration
    assert calibration["loaded"] is False and Path(calibration["file"]) == tmp_path / "demo" / "calibration" / "cell.json"
    # the table through the skin's nominal geometry (the demo does not calibrate the skin): the skin's own
    # mounting error, under a millimetre (docs/simulated-cell.md), tilt within the target
    assert abs(calibration["table"]["height_error_mm"]) < 1.5 and calibration["table"]["tilt_deg"] < 0.05
    assert calibration["camera"]["error_mm"] < 2.0 and calibration["camera"]["error_deg"] < 0.5
    assert calibration["camera"]["nominal_error_mm"] == pytest.approx(10.0)  # the mounting it corrected
    assert "## Cell calibration" in (tmp_path / "demo" / "summary.md").read_text()
    for session in (tmp_path / "demo" / "sessions").glob("*/*/session.mcap"):
        recorded = read_recorded_session(session.parent)
        assert recorded.config.cell_calibration == calibration["file"] and recorded.config.table.height is None

    [live] = result.live
    assert live.truth == "small_tape" and len(live.cloud) > 0
    assert set(live.predictions) == {"touch-bridge-gfk", "tl-cmr-plus", "cmr", "tl-cmr"}
    assert live.geometry is not None and live.geometry.sensor == "skin" and live.geometry.grid_step == pytest.approx(0.02)
    for prediction in live.predictions.values():
        assert prediction["label"] in catalog
        assert prediction["score"] == max(prediction["scores"].values())
    # the live cloud lies on the object's top (12 mm roll) above the table, in the base frame
    assert 0.0 < live.cloud[:, 2].min() and live.cloud[:, 2].max() < 0.02

    # the descriptors computed in the worker processes are the ones the saved models hold and recompute
    from recognition.model_io import load_model

    plus = load_model(tmp_path / "demo" / "models" / "tl-cmr-plus.npz")
    assert plus.config.type == "tl-cmr-plus" and plus.X_source.shape == (12, 642) and plus.X_target.shape == (6, 642)
    again = plus.predict([live.cloud])
    assert again.labels[0] == live.predictions["tl-cmr-plus"]["label"]
    assert np.isclose(max(again.scores[0]), live.predictions["tl-cmr-plus"]["score"])
    cmr = load_model(tmp_path / "demo" / "models" / "cmr.npz")
    assert cmr.predict([live.cloud]).labels[0] == live.predictions["cmr"]["label"]
    # touch-bridge-gfk: the visual clouds explored virtually on the live 2 cm grid, a GFK fitted with the unlabelled
    # touches; its live answer is what the saved model recognises from the live cloud and the live session's geometry
    bridge = load_model(tmp_path / "demo" / "models" / "touch-bridge-gfk.npz")
    assert bridge.config.type == "touch-bridge-gfk" and bridge.config.descriptor_params["grid_step"] == pytest.approx(0.02)
    n_touches = sum(len(v) for v in result.tactile.values())
    assert bridge.X_source.shape == (12, SHAPE_DIM) and bridge.X_target.shape == (n_touches, SHAPE_DIM)
    # the descriptors computed in the capture jobs are the camera clouds' with the geometries of their sidecars
    from recognition.features import compute_descriptors
    from recognition.pipeline import pipeline_entry

    seen = [cloud for name in catalog for cloud in result.visual[name]]
    sidecars = [read_geometry(tmp_path / "demo" / "visual" / name / f"{k:03d}.pcd")
                for name in catalog for k in range(len(result.visual[name]))]
    source = pipeline_entry("touch-bridge-gfk").make_descriptor(bridge.config, "source")
    assert source.sensor == "camera" and source.grid_step == pytest.approx(0.02)
    assert np.allclose(compute_descriptors(seen, {"touch-shape": source}, geometries=sidecars)["touch-shape"],
                       bridge.X_source)
    again_bridge = bridge.predict([live.cloud], geometries=[live.geometry])
    assert again_bridge.labels[0] == live.predictions["touch-bridge-gfk"]["label"]
    assert np.isclose(max(again_bridge.scores[0]), live.predictions["touch-bridge-gfk"]["score"])

    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["n_visual"] == 12 and summary["n_tactile"] == 6
    assert summary["models"] == ["touch-bridge-gfk", "tl-cmr-plus", "cmr", "tl-cmr"] and summary["primary"] == "touch-bridge-gfk"
    [bridge_cell] = summary["bridge"]["results"]
    assert bridge_cell["pipeline"] == "touch-bridge-gfk" and bridge_cell["n_scored"] == 6
    assert bridge_cell["ci95"][0] <= bridge_cell["accuracy"] <= bridge_cell["ci95"][1]
    cells = summary["table"]["results"]
    assert {(c["transfer"], c["classifier"]) for c in cells} >= {("none", "5nn"), ("gfk", "svm-rbf"), ("gfk", "3nn")}
    assert all(0.0 <= c["accuracy"] <= 1.0 for c in cells)
    [plus_cell] = summary["plus"]["results"]
    assert plus_cell["pipeline"] == "tl-cmr-plus" and plus_cell["n_scored"] == 6
    low, high = plus_cell["ci95"]
    assert low <= plus_cell["accuracy"] <= high
    seed_rows = [row for row in summary["comparison"] if row["seed"] is not None]
    assert [row["seed"] for row in seed_rows] == [0.947, 0.947, 0.773, 0.947, 0.893, 0.987]
    # touch-bridge first, then tl-cmr-plus, then the seed's
    assert seed_rows[0]["what"].startswith("touch-bridge-gfk") and seed_rows[0]["ours"] == bridge_cell["accuracy"]
    assert seed_rows[1]["what"].startswith("tl-cmr-plus") and seed_rows[1]["ours"] == plus_cell["accuracy"]
    assert seed_rows[2]["what"].startswith("CMR (seed)") and seed_rows[3]["what"].startswith("TL-CMR (seed)")
    live_rows = [row["what"] for row in summary["comparison"] if row["what"].startswith("live sessions")]
    assert live_rows == [f"live sessions (1): {m}" for m in ("touch-bridge-gfk", "tl-cmr-plus", "CMR (seed)", "TL-CMR (seed)")]
    for model in MODELS:
        assert summary["live"][0][model]["label"] == live.predictions[model]["label"]
        assert summary["live_accuracy"][model] == float(live.predictions[model]["label"] == "small_tape")
    assert len(summary["training_sessions"]) == 6 and all(t["vertices"] > 0 for t in summary["training_sessions"])
    md = (tmp_path / "demo" / "summary.md").read_text()
    assert "77.3 %" in md and "small_tape" in md and "tl-cmr-plus" in md
    assert "| object | touch-bridge-gfk | score | tl-cmr-plus | CMR (seed) | TL-CMR (seed) | vertices |" in md
    assert md.index("## touch-bridge-gfk on the tactile clouds") < md.index("## tl-cmr-plus on the tactile clouds")
    live_line = next(line for line in md.splitlines() if line.startswith("| small_tape |"))
    assert live_line.split(" | ")[1].startswith(live.predictions["touch-bridge-gfk"]["label"])
    assert f"{live.predictions['touch-bridge-gfk']['score']:.3f}" in live_line
    page = (tmp_path / "demo" / "summary.html").read_text()
    assert page.index("touch-bridge-gfk on the tactile clouds") < page.index("tl-cmr-plus on the tactile clouds")
    assert f"small_tape: touch-bridge-gfk {live.predictions['touch-bridge-gfk']['label']}" in page
    for png in ("overview.png", "visual-small_tape.png", "tactile-small_tape.png", "confusion-cmr.png", "confusion-tl-cmr.png",
                "confusion-tl-cmr-plus.png", "confusion-touch-bridge-gfk.png"):
        data = (tmp_path / "demo" / "figures" / png).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000
    for model in MODELS:
        assert (tmp_path / "demo" / "models" / f"{model}.npz").is_file()
    assert (tmp_path / "demo" / "sessions" / "live" / "small_tape" / "session.mcap").is_file()


def test_demo_recognises_live_with_an_early_stop(tmp_path: Path) -> None:
    from exploration.recording_schema import RECOGNITION
    from exploration.sessiondir import read_recorded_session
    from recognition.model_io import load_model

    catalog = ("allen_key", "small_tape", "ruler")
    settings = DemoSettings(objects=("ruler",), output=tmp_path / "demo", seed=1, views=4, poses=2, touches=2, step=0.02,
                            training_step=0.03, workers=2, cv_folds=2, catalog=catalog, dimension=4, stop_at=0.6)
    shown: list = []
    result = Demo(settings, posterior=shown.append).run()
    [live] = result.live
    assert load_model(tmp_path / "demo" / "models" / "touch-bridge-gfk.npz").has_anytime
    recorded = read_recorded_session(live.session)
    records = recorded.logs[0].topic(RECOGNITION)
    # One posterior per press, shown as it came and recorded in the session; the live grid is the active order.
    assert len(records) == len(shown) == len(live.posteriors) == live.presses == recorded.completed
    assert [p.presses for p in shown] == [r["presses"] for r in records]
    assert recorded.config.grid.order == "active" and live.vertices == len(recorded.plan)
    decided = [r for r in records if r["decided"]]
    answer = live.predictions["touch-bridge-gfk"]
    if decided:
        assert live.stopped_early and decided[-1] is records[-1] and records[-1]["confidence"] >= 0.6
        assert answer["label"] == ("unknown" if decided[0]["rejected"] else decided[0]["label"])
        assert live.robot_seconds_saved is not None and live.robot_seconds_saved > 0
    else:
        assert live.presses == live.vertices and live.robot_seconds_saved is None
    md = (tmp_path / "demo" / "summary.md").read_text()
    assert "## Anytime recognition" in md and f"| ruler | {answer['label']}" in md.replace("**", "")
    assert (tmp_path / "demo" / "figures" / "anytime-ruler.png").read_bytes().startswith(b"\x89PNG")
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["live"][0]["presses"] == live.presses and len(summary["live"][0]["posteriors"]) == live.presses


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


def test_the_printed_result_gives_touch_bridges_answer_with_the_others_beside(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from types import SimpleNamespace

    from vtac.app.demo_types import DemoResult, LiveResult
    from vtac.cli import main

    def cell(transfer: str, classifier: str, accuracy: float) -> SimpleNamespace:
        return SimpleNamespace(transfer=transfer, classifier=classifier, accuracy=accuracy, ci95=(0.5, 1.0))

    answers = {"touch-bridge-gfk": "mouse", "tl-cmr-plus": "tape", "cmr": "ruler", "tl-cmr": "holder"}
    live = LiveResult("mouse", (0.55, 0.0, 0.0), np.zeros((3, 3)), tmp_path / "live", 12, 1.0, 2.0,
                      {m: {"label": label, "score": 0.25 + k, "scores": {label: 0.25 + k}}
                       for k, (m, label) in enumerate(answers.items())})

    def run(self: Demo) -> DemoResult:
        result = DemoResult(
            self.settings, {}, {}, [live],
            table=SimpleNamespace(results=[cell("none", "5nn", 0.4), cell("gfk", "svm-rbf", 0.5), cell("gfk", "3nn", 0.6)]),
            monomodal=SimpleNamespace(results=[cell("none", "svm-rbf", 0.9)], folds=4),
            plus=SimpleNamespace(results=[cell("gfk", "svm-rbf", 0.7)]),
            bridge=SimpleNamespace(results=[cell("gfk", "svm-rbf", 0.8)]),
            timings={"total": 1.0},
        )
        result.report = self.settings.output / "summary.md"
        return result

    monkeypatch.setattr(Demo, "run", run)
    assert main(["demo", "--object", "mouse", "--quick", "-o", str(tmp_path / "out")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["touched", "mouse", "recognised", "mouse", "(score", "0.250,", "correct;", "touch-bridge-gfk)",
                                "tl-cmr-plus:", "tape,", "CMR", "(seed):", "ruler,", "TL-CMR", "(seed):", "holder"]
    rows = [line for line in lines[2:] if line and not line.startswith("report:")]
    assert rows[0].startswith("touch-bridge-gfk:") and "80.0 %" in rows[0]
    assert rows[1].startswith("tl-cmr-plus:") and "70.0 %" in rows[1]
    assert rows[2].startswith("CMR (seed)") and "40.0 %" in rows[2]
    assert [row.split(":")[1].split()[0] for row in rows if row.startswith("live sessions")] == [
        "touch-bridge-gfk", "tl-cmr-plus", "CMR", "TL-CMR"]
    assert "100.0 %" in rows[-4] and rows[-3].rstrip().endswith("0.0 %")
