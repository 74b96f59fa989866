"""touch-bridge end to end: captured and explored clouds with their sidecars, through vtac train, recognize, evaluate."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from exploration.config import IMPERFECTIONS
from recognition.clouds import load_points
from recognition.geometry import read_geometry
from vtac.cli import main

OBJECTS = ("shapes-a/tower", "shapes-a/large_plate", "shapes-a/narrow_bar")


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four views of three objects, and one 2 cm exploration of each, as the commands write them."""
    root = tmp_path_factory.mktemp("bridge")
    toml = root / "session.toml"
    # The cell's table is known (configured), as on the benchmarks; its devices exact: these tests check the
    # virtual exploration against the simulated skin's own physics, not a skin mounted a millimetre off nominal
    # (whose cost docs/simulated-cell.md measures).
    exact = "".join(f"{name} = 0.0\n" for name in IMPERFECTIONS)
    toml.write_text(f"[table]\nheight = 0.0\n[sim]\n{exact}")
    for name in OBJECTS:
        assert (
            main(["capture", "--object", name, "--views", "4", "--poses", "2", "--seed", "11", "-o", str(root / "visual")]) == 0
        )
        session = root / "sessions" / name.replace("/", "-")
        explore = ["explore", "--object", name, "--seed", "12", "--step", "0.02", "--config", str(toml), "--json"]
        assert main([*explore, "-o", str(session)]) == 0
        label = name.rpartition("/")[2]
        (root / "tactile" / label).mkdir(parents=True)
        for suffix in (".pcd", ".json"):
            shutil.copyfile(session / f"cloud{suffix}", root / "tactile" / label / f"12{suffix}")
    return root


def test_explored_clouds_carry_the_cell_in_their_sidecar(cell: Path) -> None:
    geometry = read_geometry(cell / "tactile" / "tower" / "12.pcd")
    assert geometry is not None and geometry.sensor == "skin" and geometry.grid_step == pytest.approx(0.02)
    assert geometry.skin is not None and geometry.skin.beta == pytest.approx(0.8) and geometry.press is not None
    points = load_points(cell / "tactile" / "tower" / "12.pcd")
    heights = points @ np.asarray(geometry.up) + geometry.table_offset
    assert heights.max() == pytest.approx(0.045, abs=0.003)  # the tower's top, the pads compressed by about a millimetre


def test_visual_and_tactile_touch_shapes_agree_on_size_and_height(cell: Path) -> None:
    from recognition.descriptors.touch_shape import TouchShape

    camera, skin = TouchShape(sensor="camera", grid_step=0.02), TouchShape(sensor="skin")
    for label in ("tower", "large_plate", "narrow_bar"):
        touched = skin.compute(
            load_points(cell / "tactile" / label / "12.pcd"), read_geometry(cell / "tactile" / label / "12.pcd")
        )
        seen = np.array(
            [camera.compute(load_points(path), read_geometry(path)) for path in sorted((cell / "visual" / label).glob("*.pcd"))]
        )
        # log length, log width and log top height: the virtual exploration lands near what the skin felt. (Not the
        # area of a plate larger than the skin: where the whole skin rests on it, the press's 30 N spread over 36
        # modules leaves each near the threshold, and the skin reports a frame of its edges; docs/generalization.md.)
        for index, tolerance in ((1, 0.25), (2, 0.35), (9, 0.3)):
            assert np.median(seen[:, index]) == pytest.approx(touched[index], abs=tolerance), (label, index)


def test_touch_bridge_trains_recognises_and_evaluates_through_the_commands(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "model.npz"
    # touch-bridge is the default pipeline of vtac train and vtac evaluate: no --pipeline below
    assert (
        main(
            [
                "train",
                "--source",
                str(cell / "visual"),
                "--target",
                str(cell / "tactile"),
                "--no-cache",
                "--workers",
                "1",
                "-o",
                str(model),
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert "touch-bridge-gfk touch-shape + gfk + svm-rbf, 3 classes, 12 source / 3 target clouds" in captured.out
    from recognition.model_io import load_model

    assert load_model(model).config.descriptor_params["grid_step"] == pytest.approx(0.02)  # adapted to the cell
    clouds = sorted(str(p) for p in (cell / "tactile").glob("*/*.pcd"))
    assert main(["recognize", "--model", str(model), "--json", "--no-cache", *clouds]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [row["label"] for row in rows] == [Path(c).parent.name for c in clouds]
    assert (
        main(
            [
                "evaluate",
                "--source",
                str(cell / "visual"),
                "--target",
                str(cell / "tactile"),
                "--no-cache",
                "--workers",
                "1",
                "--json",
            ]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out)["results"][0]
    assert result["pipeline"] == "touch-bridge-gfk" and result["accuracy"] == 1.0


def test_touch_bridge_without_sidecars_still_recognises(cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Clouds from other tools: camera frame, table removed, no sidecar; tactile in a base frame with the table at 0."""
    bare = tmp_path / "bare"
    for sub in ("visual", "tactile"):
        for path in (cell / sub).glob("*/*.pcd"):
            (bare / sub / path.parent.name).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, bare / sub / path.parent.name / path.name)
    assert not list(bare.glob("*/*/*.json"))
    assert (
        main(
            [
                "evaluate",
                "--pipeline",
                "touch-bridge",
                "--source",
                str(bare / "visual"),
                "--target",
                str(bare / "tactile"),
                "--no-cache",
                "--workers",
                "1",
                "--json",
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["results"][0]["accuracy"] >= 2 / 3


def test_a_cloud_too_small_for_the_bridge_is_a_one_line_error_naming_it(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "tactile"
    shutil.copytree(cell / "tactile", target)
    bad = target / "tower" / "bad.xyz"
    # twelve points within half a millimetre: a shape to recognition.cloud_checks, one touched place to touch-shape
    bad.write_text("".join(f"{0.5 + 0.0002 * (i % 3)} {0.0002 * (i // 3)} 0.01\n" for i in range(12)))
    code = main(["evaluate", "--pipeline", "touch-bridge", "--source", str(cell / "visual"), "--target", str(target),
                 "--no-cache", "--workers", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and str(bad) in err[0] and "touch-shape" in err[0]
