"""Modality-aware processing: up direction from a camera view, the skin's partiality, shared normal conventions."""

from __future__ import annotations

import numpy as np
import pytest

from recognition.modality import (
    ModalityError,
    estimate_up,
    rotation_to_z,
    simulate_touch,
    touchable_mask,
    up_frame,
)
from recognition.normals import estimate_normals


def plate_surface(rng: np.random.Generator, size=(0.10, 0.06), height=0.008, n=4000) -> np.ndarray:
    """Top face and the four walls of a plate lying on the table (world frame, table at z = 0)."""
    w, d = size
    top = np.column_stack([rng.uniform(-w / 2, w / 2, n), rng.uniform(-d / 2, d / 2, n), np.full(n, height)])
    walls = []
    for axis, half in ((0, w / 2), (1, d / 2)):
        for sign in (-1.0, 1.0):
            m = n // 8
            p = np.column_stack([rng.uniform(-w / 2, w / 2, m), rng.uniform(-d / 2, d / 2, m), rng.uniform(0, height, m)])
            p[:, axis] = sign * half
            walls.append(p)
    return np.vstack([top, *walls])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World -> camera rotation and camera position for a camera at ``eye`` looking at ``target`` (+z optical axis)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])  # rows: camera axes in world coordinates


def camera_view(world: np.ndarray, eye: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points visible from ``eye`` (facing it, by the plate's outward face normals), in the camera frame, and world up there."""
    R = look_at(eye, np.zeros(3))
    normals = np.zeros_like(world)
    normals[:, 2] = 1.0
    on_wall = world[:, 2] < world[:, 2].max() - 1e-9
    w_half, d_half = np.abs(world[:, 0]).max(), np.abs(world[:, 1]).max()
    normals[on_wall] = 0.0
    for axis, half in ((0, w_half), (1, d_half)):
        face = on_wall & np.isclose(np.abs(world[:, axis]), half)
        normals[face, axis] = np.sign(world[face, axis])
    visible = np.einsum("ij,ij->i", normals, eye - world) > 0
    cam = (world[visible] - eye) @ R.T + rng.normal(scale=0.0007, size=(int(visible.sum()), 3))
    return cam, R @ np.array([0.0, 0.0, 1.0])


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.mark.parametrize("elevation_deg", [35.0, 55.0, 75.0])
@pytest.mark.parametrize("azimuth_deg", [0.0, 130.0, 250.0])
def test_up_of_a_plate_seen_by_a_camera_is_the_table_normal(elevation_deg: float, azimuth_deg: float) -> None:
    rng = np.random.default_rng(int(elevation_deg + azimuth_deg))
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    eye = 0.8 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    cloud, true_up = camera_view(plate_surface(rng), eye, rng)
    up = estimate_up(cloud, "camera")
    assert angle_deg(up, true_up) < 3.0
    # the sign: toward the sensor at the origin, not into the table
    assert up @ (-cloud.mean(axis=0)) > 0


def test_up_of_a_skin_cloud_is_the_base_z() -> None:
    np.testing.assert_array_equal(estimate_up(np.random.default_rng(0).normal(size=(20, 3)), "skin"), [0.0, 0.0, 1.0])
    with pytest.raises(ModalityError, match="unknown sensor"):
        estimate_up(np.zeros((5, 3)), "lidar")  # type: ignore[arg-type]


def test_rotation_to_z_is_a_proper_rotation_taking_up_to_z() -> None:
    rng = np.random.default_rng(1)
    for up in [*rng.normal(size=(20, 3)), np.array([0, 0, 1.0]), np.array([0, 0, -1.0])]:
        R = rotation_to_z(up)
        np.testing.assert_allclose(R @ (up / np.linalg.norm(up)), [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_up_frame_puts_the_plate_flat_and_the_seen_side_on_top() -> None:
    rng = np.random.default_rng(2)
    eye = np.array([0.4, -0.3, 0.6])
    cloud, _ = camera_view(plate_surface(rng), eye, rng)
    aligned = up_frame(cloud, "camera")
    # the top face (most points) is a horizontal layer at the top of the aligned cloud
    z = aligned[:, 2]
    assert np.percentile(z, 90) - np.percentile(z, 30) < 0.003  # noise sigma 0.7 mm
    assert np.median(z) > z.min() + 0.004  # walls hang below the top face, not above


def ring_up_frame(rng: np.random.Generator, inner=0.019, outer=0.031, height=0.012, n=6000) -> np.ndarray:
    """Top annulus, outer and inner walls of a roll of tape, up along +z."""
    r = np.sqrt(rng.uniform(inner**2, outer**2, n))
    t = rng.uniform(0, 2 * np.pi, n)
    top = np.column_stack([r * np.cos(t), r * np.sin(t), np.full(n, height)])
    walls = []
    for radius in (inner, outer):
        t = rng.uniform(0, 2 * np.pi, n // 2)
        walls.append(np.column_stack([radius * np.cos(t), radius * np.sin(t), rng.uniform(0, height, n // 2)]))
    return np.vstack([top, *walls])


def test_touch_keeps_the_top_annulus_and_drops_walls_below_the_compliance_depth() -> None:
    rng = np.random.default_rng(3)
    cloud = ring_up_frame(rng)
    keep = touchable_mask(cloud, footprint=0.05, depth=0.003)
    top = cloud[:, 2] >= 0.012 - 1e-12
    assert keep[top].mean() > 0.99
    low = cloud[:, 2] < 0.012 - 0.004
    assert keep[low].mean() < 0.02


def _pocket(rng: np.random.Generator, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Two high bars (3 cm) with a low floor (5 mm) of width ``gap`` between them, up along +z."""
    bars = []
    for x0 in (-gap / 2 - 0.02, gap / 2):
        bars.append(np.column_stack([rng.uniform(x0, x0 + 0.02, 400), rng.uniform(0, 0.12, 400), np.full(400, 0.030)]))
    floor = np.column_stack([rng.uniform(-gap / 2 + 0.002, gap / 2 - 0.002, 400), rng.uniform(0.03, 0.09, 400),
                             np.full(400, 0.005)])
    return np.vstack([*bars, floor]), np.arange(800, 1200)


def test_a_low_floor_is_felt_only_where_the_skin_fits_between_higher_parts() -> None:
    rng = np.random.default_rng(4)
    narrow, floor = _pocket(rng, 0.04)
    keep = touchable_mask(narrow, footprint=0.05, depth=0.003)
    assert keep[:800].all()  # the bars are pressed
    assert not keep[floor].any()  # a 5 cm pad cannot enter a 4 cm pocket: it rests on the bars
    wide, floor = _pocket(rng, 0.08)
    keep = touchable_mask(wide, footprint=0.05, depth=0.003)
    assert keep[floor].mean() > 0.9  # an 8 cm pocket takes the pad


def test_simulated_touch_of_a_camera_view_keeps_only_top_facing_points() -> None:
    rng = np.random.default_rng(5)
    eye = np.array([-0.5, 0.2, 0.5])
    cloud, _ = camera_view(plate_surface(rng, height=0.012), eye, rng)
    touched = simulate_touch(cloud, "camera", depth=0.003)
    assert 0.5 * len(cloud) < len(touched) < len(cloud)
    normals = estimate_normals(touched, 0.01, orientation="up")
    ok = np.isfinite(normals).all(axis=1)
    assert np.mean(normals[ok, 2] > 0.9) > 0.9


def test_visual_and_tactile_views_of_one_plate_get_the_same_normal_convention() -> None:
    """Camera frame (sensor at the origin) and base frame (+z up) end with normals toward +z of the up frame."""
    rng = np.random.default_rng(6)
    world = plate_surface(rng)
    visual, _ = camera_view(world, np.array([0.3, 0.5, 0.5]), rng)
    pitch = 0.05 / 6
    gx, gy = np.meshgrid(np.arange(-0.05, 0.05, pitch), np.arange(-0.03, 0.03, pitch))
    tactile = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.008)]) + [0.55, -0.1, 0.0]
    for cloud, sensor in ((visual, "camera"), (tactile, "skin")):
        aligned = up_frame(cloud, sensor)
        n = estimate_normals(aligned, 0.02, orientation="up")
        n = n[np.isfinite(n).all(axis=1)]
        assert np.median(n[:, 2]) > 0.95
    # PCL's convention (toward the frame's origin) disagrees between the two frames: the reason for the above
    n_vis = estimate_normals(visual, 0.02, orientation="viewpoint")
    n_tac = estimate_normals(tactile, 0.02, orientation="viewpoint")
    up_in_camera = estimate_up(visual, "camera")
    assert np.median(n_vis[np.isfinite(n_vis).all(axis=1)] @ up_in_camera) > 0.9
    assert np.median(n_tac[np.isfinite(n_tac).all(axis=1), 2]) < -0.9


def test_touch_never_empties_a_cloud_and_rejects_bad_parameters() -> None:
    flat = np.column_stack([np.random.default_rng(7).uniform(0, 0.05, (50, 2)), np.zeros(50)])
    assert len(simulate_touch(flat, "skin")) == 50
    with pytest.raises(ModalityError):
        touchable_mask(flat, footprint=0.0)
    with pytest.raises(ModalityError, match=r"\(N, 3\)"):
        up_frame(np.zeros((4, 2)), "skin")
