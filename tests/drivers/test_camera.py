from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.camera.base import Camera, Intrinsics, depth_to_points
from drivers.camera.config import CameraConfig, make_camera
from drivers.camera.files import FileCamera
from drivers.camera.segmentation import SegmentationError, SegmentationParams, euclidean_clusters, segment_object
from drivers.errors import ConfigError, DeviceNotConnected, DeviceTimeout
from drivers.sim.camera import PrimeSenseNoise, SimCamera, capture_object_views, handheld_views, look_at
from drivers.sim.objects import ObjectModel, box
from drivers.sim.world import World


def box_world() -> World:
    world = World()
    world.add(ObjectModel("box", [box(0.10, 0.06, 0.04)]), (0.55, 0.0))
    return world


def down_view(height: float, x: float = 0.55) -> np.ndarray:
    return look_at(np.array([x, 0.0, height]), np.array([x, 0.0, 0.0]))


def test_protocol_factory_and_intrinsics() -> None:
    camera = SimCamera(box_world())
    assert isinstance(camera, Camera)
    with pytest.raises(DeviceNotConnected):
        camera.capture()
    with pytest.raises(ConfigError):
        make_camera(CameraConfig(type="kinect2"))
    with pytest.raises(ConfigError, match="known: files"):  # the simulated camera is a simulated cell's, not a backend
        make_camera(CameraConfig(type="sim"))
    intr = Intrinsics()
    assert 2 * math.degrees(math.atan(intr.width / 2 / intr.fx)) == pytest.approx(58.6, abs=0.5)  # Xtion FOV
    depth = np.full((480, 640), np.nan, dtype=np.float32)
    depth[239, 319] = 2.0
    depth[0, 0] = 1.0
    points = depth_to_points(depth, intr)
    assert points[0] == pytest.approx([-319.5 / 570.3, -239.5 / 570.3, 1.0])
    assert points[1] == pytest.approx([-0.5 * 2 / 570.3, -0.5 * 2 / 570.3, 2.0])


def test_box_of_known_size_has_the_right_extent() -> None:
    world = box_world()
    camera = SimCamera(world, seed=1)
    T = look_at(np.array([0.55, -0.35, 0.65]), np.array([0.55, 0.0, 0.02]))
    frame = camera.render(T)
    assert frame.points.shape[0] > 100_000 and np.all(frame.points[:, 2] > 0)
    cluster, (normal, offset) = segment_object(frame.points, seed=1)
    base = cluster @ T[:3, :3].T + T[:3, 3]
    top = base[base[:, 2] > 0.035]
    extent = np.quantile(top[:, :2], 0.995, axis=0) - np.quantile(top[:, :2], 0.005, axis=0)
    assert extent == pytest.approx([0.10, 0.06], abs=0.004)
    assert np.median(top[:, 2]) == pytest.approx(0.04, abs=0.0015)
    assert np.quantile(base[:, 2], 0.01) > 0.0  # the table is gone
    assert np.abs(normal @ T[:3, :3].T @ [0, 0, 1.0]) == pytest.approx(1.0, abs=1e-3)  # the fitted plane is the table


def test_depth_noise_grows_with_distance_as_the_model_says() -> None:
    noise = PrimeSenseNoise()
    camera = SimCamera(World(), noise=noise, seed=2)
    sigmas = {}
    for height in (0.6, 1.2):
        depth = camera.depth_image(down_view(height))
        centre = depth[140:340, 220:420]
        assert np.isfinite(centre).all()
        sigmas[height] = float(np.std(centre - height))
        assert abs(float(np.mean(centre)) - height) < 0.2 * sigmas[height] + 1e-4  # unbiased
        assert sigmas[height] == pytest.approx(float(noise.depth_sigma(height, 570.3)), rel=0.15)
    assert sigmas[1.2] / sigmas[0.6] == pytest.approx(4.0, rel=0.2)  # z^2
    levels = np.unique(np.round(camera.depth_image(down_view(1.2))[200:280, 280:360], 6))
    step = 1.2**2 / (8 * 570.3 * 0.075)
    assert np.min(np.diff(levels)) == pytest.approx(step, rel=0.1)  # disparity quantised to 1/8 px


def test_invalid_pixels_beyond_range_at_grazing_angles_and_in_shadow() -> None:
    world = box_world()
    far = SimCamera(World(), noise=PrimeSenseNoise(max_range=3.5)).depth_image(down_view(4.0))
    assert not np.isfinite(far).any()
    low = look_at(np.array([0.0, 0.0, 0.12]), np.array([1.0, 0.0, 0.05]))  # skimming over the table
    strict = SimCamera(World(), noise=PrimeSenseNoise(max_incidence=math.radians(80))).depth_image(low)
    lenient = SimCamera(World(), noise=PrimeSenseNoise(max_incidence=math.radians(89.9))).depth_image(low)
    assert np.isfinite(lenient).sum() > 1.5 * np.isfinite(strict).sum()
    # Incidence of the kept table pixels: the depth image stays within the limit (angle from table normal).
    pts = depth_to_points(strict.astype(np.float64), Intrinsics()) @ low[:3, :3].T + low[:3, 3]
    rays = pts - low[:3, 3]
    cos = np.abs(rays[:, 2]) / np.linalg.norm(rays, axis=1)
    assert np.degrees(np.arccos(cos)).max() < 80.5
    T = down_view(0.7)
    with_shadow = SimCamera(world, noise=PrimeSenseNoise(projector_shadows=True)).depth_image(T)
    without = SimCamera(world, noise=PrimeSenseNoise(projector_shadows=False)).depth_image(T)
    shadowed = np.isfinite(without) & ~np.isfinite(with_shadow)
    assert shadowed.sum() > 150  # a 4 cm box 0.66 m below: a ~4 mm strip along its 100 mm edge
    # The shadow falls beside the box on the side away from the projector (the projector sits at camera +x).
    columns = np.nonzero(shadowed)[1]
    box_columns = np.nonzero(np.isfinite(without) & (without < 0.68))[1]
    assert np.median(columns) < np.median(box_columns)


def test_exact_mode_and_determinism() -> None:
    world = box_world()
    T = down_view(0.8)
    exact = SimCamera(world, noise=PrimeSenseNoise(enabled=False)).depth_image(T)
    assert exact[240, 320] == pytest.approx(0.76, abs=1e-5)  # box top 4 cm below the 0.8 m camera
    a, b = SimCamera(world, seed=7).depth_image(T), SimCamera(world, seed=7).depth_image(T)
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(a, SimCamera(world, seed=8).depth_image(T), equal_nan=True)


def test_handheld_views_walk_around_at_arm_length() -> None:
    target = np.array([0.55, 0.0, 0.01])
    poses = handheld_views(20, target, seed=3)
    azimuths = []
    for T in poses:
        offset = T[:3, 3] - target
        assert 0.55 < np.linalg.norm(offset) < 1.05
        assert offset[2] > 0.3
        optical_axis = T[:3, 2]
        angle = math.degrees(math.acos(np.clip(optical_axis @ (-offset / np.linalg.norm(offset)), -1, 1)))
        assert angle < 8.0  # looking at the object, give or take the hand's wobble
        assert T[:3, :3].T @ T[:3, :3] == pytest.approx(np.eye(3), abs=1e-9)
        azimuths.append(math.atan2(offset[1], offset[0]))
    spread = np.sort(np.mod(np.array(azimuths), 2 * np.pi))
    gaps = np.diff(np.concatenate([spread, spread[:1] + 2 * np.pi]))
    assert gaps.max() < math.radians(40)  # all the way round
    assert np.array_equal(np.array(poses), np.array(handheld_views(20, target, seed=3)))


def test_clustering_separates_objects_and_rejects_empty_views() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 0.02, (500, 3))
    b = rng.uniform(0, 0.03, (900, 3)) + (0.2, 0, 0)
    labels = euclidean_clusters(np.vstack([a, b]), 0.01, 0.003)
    assert set(labels[:500]) == {1} and set(labels[500:]) == {0}  # largest first
    camera = SimCamera(World(), seed=0)
    with pytest.raises(SegmentationError):
        segment_object(camera.render(down_view(0.7)).points)


def _parts_view(gap_m: float, params: SegmentationParams | None = None) -> np.ndarray:
    """Base-frame object points of one top-down view of a 60 x 40 x 15 mm block with a 40 x 12 x 10 mm bar
    ``gap_m`` beside it (two parts of one object, not touching)."""
    parts = [box(0.060, 0.040, 0.015), box(0.040, 0.012, 0.010, centre=(0.030 + gap_m + 0.020, 0.0))]
    world = World()
    world.add(ObjectModel("parts", parts), (0.55, 0.0))
    T = down_view(0.6)
    points, _ = segment_object(SimCamera(world, seed=2).render(T).points, params, seed=2)
    return points @ T[:3, :3].T + T[:3, 3]


def test_parts_a_gap_apart_are_one_object_and_a_distant_one_is_not() -> None:
    # The seed kept the largest cluster alone: a clamp's handle beside its jaw was cut off the visual cloud,
    # while the skin pressed it. Parts within part_gap (2 cm) are kept; an object 6 cm away is not.
    near = _parts_view(0.012)
    assert np.ptp(near[:, 0]) == pytest.approx(0.060 + 0.012 + 0.040, abs=0.006)
    seed_rule = _parts_view(0.012, SegmentationParams(part_gap=0.0))
    assert np.ptp(seed_rule[:, 0]) == pytest.approx(0.060, abs=0.006)
    far = _parts_view(0.060)
    assert np.ptp(far[:, 0]) == pytest.approx(0.060, abs=0.006)


def test_capture_object_views_in_both_frames() -> None:
    views = list(capture_object_views("small_tape", n_views=4, n_poses=2, seed=5))
    assert [v.index for v in views] == [0, 1, 2, 3]
    assert len({v.object_pose for v in views}) == 2
    base_views = list(capture_object_views("small_tape", n_views=4, n_poses=2, seed=5, frame="base"))
    for cam, base in zip(views, base_views, strict=True):
        assert cam.points == pytest.approx(
            base.points @ cam.T_base_camera[:3, :3] - cam.T_base_camera[:3, 3] @ cam.T_base_camera[:3, :3]
        )
        x, y, _ = base.object_pose
        centre = np.median(base.points[:, :2], axis=0)
        assert np.linalg.norm(centre - (x, y)) < 0.03
        assert 0.0 < np.quantile(base.points[:, 2], 0.99) < 0.015
        assert 0.5 < np.median(cam.points[:, 2]) < 1.1  # camera frame: depth along the optical axis


def test_file_camera_replays_clouds(tmp_path: Path) -> None:
    np.save(tmp_path / "b.npy", np.ones((5, 3)))
    np.savetxt(tmp_path / "a.xyz", np.array([[0, 0, 1.0], [np.nan, 0, 1], [1, 1, 1]]))
    camera = make_camera(CameraConfig(type="files", path=str(tmp_path)))
    assert isinstance(camera, FileCamera)
    with camera:
        first, second = camera.capture(), camera.capture()
        assert first.points.shape == (2, 3) and first.source.endswith("a.xyz")
        assert second.points.shape == (5, 3)
        with pytest.raises(DeviceTimeout):
            camera.capture()
    with pytest.raises(ConfigError):
        FileCamera(tmp_path / "none").connect()
