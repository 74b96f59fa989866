"""Modality-aware processing: what each sensor's frame says about the object, and the tactile partiality.

The seed's setting gives the recognizer two facts beyond the points:

- a visual cloud is expressed in its camera's frame, so the sensor is at the origin;
- a tactile cloud is expressed in the robot base frame with +z up, and the skin came from +z.

Objects lie on a table. For a visual cloud the table's normal (the object's *up*) is not
known, but a camera looks down on the table, and the objects are wider than they are high,
so the up direction is the dominant surface normal of the visible points, oriented toward
the sensor (:func:`estimate_up`). Expressed in an *up frame* (:func:`up_frame`: up -> +z,
the origin at the cloud's centroid), both modalities then share one physical convention:
+z points from the object toward the sensor. Normals oriented toward +z in that frame are
"out of the touched/seen surface" in both modalities.

A skin pressing along -z only reaches the object's upper envelope: where a press lands,
the skin (a ``footprint`` x ``footprint`` square, 5 cm for the seed's 6x6 modules) stops on
the highest point under it and its modules feel only the surface within a compliance
``depth`` of that. A point of the surface is touchable if some press covering it feels it:
its height is within ``depth`` of the lowest of the window maxima over the windows that
contain it, which is the morphological grey *closing* of the height map by the skin's
square (:func:`touchable_mask`). :func:`simulate_touch` applies this to a visual cloud in
its up frame: walls, the inside of rings and trays, and anything under an overhang go,
as they do for the skin.

A tactile point is the centre of a module that felt the object, and a module at an edge
feels it while its centre is off the object: the tactile outline is the touched region
dilated by up to half a module (8.33 mm modules: ~4 mm). :func:`dilate_by_modules`
applies the same dilation to a touched visual cloud.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import ndimage

from recognition.errors import RecognitionError
from recognition.normals import estimate_normals

Sensor = Literal["camera", "skin"]
SENSORS: tuple[str, ...] = ("camera", "skin")


class ModalityError(RecognitionError):
    """A modality-aware step cannot be applied (unknown sensor, too few points, bad parameter)."""


def _cloud(points: np.ndarray, what: str, min_points: int = 3) -> np.ndarray:
    cloud = np.asarray(points, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise ModalityError(f"{what}: expected an (N, 3) cloud, got shape {cloud.shape}")
    if len(cloud) < min_points:
        raise ModalityError(f"{what}: needs at least {min_points} points, got {len(cloud)}")
    if not np.isfinite(cloud).all():
        raise ModalityError(f"{what}: cloud has non-finite points")
    return cloud


def smallest_axis(points: np.ndarray) -> np.ndarray:
    """Unit direction of least spread of the cloud (its dominant plane's normal), sign arbitrary."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return vt[-1]


def estimate_up(
    points: np.ndarray,
    sensor: Sensor = "camera",
    *,
    normal_radius: float = 0.01,
    cone_deg: float = 25.0,
    iterations: int = 5,
) -> np.ndarray:
    """Unit up direction of the table an object lies on, in the cloud's frame.

    Parameters
    ----------
    points : (N, 3) array
        Cloud in metres.
    sensor : {"camera", "skin"}
        ``"skin"``: the cloud is in the robot base frame, whose +z is up (returned as is).
        ``"camera"``: the cloud is in the camera frame (sensor at the origin). Up is the
        dominant direction of the surface normals oriented toward the sensor: starting
        from the smallest principal axis (turned toward the sensor), it is refined as the
        mean of the normals within ``cone_deg`` of the current estimate, ``iterations``
        times, so that visible side walls (which tilt the principal axes) do not count.
    normal_radius : float
        Neighbourhood radius of the normals (m).

    Raises
    ------
    ModalityError
        On an unknown sensor or a degenerate cloud.
    """
    if sensor == "skin":
        return np.array([0.0, 0.0, 1.0])
    if sensor != "camera":
        raise ModalityError(f"unknown sensor {sensor!r}; expected one of {', '.join(SENSORS)}")
    cloud = _cloud(points, "estimate_up")
    toward_sensor = -cloud.mean(axis=0)
    up = smallest_axis(cloud)
    if up @ toward_sensor < 0:
        up = -up
    normals = estimate_normals(cloud, normal_radius, orientation="viewpoint", viewpoint=(0.0, 0.0, 0.0))
    normals = normals[np.isfinite(normals).all(axis=1)]
    if len(normals) == 0:
        return up
    return refine_by_cone(normals, up, cone_deg, iterations)


def refine_by_cone(normals: np.ndarray, up: np.ndarray, cone_deg: float, iterations: int) -> np.ndarray:
    """The mean of the unit ``normals`` within ``cone_deg`` of ``up``, recentred ``iterations`` times (a mode finder)."""
    cos_cone = np.cos(np.radians(cone_deg))
    for _ in range(iterations):
        inside = normals @ up >= cos_cone
        if inside.sum() < 3:
            break
        mean = normals[inside].sum(axis=0)
        up = mean / np.linalg.norm(mean)
    return up


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) taking the unit vector ``up`` to +z by the shortest arc."""
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(u, z)
    s, c = np.linalg.norm(axis), float(u @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def up_frame(points: np.ndarray, sensor: Sensor = "camera", **up_options: float) -> np.ndarray:
    """The cloud expressed with its estimated up along +z, centred on its centroid (N, 3)."""
    cloud = _cloud(points, "up_frame")
    R = rotation_to_z(estimate_up(cloud, sensor, **up_options))  # type: ignore[arg-type]
    return (cloud - cloud.mean(axis=0)) @ R.T


def touchable_mask(points_up: np.ndarray, *, footprint: float = 0.05, depth: float = 0.003, cell: float = 0.0025) -> np.ndarray:
    """Which points of an up-frame cloud a skin pressing along -z could feel, (N,) bool.

    Parameters
    ----------
    points_up : (N, 3) array
        Cloud with up along +z (m).
    footprint : float
        Side of the skin's square pad (m); 5 cm for the seed's 6x6 modules.
    depth : float
        Compliance depth below the highest point under the pad that the modules still feel (m).
    cell : float
        Height-map resolution (m).
    """
    cloud = _cloud(points_up, "touchable_mask", min_points=1)
    if not (footprint > 0 and depth >= 0 and cell > 0):
        raise ModalityError(f"footprint and cell must be positive, depth non-negative; got {footprint}, {depth}, {cell}")
    xy = cloud[:, :2]
    origin = xy.min(axis=0)
    index = np.floor((xy - origin) / cell).astype(np.int64)
    pad = int(np.ceil(footprint / cell))
    index += pad
    shape = tuple(index.max(axis=0) + pad + 1)
    floor = float(cloud[:, 2].min())
    heights = np.full(shape, floor)  # empty cells: the table, at most as high as the lowest point seen
    np.maximum.at(heights, (index[:, 0], index[:, 1]), cloud[:, 2])
    window = max(1, int(round(footprint / cell)))
    closed = ndimage.grey_closing(heights, size=(window, window), mode="nearest")
    return cloud[:, 2] >= closed[index[:, 0], index[:, 1]] - depth


def simulate_touch(
    points: np.ndarray,
    sensor: Sensor = "camera",
    *,
    footprint: float = 0.05,
    depth: float = 0.003,
    cell: float = 0.0025,
    min_points: int = 10,
) -> np.ndarray:
    """What a skin pressing from above could feel of a cloud, in the cloud's up frame (M, 3).

    The cloud is turned into its up frame (:func:`up_frame`), and only its touchable points
    are kept (:func:`touchable_mask`). If fewer than ``min_points`` remain (a degenerate
    estimate), the whole up-frame cloud is returned: the step never destroys a cloud.
    """
    aligned = up_frame(points, sensor)
    keep = touchable_mask(aligned, footprint=footprint, depth=depth, cell=cell)
    if keep.sum() < min_points:
        return aligned
    return aligned[keep]


def dilate_by_modules(points_up: np.ndarray, *, radius: float = 0.003, cell: float = 0.0025) -> np.ndarray:
    """An up-frame cloud plus the points a module centred up to ``radius`` off its outline would report, (M, 3).

    The cloud's height map (``cell``) is dilated by a square of half-side ``radius`` (grey
    dilation: a module reports the highest surface under it); every newly covered cell adds
    one point at its centre and dilated height. ``radius = 0`` returns the cloud unchanged.
    """
    cloud = _cloud(points_up, "dilate_by_modules", min_points=1)
    if not (radius >= 0 and cell > 0):
        raise ModalityError(f"radius must be non-negative and cell positive; got {radius}, {cell}")
    half = int(round(radius / cell))
    if half == 0:
        return cloud.copy()
    origin = cloud[:, :2].min(axis=0) - (half + 1) * cell
    index = np.floor((cloud[:, :2] - origin) / cell).astype(np.int64)
    shape = tuple(index.max(axis=0) + half + 2)
    heights = np.full(shape, -np.inf)
    np.maximum.at(heights, (index[:, 0], index[:, 1]), cloud[:, 2])
    dilated = ndimage.grey_dilation(heights, size=(2 * half + 1, 2 * half + 1), mode="constant", cval=-np.inf)
    new = np.isfinite(dilated) & ~np.isfinite(heights)
    ij = np.argwhere(new)
    added = np.column_stack([origin + (ij + 0.5) * cell, dilated[new]])
    return np.vstack([cloud, added])
