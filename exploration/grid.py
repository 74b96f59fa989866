"""Grid planning: where the skin presses.

A vertex is a **skin-centre position** in the base frame's x-y plane: at a vertex the
centre of the 5 x 5 cm sensing surface is above (x, y), so the 36 modules sample the
square of +-20.8 mm around it. Vertices cover the object's box with the grid step
(default 1 cm, the paper's), the grid centred in the box, the first and last vertex of
a row no farther than half a step inside the box edges. Consecutive vertices overlap
most of the skin's footprint, so every part of the surface is pressed many times
by different modules.

Order is serpentine (boustrophedon): rows along x, one row after the other along y,
every other row reversed, so the arm never travels back across the box; or ``active``,
coarse to fine over the same vertices, for anytime recognition (docs/anytime.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.arm.base import TOOL_DOWN, SafetyLimits, pose
from exploration.errors import PlanError


@dataclass(frozen=True)
class Box:
    """The object's region: x-y box in the base frame and the object's top height, metres."""

    xy_min: tuple[float, float]
    xy_max: tuple[float, float]
    top_z: float

    def grown(self, margin: float) -> Box:
        return Box(
            (self.xy_min[0] - margin, self.xy_min[1] - margin),
            (self.xy_max[0] + margin, self.xy_max[1] + margin),
            self.top_z,
        )


@dataclass(frozen=True)
class GridPlan:
    """The planned vertices and heights of a session.

    Attributes
    ----------
    vertices : (M, 2) float64
        Skin-centre x, y of every vertex in exploration order, metres, base frame.
    rows, cols : (M,) int
        Grid indices of every vertex.
    approach_z : float
        Height of the skin's sensing surface while travelling and before a press, metres.
    lowest_z : float
        Lowest the sensing surface may go (approach_z - max_depth), metres.
    box : Box
        The box the grid covers.
    step : float
        Grid step, metres.
    """

    vertices: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    approach_z: float
    lowest_z: float
    box: Box
    step: float

    def __len__(self) -> int:
        return len(self.vertices)

    def skin_target(self, index: int, z: float) -> np.ndarray:
        """Skin-centre position ``(3,)`` above vertex ``index`` at height ``z``, metres."""
        x, y = self.vertices[index]
        return np.array([x, y, z])

    def to_dict(self) -> dict[str, object]:
        return {
            "vertices": self.vertices.tolist(),
            "rows": self.rows.tolist(),
            "cols": self.cols.tolist(),
            "approach_z": self.approach_z,
            "lowest_z": self.lowest_z,
            "box": {"xy_min": list(self.box.xy_min), "xy_max": list(self.box.xy_max), "top_z": self.box.top_z},
            "step": self.step,
        }

    @classmethod
    def from_dict(cls, data: dict) -> GridPlan:
        box = data["box"]
        return cls(
            vertices=np.asarray(data["vertices"], dtype=np.float64).reshape(-1, 2),
            rows=np.asarray(data["rows"], dtype=np.int64),
            cols=np.asarray(data["cols"], dtype=np.int64),
            approach_z=float(data["approach_z"]),
            lowest_z=float(data["lowest_z"]),
            box=Box(tuple(box["xy_min"]), tuple(box["xy_max"]), float(box["top_z"])),  # type: ignore[arg-type]
            step=float(data["step"]),
        )


#: vertex orders of a plan; ``vtac explore --strategy grid`` is serpentine, ``--strategy active`` is active
ORDERS = ("serpentine", "raster", "active")
STRATEGY_ORDERS = {"grid": "serpentine", "active": "active"}


def _axis(low: float, high: float, step: float) -> np.ndarray:
    """Grid coordinates over [low, high]: as many steps as fit, centred in the interval."""
    width = high - low
    count = int(np.floor(width / step + 1e-9)) + 1
    start = low + (width - (count - 1) * step) / 2.0
    return start + step * np.arange(count)


def plan_grid(
    box: Box,
    step: float = 0.01,
    clearance: float = 0.02,
    max_depth: float = 0.08,
    order: str = "serpentine",
    floor_z: float | None = None,
) -> GridPlan:
    """Plan the vertices over a box.

    Parameters
    ----------
    box : Box
        The object's region, metres, base frame.
    step : float
        Grid step, metres.
    clearance : float
        Height of the sensing surface above ``box.top_z`` while travelling, metres.
    max_depth : float
        How far below the approach height a press may go looking for a contact, metres.
    order : {"serpentine", "raster", "active"}
        Vertex order; ``active`` is coarse to fine (:func:`recognition.anytime.press_order`), what
        ``vtac explore --strategy active`` presses: the same vertices and heights, so the same safety checks.
    floor_z : float, optional
        Never plan the sensing surface below this height (e.g. a few mm under a known table), metres.

    Raises
    ------
    PlanError
        If the box is empty or inverted, or the step is not positive.
    """
    if step <= 0:
        raise PlanError(f"grid step must be > 0 m, got {step}")
    (x0, y0), (x1, y1) = box.xy_min, box.xy_max
    if not (np.isfinite([x0, y0, x1, y1, box.top_z]).all() and x1 >= x0 and y1 >= y0):
        raise PlanError(f"invalid box {box.xy_min} .. {box.xy_max} (top {box.top_z} m)")
    xs, ys = _axis(x0, x1, step), _axis(y0, y1, step)
    vertices, rows, cols = [], [], []
    if order not in ORDERS:
        raise PlanError(f"unknown grid order {order!r}")
    for row, y in enumerate(ys):
        col_order = range(len(xs))
        if order == "serpentine" and row % 2 == 1:
            col_order = range(len(xs) - 1, -1, -1)
        for col in col_order:
            vertices.append((xs[col], y))
            rows.append(row)
            cols.append(col)
    approach_z = box.top_z + clearance
    permutation = np.arange(len(vertices))
    if order == "active":
        from recognition.anytime import press_order  # loads scikit-learn: only the active order needs it

        # The same vertices, coarse to fine (recognition.anytime): the first presses span the object.
        permutation = press_order(np.asarray(rows), np.asarray(cols), "active")
    return GridPlan(
        vertices=np.asarray(vertices, dtype=np.float64).reshape(-1, 2)[permutation],
        rows=np.asarray(rows, dtype=np.int64)[permutation],
        cols=np.asarray(cols, dtype=np.int64)[permutation],
        approach_z=approach_z,
        lowest_z=approach_z - max_depth if floor_z is None else max(approach_z - max_depth, floor_z),
        box=box,
        step=step,
    )


def box_from_cloud(points: np.ndarray, margin: float = 0.0, table_height: float | None = None) -> Box:
    """Estimate the object's box from a visual cloud of it in the base frame.

    Points within 3 mm of a known table height are ignored (a segmented visual cloud
    often keeps a rim of table points); the top is the cloud's 99th percentile height,
    robust to a few outliers of a depth sensor.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if table_height is not None:
        points = points[points[:, 2] > table_height + 0.003]
    if len(points) < 3:
        raise PlanError("visual cloud has too few object points to estimate a box")
    low = np.percentile(points[:, :2], 0.5, axis=0)
    high = np.percentile(points[:, :2], 99.5, axis=0)
    top = float(np.percentile(points[:, 2], 99.0))
    return Box((float(low[0]), float(low[1])), (float(high[0]), float(high[1])), top).grown(margin)


def ee_pose_for_skin(skin_position: np.ndarray, T_ee_skin: np.ndarray) -> np.ndarray:
    """End-effector pose (tool down) that puts the skin-frame origin at ``skin_position`` (base frame, m)."""
    ee_position = np.asarray(skin_position, dtype=np.float64) - TOOL_DOWN @ T_ee_skin[:3, 3]
    return pose(ee_position, TOOL_DOWN)


def check_workspace(plan: GridPlan, limits: SafetyLimits, T_ee_skin: np.ndarray) -> None:
    """Refuse a plan any of whose poses (approach and deepest press) leaves the arm's workspace.

    Raises
    ------
    PlanError
        Naming the first vertex outside, with its position.
    """
    low, high = np.asarray(limits.workspace_min), np.asarray(limits.workspace_max)
    for index in range(len(plan)):
        for z in (plan.approach_z, plan.lowest_z):
            ee = ee_pose_for_skin(plan.skin_target(index, z), T_ee_skin)[:3, 3]
            if np.any(ee < low) or np.any(ee > high):
                raise PlanError(
                    f"vertex {index} at ({ee[0]:.3f}, {ee[1]:.3f}, {ee[2]:.3f}) m is outside the workspace "
                    f"{tuple(low.tolist())} .. {tuple(high.tolist())} m"
                )
