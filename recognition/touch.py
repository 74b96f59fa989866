"""From any cloud to what a skin feels: the table frame, the up direction, and a virtual exploration.

The bridge between the modalities is built on facts of the cell, not on a benchmark:

- both sensors look at an object resting on a table; in the **table frame** (+z up, the table
  at z = 0, x-y in the table plane) a point's z is its height above the table, in metres, for
  either sensor (:func:`table_frame`). The frame comes from the cloud's geometry sidecar
  (:mod:`recognition.geometry`) when present; otherwise the up direction of a camera cloud is
  estimated (:func:`estimate_up_robust`) and the table put under its lowest points, and a
  tactile cloud is taken in a base frame with +z up and the table at z = 0.
- a skin of ``rows`` x ``cols`` modules ``pitch`` apart, pressed along -z at the vertices of a
  grid of ``step`` over the object, stops on the highest surface under its modules, and the
  modules whose surface lies within a *compliance depth* of that report, each as a point at
  its centre at the height of the pressed skin; table contacts are filtered out. That is what
  :func:`virtual_exploration` does to the height map of a visual cloud, so that training sees
  clouds shaped like tactile ones (the module lattice, the upper envelope only, the outline
  dilated by the modules at its edge).

The compliance depth is how far below the highest contact a module still reaches the contact
threshold: a few tenths of a millimetre for a firm skin and a force-capped press, a few
millimetres for a soft one pressed by depth. It depends on the skin's stiffness and the press
policy, which a recognizer need not know exactly: the descriptor draws it per cloud from a
range (:class:`TouchShape` in :mod:`recognition.shape`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from recognition.errors import RecognitionError
from recognition.geometry import CloudGeometry, PressPolicy, SkinGeometry
from recognition.modality import refine_by_cone
from recognition.normals import estimate_normals


class TouchError(RecognitionError):
    """A cloud cannot be brought to the table frame or explored virtually (too few points, degenerate)."""


#: points lower than this above the table are the table's (m): the sessions' height filter keeps 0.3 mm + compression
TABLE_BAND = 0.001
#: minimum points of a camera cloud for the table frame and the virtual exploration
MIN_POINTS = 10
#: minimum points of a tactile cloud: a post narrower than the skin is felt by as few as 3 or 4 modules
MIN_TACTILE_POINTS = 3


def _checked(points: np.ndarray, what: str, min_points: int = MIN_POINTS) -> np.ndarray:
    cloud = np.asarray(points, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise TouchError(f"{what}: expected an (N, 3) cloud, got shape {cloud.shape}")
    if len(cloud) < min_points:
        raise TouchError(f"{what}: needs at least {min_points} points, got {len(cloud)}")
    if not np.isfinite(cloud).all():
        raise TouchError(f"{what}: cloud has non-finite points")
    return cloud


def estimate_up_robust(
    points: np.ndarray, *, normal_radius: float = 0.01, cone_deg: float = 20.0, iterations: int = 6
) -> np.ndarray:
    """Up direction of the table under a camera-frame cloud (sensor at the origin, x right, y down, z forward).

    The camera looks down on the table and is held upright (small roll): in its optical frame the
    up direction is ``(~0, -cos e, -sin e)`` for an elevation ``e`` above the table. The faces a camera
    sees of an object on a table are its top (normal = up) and walls whose normals are horizontal:
    the walls facing the camera have normals ``(~0, +sin e, -cos e)`` (pointing down the image),
    the side walls ``(+-1, ~0, ~0)``. Among the normals oriented toward the sensor, only those
    pointing up the image (``n_y < 0.15``) within 60 degrees of the image's vertical plane
    (``|n_x| < 0.5``) can be the top's; their dominant direction is found by cone refinement, as
    :func:`recognition.modality.estimate_up` does over all normals. Tall boxes seen from low
    elevations, whose walls outnumber their top, keep their true up this way.

    Falls back to the smallest principal axis turned toward the sensor when no normal qualifies.
    """
    cloud = _checked(points, "estimate_up_robust")
    toward_sensor = -cloud.mean(axis=0)
    normals = estimate_normals(cloud, normal_radius, orientation="viewpoint", viewpoint=(0.0, 0.0, 0.0))
    normals = normals[np.isfinite(normals).all(axis=1)]
    candidates = normals[(normals[:, 1] < 0.15) & (np.abs(normals[:, 0]) < 0.5)] if len(normals) else normals
    if len(candidates) < 3:
        centred = cloud - cloud.mean(axis=0)
        up = np.linalg.svd(centred, full_matrices=False)[2][-1]
        return up if up @ toward_sensor >= 0 else -up
    up = candidates.mean(axis=0)
    return refine_by_cone(candidates, up / np.linalg.norm(up), cone_deg, iterations)


def _plane_basis(up: np.ndarray) -> np.ndarray:
    """Rows (e1, e2, up): an orthonormal basis whose third vector is ``up``."""
    up = up / np.linalg.norm(up)
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, up)
    e1 /= np.linalg.norm(e1)
    return np.vstack([e1, np.cross(up, e1), up])


def table_frame(points: np.ndarray, geometry: CloudGeometry | None = None, sensor: str | None = None) -> np.ndarray:
    """The cloud with +z up and the table at z = 0 (x-y centred on the cloud), ``(N, 3)`` metres.

    ``sensor`` ("camera" or "skin") says which convention a cloud without a table plane follows;
    a geometry's own sensor wins. Points more than 1 cm below the table are dropped (they are
    not on the object: noise or the table's edge).
    """
    sensor = (geometry.sensor if geometry is not None and geometry.sensor else None) or sensor or "camera"
    cloud = _checked(points, "table_frame", MIN_TACTILE_POINTS if sensor == "skin" else MIN_POINTS)
    if geometry is not None and geometry.has_table:
        up, offset = np.asarray(geometry.up, dtype=np.float64), float(geometry.table_offset)  # type: ignore[arg-type]
    elif sensor == "skin":
        up, offset = np.array([0.0, 0.0, 1.0]), 0.0
    elif sensor == "camera":
        up = estimate_up_robust(cloud)
        # Without its plane the table is under the lowest points: the walls a camera sees reach down to it.
        offset = -float(np.percentile(cloud @ up, 1.0))
    else:
        raise TouchError(f"unknown sensor {sensor!r}; expected camera or skin")
    basis = _plane_basis(up)
    local = cloud @ basis.T
    local[:, 2] += offset
    local = local[local[:, 2] > -0.01]
    least = MIN_TACTILE_POINTS if sensor == "skin" else MIN_POINTS
    if len(local) < least:
        raise TouchError(f"table_frame: fewer than {least} points above the table")
    local[:, :2] -= local[:, :2].mean(axis=0)
    return local


def _axis(low: float, high: float, step: float) -> np.ndarray:
    """Grid coordinates over [low, high] as the exploration plans them: as many steps as fit, centred."""
    width = high - low
    count = int(math.floor(width / step + 1e-9)) + 1
    return low + (width - (count - 1) * step) / 2.0 + step * np.arange(count)


#: the nominal pad law of a module: force = PAD_STIFFNESS * compression ** 1.5 (Hertz contact of a silicone pad), N/m^1.5
PAD_STIFFNESS = 1.1e5


def press_plane(
    surface: np.ndarray, policy: PressPolicy, beta: float, stiffness: float = PAD_STIFFNESS, iterations: int = 40
) -> np.ndarray:
    """Height (m) where each press's skin plane stops, ``(V,)``, from the surface under its modules ``(V, K)``.

    The skin descends on the highest surface; each module's pad pushes back with
    ``stiffness * compression ** 1.5``. The press ends at the first of the policy's conditions (the
    skin's total force, one module's force, or the arm's force balance once its setpoint has
    travelled ``extra_depth`` past the first contact through the Cartesian stiffness ``stiffness_z``).
    Each condition holds more as the plane goes lower, so a bisection finds the highest plane where one does.
    """
    top = surface.max(axis=1)
    first = top - (beta / stiffness) ** (2.0 / 3.0)  # a module reaches beta here: the first contact
    high, low = first.copy(), top - 0.03

    def reached(z: np.ndarray) -> np.ndarray:
        force = stiffness * np.maximum(surface - z[:, None], 0.0) ** 1.5
        total = force.sum(axis=1)
        done = np.zeros(len(z), dtype=bool)
        if policy.total_force is not None:
            done |= total >= policy.total_force
        if policy.module_force_max is not None:
            done |= force.max(axis=1) >= policy.module_force_max
        if policy.extra_depth is not None:
            done |= total >= policy.stiffness_z * (z - (first - policy.extra_depth))
        return done

    for _ in range(iterations):
        middle = (high + low) / 2
        hit = reached(middle)
        low = np.where(hit, middle, low)
        high = np.where(hit, high, middle)
    return np.minimum(low, first)


@dataclass(frozen=True)
class VirtualPresses:
    """A virtual exploration press by press (:func:`virtual_presses`).

    Attributes
    ----------
    points : (M, 3) array
        What the skin felt, table frame (m): :func:`virtual_exploration`'s cloud.
    press : (M,) int array
        The vertex each point was felt at, an index into ``vertices``.
    vertices : (V, 2) array
        Every planned vertex of the grid (skin centres, table frame, m), those that felt nothing included;
        vertex ``i * len(ys) + j`` is at ``(xs[i], ys[j])``.
    shape : (int, int)
        Grid columns (along x) and rows (along y).
    """

    points: np.ndarray
    press: np.ndarray
    vertices: np.ndarray
    shape: tuple[int, int]


def virtual_exploration(points_table: np.ndarray, **options: Any) -> np.ndarray:
    """What a skin would feel of a table-frame cloud on a grid, ``(M, 3)`` points in the table frame.

    The points of :func:`virtual_presses` (same parameters), without saying which press felt them.
    """
    return virtual_presses(points_table, **options).points


def _pad_height_map(
    xy: np.ndarray, z: np.ndarray, low: np.ndarray, high: np.ndarray, reach: float, pad: float, cell: float
) -> tuple[np.ndarray, np.ndarray]:
    """The highest surface under a pad centred on each cell of a height map over ``low``-``high`` grown by ``reach``,
    and the map's origin (its lower corner)."""
    origin = low - reach - cell
    shape = tuple(np.ceil((high - low + 2 * (reach + cell)) / cell).astype(int) + 1)
    index = np.floor((xy - origin) / cell).astype(np.int64)
    inside = (index >= 0).all(axis=1) & (index[:, 0] < shape[0]) & (index[:, 1] < shape[1])
    # Mean height per cell, the table wherever nothing was seen; a 3 x 3 median then takes out the depth noise's
    # outliers (+-1.5 mm at 1 m for an Xtion), which the pads' maximum below would otherwise pick.
    sums, counts = np.zeros(shape), np.zeros(shape)
    np.add.at(sums, (index[inside, 0], index[inside, 1]), np.maximum(z[inside], 0.0))
    np.add.at(counts, (index[inside, 0], index[inside, 1]), 1.0)
    heights = ndimage.median_filter(np.divide(sums, counts, out=np.zeros(shape), where=counts > 0), size=3, mode="constant")
    window = max(1, int(round(pad / cell)) + 1)
    return ndimage.maximum_filter(heights, size=window, mode="constant", cval=0.0), origin


def _under_modules(under_pad: np.ndarray, origin: np.ndarray, modules: np.ndarray, cell: float) -> np.ndarray:
    """``(V, K)``: the highest surface under each module of each press (``modules``: (V, K, 2) positions)."""
    shape = under_pad.shape
    mi = np.floor((modules - origin) / cell).astype(np.int64)
    mi[..., 0] = np.clip(mi[..., 0], 0, shape[0] - 1)
    mi[..., 1] = np.clip(mi[..., 1], 0, shape[1] - 1)
    return under_pad[mi[..., 0], mi[..., 1]]


def virtual_presses(
    points_table: np.ndarray,
    *,
    skin: SkinGeometry | None = None,
    step: float = 0.01,
    policy: PressPolicy | None = None,
    stiffness: float = PAD_STIFFNESS,
    report_margin: float = 1.1,
    yaw: float = 0.0,
    cell: float = 0.002,
    pad: float = 0.004,
    flat_tolerance: float = 0.0015,
) -> VirtualPresses:
    """What ``skin`` would feel of a table-frame cloud on a grid of ``step``, press by press.

    Parameters
    ----------
    points_table : (N, 3) array
        The visual surface, z = height above the table (m).
    skin : SkinGeometry
        Module layout and contact threshold (default: the seed's 6 x 6 modules over 5 x 5 cm, 0.8 N).
    step : float
        Grid step (m); the grid covers the object's box, centred, as ``vtac explore`` plans it.
    policy : PressPolicy
        How each press ends (default: ``vtac explore``'s).
    stiffness : float
        The modules' pad stiffness (N/m^1.5), see :func:`press_plane`.
    report_margin : float
        A module reports when its force reaches ``report_margin * beta``: a real module at the
        threshold reports or not with the noise, so a margin keeps the marginal ones out (on a
        flat contact under the whole skin, 30 N over 36 modules is 0.83 N a module).
    yaw : float
        The grid's orientation relative to the cloud's x axis (rad).
    cell : float
        Height-map resolution (m).
    pad : float
        Side of a module's contact pad (m): a module feels the highest surface under it.
    flat_tolerance : float
        Surfaces under a press within this of its highest are taken as level with it (m): a depth
        camera's noise (about 1.5 mm at 1 m) makes a flat face look bumpy, and on bumps the
        press's force would gather on a few modules that a real flat face shares among all.

    Raises
    ------
    TouchError
        If the cloud has too few points, or nothing in it stands above the table.
    """
    cloud = _checked(points_table, "virtual_exploration")
    if not (step > 0 and cell > 0 and pad >= 0 and stiffness > 0 and report_margin > 0):
        raise TouchError("virtual_exploration: step, cell, stiffness and margin must be positive, pad non-negative")
    skin, policy = skin or SkinGeometry(), policy or PressPolicy()
    c, s = math.cos(yaw), math.sin(yaw)
    xy = cloud[:, :2] @ np.array([[c, -s], [s, c]])
    z = cloud[:, 2]
    above = z > TABLE_BAND
    if above.sum() < 3:
        raise TouchError("virtual_exploration: nothing stands above the table")
    low, high = xy[above].min(axis=0), xy[above].max(axis=0)
    under_pad, origin = _pad_height_map(xy, z, low, high, np.max(np.abs(skin.module_offsets())) + pad, pad, cell)
    xs, ys = _axis(low[0], high[0], step), _axis(low[1], high[1], step)
    vx, vy = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.column_stack([vx.ravel(), vy.ravel()])
    modules = vertices[:, None, :] + skin.module_offsets()[None, :, :]  # (V, K, 2)
    surface = _under_modules(under_pad, origin, modules, cell)
    touching = surface.max(axis=1) > TABLE_BAND
    surface, modules = surface[touching], modules[touching]
    if len(surface) == 0:
        raise TouchError("virtual_exploration: no press reached the object")
    top = surface.max(axis=1, keepdims=True)
    surface = np.where(surface >= top - flat_tolerance, top, surface)
    plane = press_plane(surface, policy, skin.beta, stiffness)
    force = stiffness * np.maximum(surface - plane[:, None], 0.0) ** 1.5
    report = (force >= report_margin * skin.beta) & (surface > TABLE_BAND)
    felt = np.column_stack([modules[report], np.broadcast_to(plane[:, None], surface.shape)[report]])
    if len(felt) == 0:
        raise TouchError("virtual_exploration: no module felt the object")
    back = np.array([[c, s], [-s, c]])
    felt[:, :2] = felt[:, :2] @ back
    press = np.broadcast_to(np.nonzero(touching)[0][:, None], report.shape)[report]
    return VirtualPresses(felt, np.ascontiguousarray(press, dtype=np.int64), vertices @ back, (len(xs), len(ys)))
