"""The table frame, the robust up estimate, the skin's press physics and the virtual exploration."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from recognition.errors import CloudError, DatasetError
from recognition.geometry import CloudGeometry, PressPolicy, SkinGeometry, read_geometry, write_geometry
from recognition.touch import TouchError, estimate_up_robust, press_plane, table_frame, virtual_exploration


def _box_top(size_x: float, size_y: float, height: float, spacing: float = 0.0015) -> np.ndarray:
    """Dense points of a box's top face and its four walls, in a frame with the table at z = 0."""
    xs = np.arange(-size_x / 2, size_x / 2 + 1e-9, spacing)
    ys = np.arange(-size_y / 2, size_y / 2 + 1e-9, spacing)
    x, y = np.meshgrid(xs, ys)
    top = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, height)])
    zs = np.arange(0.0, height, spacing)
    walls = [np.column_stack([np.full(zs.size, sx * size_x / 2), np.zeros(zs.size), zs]) for sx in (-1, 1)]
    return np.vstack([top, *walls])


def test_geometry_sidecar_round_trip_and_refusals(tmp_path: Path) -> None:
    geometry = CloudGeometry(
        sensor="skin",
        frame="base",
        up=(0.0, 0.0, 1.0),
        table_offset=-0.01,
        skin=SkinGeometry(beta=1.2),
        grid_step=0.02,
        press=PressPolicy(total_force=None, module_force_max=37.0, extra_depth=0.015),
    )
    cloud = tmp_path / "cloud.pcd"
    write_geometry(cloud, geometry)
    back = read_geometry(cloud)
    assert back == geometry and back is not None and back.press is not None and back.press.total_force is None
    assert read_geometry(tmp_path / "other.pcd") is None
    (tmp_path / "bad.json").write_text(json.dumps({"format": "vtac-cloud-geometry", "version": "1"}))
    with pytest.raises(CloudError, match="version '1' is not the supported 1"):
        read_geometry(tmp_path / "bad.pcd")
    (tmp_path / "nan.json").write_text('{"format": "vtac-cloud-geometry", "version": 1, "up": [NaN, 0, 1]}')
    with pytest.raises(CloudError, match="up must be three finite numbers"):
        read_geometry(tmp_path / "nan.pcd")


def test_datasets_skip_the_sidecars_of_their_clouds(tmp_path: Path) -> None:
    from recognition.clouds import list_dataset, write_cloud

    for label in ("a", "b"):
        path = write_cloud(tmp_path / label / "000.pcd", np.random.default_rng(0).random((20, 3)))
        write_geometry(path, CloudGeometry(sensor="camera"))
    assert [p.name for _, p in list_dataset(tmp_path)] == ["000.pcd", "000.pcd"]
    (tmp_path / "a" / "notes.json").write_text("{}")  # a JSON file that is no cloud's sidecar is still refused
    with pytest.raises(DatasetError, match="unknown extension"):
        list_dataset(tmp_path)


def _rendered_tall_box(elevation_deg: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A 30 x 30 x 45 mm box rendered by the simulated camera and segmented: (camera-frame points, true up)."""
    from drivers.camera.segmentation import segment_object
    from drivers.sim.camera import SimCamera, look_at
    from drivers.sim.catalog import builtin_object
    from drivers.sim.world import World

    world = World()
    world.add(builtin_object("shapes-a/tower"), (0.55, 0.0), 0.4)
    rng = np.random.default_rng(seed)
    azimuth, elevation, distance = rng.uniform(0, 2 * np.pi), math.radians(elevation_deg), 0.9
    target = np.array([0.55, 0.0, 0.02])
    eye = target + distance * np.array(
        [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
    )
    T = look_at(eye, target, roll=math.radians(rng.normal(0, 6)))
    points, _ = segment_object(SimCamera(world).render(T, rng).points, seed=rng)
    return points, T[:3, :3].T @ np.array([0.0, 0.0, 1.0])


@pytest.mark.parametrize("elevation", [30.0, 45.0, 70.0])
def test_robust_up_of_a_tall_box_seen_from_low_and_high(elevation: float) -> None:
    points, true_up = _rendered_tall_box(elevation, seed=int(elevation))
    error = math.degrees(math.acos(np.clip(estimate_up_robust(points) @ true_up, -1, 1)))
    assert error < 5.0


def test_table_frame_uses_the_sidecar_plane_and_estimates_without_it() -> None:
    rng = np.random.default_rng(1)
    box = _box_top(0.04, 0.03, 0.02)
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation *= np.sign(np.linalg.det(rotation))
    shift = np.array([0.1, -0.2, 0.8])
    seen = box @ rotation.T + shift  # the box in some sensor frame
    up = rotation @ np.array([0.0, 0.0, 1.0])
    geometry = CloudGeometry(sensor="camera", up=tuple(up), table_offset=float(-(up @ shift)))  # type: ignore[arg-type]
    local = table_frame(seen, geometry)
    assert local[:, 2].max() == pytest.approx(0.02, abs=1e-9) and local[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    skin = table_frame(box + [0.5, 0.0, 0.0], sensor="skin")  # base frame, +z up, table at 0
    assert skin[:, 2].max() == pytest.approx(0.02) and abs(skin[:, 0].mean()) < 1e-9
    with pytest.raises(TouchError, match="at least"):
        table_frame(box[:2], sensor="skin")
    assert len(table_frame(box[:4], sensor="skin")) == 4  # a post narrower than the skin: four modules felt it
    with pytest.raises(TouchError, match="at least 10"):
        table_frame(box[:5], sensor="camera")


def test_press_plane_follows_the_stop_conditions() -> None:
    k = 1.1e5
    flat = np.zeros((1, 36))
    plane = press_plane(flat, PressPolicy(), beta=0.8, stiffness=k)
    forces = k * np.maximum(flat - plane[:, None], 0) ** 1.5
    assert forces.sum() == pytest.approx(30.0, rel=1e-3)  # a flat contact under the whole skin: the total force stops it
    one_high = np.full((1, 36), -0.01)
    one_high[0, 7] = 0.0
    plane = press_plane(one_high, PressPolicy(), beta=0.8, stiffness=k)
    assert k * (0.0 - plane[0]) ** 1.5 == pytest.approx(4.0, rel=1e-3)  # a narrow contact: the module cap stops it
    depth_only = PressPolicy(total_force=None, module_force_max=None, extra_depth=0.015, stiffness_z=1000.0)
    plane = press_plane(one_high, depth_only, beta=0.8, stiffness=k)
    force = k * (0.0 - plane[0]) ** 1.5
    first = 0.0 - (0.8 / k) ** (2 / 3)
    assert force == pytest.approx(1000.0 * (plane[0] - (first - 0.015)), rel=1e-3)  # the arm's force balance


def test_virtual_exploration_feels_the_upper_envelope_on_the_module_lattice() -> None:
    skin = SkinGeometry()
    # A 40 x 40 mm plate 5 mm thick with a 10 x 10 mm post 20 mm high at its centre.
    plate = _box_top(0.04, 0.04, 0.005)
    post = _box_top(0.01, 0.01, 0.020)
    cloud = np.vstack([plate[plate[:, 2] > 0.0049][(np.abs(plate[plate[:, 2] > 0.0049][:, :2]) > 0.006).any(axis=1)], post])
    felt = virtual_exploration(cloud, skin=skin, step=0.01)
    assert 0.018 < felt[:, 2].max() < 0.020  # the post's top, less the pads' compression
    # From every vertex of the plate's grid the 5 x 5 cm skin reaches the post, stops on it and never feels the
    # plate 15 mm lower: only modules whose pad overlaps the post report (centres within 5 + 2 mm of its axis).
    assert (felt[:, 2] > 0.015).all()
    assert np.abs(felt[:, :2]).max() < 0.005 + 0.002 + 0.002
    # A point is a module's centre: a vertex of the grid planned over the object's box plus a module offset.
    low, high = cloud[:, 0].min(), cloud[:, 0].max()
    count = int(np.floor((high - low) / 0.01 + 1e-9)) + 1
    vertices_x = low + (high - low - (count - 1) * 0.01) / 2 + 0.01 * np.arange(count)
    lattice = (vertices_x[:, None] + np.unique(skin.module_offsets()[:, 0])[None, :]).ravel()
    assert np.abs(felt[:, 0][:, None] - lattice[None, :]).min(axis=1).max() < 1e-9
    wide = np.vstack([_box_top(0.12, 0.12, 0.005)])
    felt_wide = virtual_exploration(wide, skin=skin, step=0.01)
    assert np.ptp(felt_wide[:, 0]) == pytest.approx(0.12, abs=0.012)  # the region reaches the plate's edges
    with pytest.raises(TouchError, match="above the table"):
        virtual_exploration(np.column_stack([np.random.default_rng(0).random((50, 2)) * 0.05, np.zeros(50)]))


def test_a_flat_contact_under_the_whole_skin_reports_no_module_at_the_margin() -> None:
    big = _box_top(0.20, 0.20, 0.004)
    felt = virtual_exploration(big, step=0.02)
    # 30 N over 36 modules is 0.83 N each, under 1.1 x beta: only presses over the plate's edges report.
    centre = np.abs(felt[:, :2]).max(axis=1) < 0.05
    assert not centre.any()
    felt_low_margin = virtual_exploration(big, step=0.02, report_margin=1.0)
    assert (np.abs(felt_low_margin[:, :2]).max(axis=1) < 0.05).any()


def test_the_bridge_adapts_to_the_cell_its_tactile_clouds_describe() -> None:
    from recognition.bridge import adapt_to_targets
    from recognition.pipeline import make_config

    soft = CloudGeometry(
        sensor="skin", skin=SkinGeometry(beta=1.0), grid_step=0.02,
        press=PressPolicy(total_force=37.9, module_force_max=37.0, extra_depth=0.015),
    )
    config = adapt_to_targets(make_config("touch-bridge"), [soft, soft, None, CloudGeometry(sensor="skin", grid_step=0.01)])
    params = config.descriptor_params
    assert params["grid_step"] == 0.02 and params["beta"] == 1.0 and params["extra_depth"] == 0.015
    assert params["module_force_max"] == 37.0 and config.transfer_params == {}
    given = adapt_to_targets(make_config("touch-bridge", descriptor_params={"grid_step": 0.01}), [soft])
    assert given.descriptor_params["grid_step"] == 0.01  # what the user gave stays
    assert adapt_to_targets(make_config("touch-bridge-gfk"), [soft] * 5).transfer_params == {"n_components": 4}
