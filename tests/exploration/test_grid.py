from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.arm.base import TOOL_DOWN, SafetyLimits
from drivers.skin.base import DEFAULT_T_EE_SKIN
from exploration.errors import PlanError
from exploration.grid import Box, GridPlan, box_from_cloud, check_workspace, ee_pose_for_skin, plan_grid


def test_grid_covers_box_centred_with_step() -> None:
    plan = plan_grid(Box((0.50, -0.02), (0.545, 0.02), 0.03), step=0.01, clearance=0.02)
    xs = np.unique(plan.vertices[:, 0].round(9))
    ys = np.unique(plan.vertices[:, 1].round(9))
    assert len(xs) == 5 and len(ys) == 5 and len(plan) == 25
    np.testing.assert_allclose(np.diff(xs), 0.01)
    # 4.5 cm wide box, 4 steps: 2.5 mm of margin on both sides.
    np.testing.assert_allclose([xs[0], xs[-1]], [0.5025, 0.5425])
    np.testing.assert_allclose([ys[0], ys[-1]], [-0.02, 0.02])
    assert plan.approach_z == pytest.approx(0.05)


def test_serpentine_order_never_jumps_back_across_the_box() -> None:
    plan = plan_grid(Box((0.0, 0.0), (0.03, 0.02), 0.01), step=0.01)
    steps = np.linalg.norm(np.diff(plan.vertices, axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.01)  # every move is one step
    assert list(plan.cols[:8]) == [0, 1, 2, 3, 3, 2, 1, 0]
    raster = plan_grid(Box((0.0, 0.0), (0.03, 0.02), 0.01), step=0.01, order="raster")
    assert np.linalg.norm(np.diff(raster.vertices, axis=0), axis=1).max() > 0.03


def test_plan_round_trips_and_floor() -> None:
    plan = plan_grid(Box((0.4, 0.0), (0.42, 0.01), 0.02), step=0.01, clearance=0.02, max_depth=0.1, floor_z=-0.005)
    assert plan.lowest_z == -0.005
    again = GridPlan.from_dict(plan.to_dict())
    np.testing.assert_array_equal(again.vertices, plan.vertices)
    assert again.box == plan.box and again.lowest_z == plan.lowest_z


def test_invalid_boxes_are_refused() -> None:
    with pytest.raises(PlanError):
        plan_grid(Box((0.5, 0.0), (0.4, 0.1), 0.0))
    with pytest.raises(PlanError):
        plan_grid(Box((0.4, 0.0), (0.5, 0.1), 0.0), step=0.0)


def test_box_from_visual_cloud_ignores_table_rim_and_outliers() -> None:
    rng = np.random.default_rng(0)
    top = np.column_stack([rng.uniform(0.5, 0.6, 2000), rng.uniform(-0.03, 0.03, 2000), np.full(2000, 0.02)])
    rim = np.column_stack([rng.uniform(0.45, 0.65, 300), rng.uniform(-0.08, 0.08, 300), np.full(300, 0.0005)])
    box = box_from_cloud(np.vstack([top, rim]), table_height=0.0)
    np.testing.assert_allclose(box.xy_min, (0.5, -0.03), atol=2e-3)
    np.testing.assert_allclose(box.xy_max, (0.6, 0.03), atol=2e-3)
    assert box.top_z == pytest.approx(0.02)


def test_skin_centre_lands_on_the_vertex() -> None:
    T = ee_pose_for_skin(np.array([0.5, 0.1, 0.03]), DEFAULT_T_EE_SKIN)
    np.testing.assert_array_equal(T[:3, :3], TOOL_DOWN)
    skin_origin = (T @ DEFAULT_T_EE_SKIN)[:3, 3]
    np.testing.assert_allclose(skin_origin, [0.5, 0.1, 0.03])
    assert T[2, 3] == pytest.approx(0.065)  # flange 35 mm above the skin surface


def test_workspace_check_names_the_vertex_outside() -> None:
    plan = plan_grid(Box((0.85, 0.0), (0.95, 0.02), 0.02), step=0.01, floor_z=0.0)
    with pytest.raises(PlanError, match="vertex 6"):
        check_workspace(plan, SafetyLimits(), DEFAULT_T_EE_SKIN)
    check_workspace(plan_grid(Box((0.5, 0.0), (0.6, 0.02), 0.02), step=0.01, floor_z=0.0), SafetyLimits(), DEFAULT_T_EE_SKIN)
    with pytest.raises(PlanError, match="vertex 0"):  # the deepest press would go below the workspace
        deep = plan_grid(Box((0.5, 0.0), (0.6, 0.02), 0.02), step=0.01, max_depth=0.2)
        check_workspace(deep, SafetyLimits(), DEFAULT_T_EE_SKIN)


def test_box_from_a_simulated_camera_view_of_the_object(tmp_path: Path) -> None:
    from drivers.camera.segmentation import segment_object
    from drivers.sim.camera import SimCamera, look_at
    from drivers.sim.catalog import builtin_object
    from drivers.sim.world import World
    from exploration.config import SessionConfig
    from exploration.setup import resolve_box
    from recognition.clouds import write_cloud

    world = World()
    placed = world.add(builtin_object("small_tape"), (0.6, 0.05), 0.0)
    T = look_at(np.array([0.45, 0.05, 0.55]), np.array([0.6, 0.05, 0.0]))
    rng = np.random.default_rng(0)
    points, _ = segment_object(SimCamera(world).render(T, rng).points, None, rng)
    path = write_cloud(tmp_path / "visual.pcd", points @ T[:3, :3].T + T[:3, 3])  # the object in the base frame
    box, source = resolve_box(SessionConfig().replace(grid__visual_cloud=str(path), table__height=0.0), None)
    assert source == "cloud"
    low, high = placed.world_bounds()
    np.testing.assert_allclose(box.xy_min, low[:2], atol=0.004)
    np.testing.assert_allclose(box.xy_max, high[:2], atol=0.004)
    assert box.top_z == pytest.approx(high[2], abs=0.003)
