"""What a session needs before its first motion: the calibrations, the table, the box over the object, the plan.

The grid is planned over the user's box, the visual cloud's, or the camera's view of the object mapped through the
camera pose the cell calibration measured (else its nominal mounting); the table comes from the configuration,
the cell calibration or, without either, RANSAC on the cloud.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from calibration.cell import CellCalibration
from calibration.errors import NotCalibratedError
from calibration.model import SkinCalibration
from drivers.arm.base import TOOL_DOWN
from drivers.camera.segmentation import SegmentationError, segment_object
from drivers.skin.base import DEFAULT_T_EE_SKIN
from exploration.config import SessionConfig
from exploration.devices import Devices
from exploration.errors import PlanError
from exploration.grid import Box, GridPlan, box_from_cloud, plan_grid
from recognition.clouds import load_points

FLOOR_BELOW_TABLE = 0.005  # presses may end this far below a known table top (pad compression), metres


def load_calibration(path: str | None, serial_number: str | None) -> SkinCalibration | None:
    """The skin's calibration file, checked against the skin's serial number (None without a file)."""
    if path is None:
        return None

    calibration = SkinCalibration.load(path, expected_serial=serial_number)
    calibration.require_usable_forces(str(path))  # before any motion: it would report no contact anywhere
    return calibration


def calibration_from_record(record: dict[str, Any]) -> SkinCalibration | None:
    """The calibration a session recorded verbatim (None when it ran without one)."""
    content = record.get("content")
    if not content:
        return None

    return SkinCalibration.from_dict(json.loads(content), source=record.get("source") or "session")


def load_cell(config: SessionConfig, cell: str, skin_serial: str | None) -> tuple[SessionConfig, Any | None]:
    """The configuration with the cell calibration's table plane recorded in ``table.plane``, and the cell
    calibration (:class:`calibration.cell.CellCalibration`, None without ``cell_calibration``).

    The plane is not taken when the configuration already knows the table (``table.height`` or
    ``table.plane``). A cell calibration of another cell or skin, or one with neither a table plane nor a
    camera pose, is an error before any motion.
    """
    if config.cell_calibration is None:
        return config, None

    calibration = CellCalibration.load(config.cell_calibration, expected_cell=cell, expected_skin=skin_serial)
    if calibration.table is None and calibration.camera is None:
        raise NotCalibratedError(
            f"{config.cell_calibration}: neither a table plane nor a camera pose (run `vtac calibrate table` first)"
        )
    plane = calibration.table
    if plane is not None and config.table.height is None and config.table.plane is None:
        config = config.replace(table__plane=(*(float(v) for v in plane.normal), float(plane.offset)))
    return config, calibration


def skin_mounting(calibration: SkinCalibration | None) -> np.ndarray:
    """``T_ee_skin`` (4, 4): the calibration's mounting, else the nominal one."""
    return np.asarray(DEFAULT_T_EE_SKIN if calibration is None else calibration.T_ee_skin, dtype=np.float64)


def table_method(config: SessionConfig) -> str:
    """Where the table filter's plane comes from: ``calibration``, ``config`` or ``ransac``."""
    if config.table.plane is not None and config.cell_calibration is not None:
        return "calibration"
    if config.table.plane is not None or config.table.height is not None:
        return "config"
    return "ransac"


TABLE_NOTES = {
    "ransac": "no table calibration and no table.height: the table plane was fitted to the contacts by RANSAC",
}


def table_height_under(config: SessionConfig, xy_min: Sequence[float], xy_max: Sequence[float]) -> float | None:
    """The highest table z over a base-frame rectangle (m), from ``table.plane`` or ``table.height``."""
    table = config.table
    if table.plane is not None:
        nx, ny, nz, d = table.plane
        corners = [(x, y) for x in (xy_min[0], xy_max[0]) for y in (xy_min[1], xy_max[1])]
        return max(-(d + nx * x + ny * y) / nz for x, y in corners)
    return table.height


# A camera sees less of an object than is there (its lowest rim merges into the table's noise margin, and
# the far side may be hidden): a camera-planned box is grown by this much on every side, metres.
CAMERA_PLAN_MARGIN = 0.005


def camera_object_points(devices: Devices, T_base_camera: np.ndarray, seed: int = 0) -> np.ndarray:
    """The object's points in the base frame from one frame of the cell's camera (table removed), mapped
    through the camera pose the cell knows (calibrated, else its nominal mounting)."""
    assert devices.camera is not None
    frame = devices.camera.capture()
    try:
        points, _ = segment_object(frame.points, seed=seed)
    except SegmentationError as exc:
        raise PlanError(f"the cell's camera sees no object to plan over ({exc}); give grid.bbox_min/bbox_max") from None
    T = T_base_camera
    return np.asarray(points @ T[:3, :3].T + T[:3, 3])


def resolve_box(config: SessionConfig, devices: Devices | None, T_base_camera: np.ndarray | None = None) -> tuple[Box, str]:
    """The object's region and where it came from: the configured box (``box``), the visual cloud
    (``cloud``), else what the cell's camera sees (``camera``) through ``T_base_camera`` (default: the
    devices' nominal camera pose)."""
    grid = config.grid
    if T_base_camera is None and devices is not None:
        T_base_camera = devices.T_base_camera
    camera = devices is not None and devices.camera is not None and T_base_camera is not None
    if grid.bbox_min is not None and grid.bbox_max is not None:
        top = grid.top_z
        if top is None:
            if not camera:
                raise PlanError("grid.top_z is needed with a user box (the object's highest point, metres)")
            assert devices is not None and T_base_camera is not None
            top = box_from_cloud(camera_object_points(devices, T_base_camera, config.seed)).top_z
        return Box(grid.bbox_min, grid.bbox_max, float(top)).grown(grid.margin), "box"
    if grid.visual_cloud is not None:
        points = load_points(grid.visual_cloud)
        table = table_height_under(config, points[:, :2].min(axis=0), points[:, :2].max(axis=0)) if len(points) else None
        box = box_from_cloud(points, margin=grid.margin, table_height=table)
        return (box if grid.top_z is None else Box(box.xy_min, box.xy_max, grid.top_z)), "cloud"
    if camera:
        assert devices is not None and T_base_camera is not None
        points = camera_object_points(devices, T_base_camera, config.seed)
        table = table_height_under(config, points[:, :2].min(axis=0), points[:, :2].max(axis=0))
        box = box_from_cloud(points, margin=grid.margin + CAMERA_PLAN_MARGIN, table_height=table)
        return (box if grid.top_z is None else Box(box.xy_min, box.xy_max, grid.top_z)), "camera"
    raise PlanError("no object box: give grid.bbox_min/bbox_max (and top_z) or grid.visual_cloud")


def workspace_floor(limits: Any, T_ee_skin: np.ndarray) -> float:
    """The lowest skin height (base z, m) at which the end effector stays inside the workspace, tool down."""
    ee_above_skin = -float((TOOL_DOWN @ T_ee_skin[:3, 3])[2])
    return float(limits.workspace_min[2]) + 0.001 - ee_above_skin


def make_plan(config: SessionConfig, box: Box, table_height: float | None, floor_z: float | None = None) -> GridPlan:
    """The grid over ``box``; presses end ``FLOOR_BELOW_TABLE`` below a known table, else at ``floor_z``."""
    floor = floor_z if table_height is None else table_height - FLOOR_BELOW_TABLE
    g = config.grid
    return plan_grid(box, step=g.step, clearance=g.clearance, max_depth=config.press.max_depth, order=g.order, floor_z=floor)
