"""The simulated world: a table and rigid objects lying on it, in the robot base frame.

The table is the plane ``z = table_height`` (for contact queries, infinite) and a
finite slab of ``table_size`` (for the camera, so that views show its edge). Objects
are :class:`~drivers.sim.objects.ObjectModel` meshes placed by a pose whose rotation
is about base z (they rest on the table).

Queries
-------
``height_at``
    top-surface height under points (vectorised). Served from a cached raster of
    downward ray casts (``raster_resolution``, default 0.5 mm) with bilinear
    interpolation; ``exact=True`` casts one ray per point instead.
``surface_at``
    height and upward unit surface normal together (what the pads need).
``raycast``
    first hit along rays: distance, normal, which object (-1 = table, -2 = none).
``signed_distance``
    positive outside, negative inside the union of table and objects.

What it does not model: object motion (objects never slide, tip or deform when
pressed), friction with the table, and surfaces that overhang (the height raster
keeps only the topmost surface, which is what a skin pressing from above touches).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import ConfigError
from drivers.sim.objects import ObjectModel, Solid, box

TABLE_ID = -1
NO_HIT = -2


@dataclass
class PlacedObject:
    """An object on the table: its model and the pose of its frame in the base frame."""

    name: str
    model: ObjectModel
    T_base_object: np.ndarray  # (4, 4)

    def world_parts(self) -> list[Solid]:
        R, t = self.T_base_object[:3, :3], self.T_base_object[:3, 3]
        return [(v @ R.T + t, tri) for v, tri in self.model.parts]

    def world_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        vertices = np.vstack([v for v, _ in self.world_parts()])
        return vertices.min(axis=0), vertices.max(axis=0)


@dataclass(frozen=True)
class RayHits:
    distance: np.ndarray  # (N,) metres along the (unit) ray direction, inf when nothing was hit
    normal: np.ndarray  # (N, 3) unit surface normal facing the ray origin, zeros when nothing was hit
    object_index: np.ndarray  # (N,) index into World.objects, TABLE_ID or NO_HIT


@dataclass(frozen=True)
class HeightRaster:
    """Top-surface height and normal on a regular xy grid (cell centres at origin + (i, j) * resolution)."""

    origin: np.ndarray  # (2,) x, y of cell (0, 0)
    resolution: float
    height: np.ndarray  # (ny, nx) metres
    normal: np.ndarray  # (ny, nx, 3) unit, upward


def yaw_pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


class World:
    """Table plus objects; thread-safe for concurrent queries (building caches takes a lock)."""

    def __init__(
        self,
        table_height: float = 0.0,
        table_size: tuple[float, float] = (1.2, 0.8),
        table_centre: tuple[float, float] = (0.55, 0.0),
        raster_resolution: float = 0.0005,
        raster_margin: float = 0.03,
    ) -> None:
        if raster_resolution <= 0 or raster_margin < 0:
            raise ConfigError("raster resolution must be positive and the margin non-negative")
        self.table_height = float(table_height)
        self.table_size = (float(table_size[0]), float(table_size[1]))
        self.table_centre = (float(table_centre[0]), float(table_centre[1]))
        self.raster_resolution = float(raster_resolution)
        self.raster_margin = float(raster_margin)
        self.objects: list[PlacedObject] = []
        self._lock = threading.RLock()
        self._scene: Any = None
        self._geometry_to_object: dict[int, int] = {}
        self._raster: HeightRaster | None = None
        self._top_height: float | None = None
        self._sdf_scenes: list[Any] | None = None

    # ---------------------------------------------------------------------------------------------- editing

    def add(
        self, model: ObjectModel, position: tuple[float, float] = (0.55, 0.0), yaw: float = 0.0, name: str | None = None
    ) -> PlacedObject:
        """Place a model on the table at ``position`` (x, y in metres) rotated by ``yaw`` (radians) about z."""
        placed = PlacedObject(name or model.name, model, yaw_pose(position[0], position[1], self.table_height, yaw))
        with self._lock:
            self.objects.append(placed)
            self._invalidate()
        return placed

    def remove(self, name: str) -> None:
        with self._lock:
            before = len(self.objects)
            self.objects = [o for o in self.objects if o.name != name]
            if len(self.objects) == before:
                raise ConfigError(f"no object named {name!r} in the world")
            self._invalidate()

    def clear(self) -> None:
        with self._lock:
            self.objects = []
            self._invalidate()

    def _invalidate(self) -> None:
        self._scene = None
        self._raster = None
        self._sdf_scenes = None
        self._top_height = None

    def top_height(self) -> float:
        """Height of the highest surface in the world (the table or an object's top), metres."""
        top = self._top_height
        if top is None:
            top = max([self.table_height, *(float(o.world_bounds()[1][2]) for o in self.objects)])
            self._top_height = top
        return top

    def table_solid(self) -> Solid:
        """The table slab as a closed mesh (top face at table_height, 3 cm thick)."""
        return box(self.table_size[0], self.table_size[1], 0.03, centre=self.table_centre, z0=self.table_height - 0.03)

    # ---------------------------------------------------------------------------------------------- ray casts

    def scene(self):  # -> open3d.t.geometry.RaycastingScene
        """The ray-casting scene of table and objects (built once per change)."""
        with self._lock:
            if self._scene is None:
                import open3d as o3d

                scene = o3d.t.geometry.RaycastingScene()
                mapping: dict[int, int] = {}

                def add(solid: Solid, index: int) -> None:
                    v = _tensor(solid[0], np.float32)
                    t = _tensor(solid[1], np.uint32)
                    mapping[int(scene.add_triangles(v, t))] = index

                add(self.table_solid(), TABLE_ID)
                for index, placed in enumerate(self.objects):
                    for part in placed.world_parts():
                        add(part, index)
                self._geometry_to_object = mapping
                self._scene = scene
            return self._scene

    def cast_rays_f32(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fast path of :meth:`raycast` for ``(N, 6)`` float32 rays (origin, unit direction).

        Returns hit distance (inf on a miss), the primitive normal as stored (not
        flipped) and the object index (TABLE_ID, NO_HIT or an index into ``objects``).
        """
        scene = self.scene()
        result = scene.cast_rays(_tensor(rays, np.float32))
        distance = result["t_hit"].numpy()
        normal = result["primitive_normals"].numpy()
        geometry = result["geometry_ids"].numpy().astype(np.int64)
        lookup = np.full(max(self._geometry_to_object) + 2, NO_HIT, dtype=np.int64)
        for gid, index in self._geometry_to_object.items():
            lookup[gid] = index
        object_index = np.where(np.isfinite(distance), lookup[np.clip(geometry, 0, len(lookup) - 1)], NO_HIT)
        return distance, normal, object_index

    def raycast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Exact first hits of rays (origins and directions ``(N, 3)``, directions normalised here)."""

        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        scene = self.scene()
        rays = np.hstack([origins, directions]).astype(np.float32)
        result = scene.cast_rays(_tensor(rays, np.float32))
        distance = result["t_hit"].numpy().astype(np.float64)
        normal = result["primitive_normals"].numpy().astype(np.float64)
        geometry = result["geometry_ids"].numpy().astype(np.int64)
        hit = np.isfinite(distance)
        # Face the normal towards the ray origin: parts are closed and outward-oriented, but a ray may graze.
        flip = np.einsum("ij,ij->i", normal, directions) > 0
        normal[flip] *= -1.0
        normal[~hit] = 0.0
        lookup = np.full(max(self._geometry_to_object) + 2, NO_HIT, dtype=np.int64)
        for gid, index in self._geometry_to_object.items():
            lookup[gid] = index
        object_index = np.where(hit, lookup[np.clip(geometry, 0, len(lookup) - 1)], NO_HIT)
        return RayHits(distance, normal, object_index)

    # ---------------------------------------------------------------------------------------------- heights

    def _surface_exact(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Top surface under points by downward ray casts; the table plane is infinite."""
        n = len(xy)
        # Start the rays just above the highest object: float32 ray casts lose precision far from the origin.
        top = self.top_height() + 0.05
        origins = np.column_stack([xy, np.full(n, top)])
        directions = np.tile([0.0, 0.0, -1.0], (n, 1))
        height = np.full(n, self.table_height)
        normal = np.tile([0.0, 0.0, 1.0], (n, 1))
        if self.objects:
            hits = self.raycast(origins, directions)
            on_object = hits.object_index >= 0
            height[on_object] = np.maximum(top - hits.distance[on_object], self.table_height)
            normal[on_object] = hits.normal[on_object]
        return height, normal

    def raster(self) -> HeightRaster | None:
        """The cached top-surface raster over the objects' footprint (None in an empty world)."""
        with self._lock:
            if self._raster is None and self.objects:
                lows, highs = zip(*(o.world_bounds() for o in self.objects), strict=True)
                low = np.min(lows, axis=0)[:2] - self.raster_margin
                high = np.max(highs, axis=0)[:2] + self.raster_margin
                r = self.raster_resolution
                nx, ny = (np.ceil((high - low) / r).astype(int) + 1).tolist()
                xs = low[0] + r * np.arange(nx)
                ys = low[1] + r * np.arange(ny)
                gx, gy = np.meshgrid(xs, ys)
                height, normal = self._surface_exact(np.column_stack([gx.ravel(), gy.ravel()]))
                self._raster = HeightRaster(low, r, height.reshape(ny, nx), normal.reshape(ny, nx, 3))
            return self._raster

    def surface_at(self, xy: np.ndarray, exact: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Top-surface height ``(N,)`` and upward unit normal ``(N, 3)`` under points ``(N, 2)`` (or ``(N, 3)``).

        Off the raster (away from every object) the surface is the table plane.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, np.shape(xy)[-1])[:, :2]
        if exact:
            return self._surface_exact(xy)
        raster = self.raster()
        n = len(xy)
        if raster is None:
            return np.full(n, self.table_height), np.tile([0.0, 0.0, 1.0], (n, 1))
        return sample_raster(raster, xy, self.table_height)

    def height_at(self, xy: np.ndarray, exact: bool = False) -> np.ndarray:
        """Top-surface height (m) under points ``(N, 2)``; see :meth:`surface_at`."""
        return self.surface_at(xy, exact)[0]

    # ---------------------------------------------------------------------------------------------- distance

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) to the union of the table half-space and the objects: > 0 outside."""
        import open3d as o3d

        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        distance = points[:, 2] - self.table_height
        with self._lock:
            if self._sdf_scenes is None:
                scenes = []
                for placed in self.objects:
                    for v, t in placed.world_parts():
                        scene = o3d.t.geometry.RaycastingScene()
                        scene.add_triangles(
                            _tensor(v, np.float32),
                            _tensor(t, np.uint32),
                        )
                        scenes.append(scene)
                self._sdf_scenes = scenes
            scenes = self._sdf_scenes
        query = _tensor(points, np.float32)
        for scene in scenes:
            distance = np.minimum(distance, scene.compute_signed_distance(query).numpy().astype(np.float64))
        return distance

    def object_named(self, name: str) -> PlacedObject:
        for placed in self.objects:
            if placed.name == name:
                return placed
        raise ConfigError(f"no object named {name!r} in the world")


def _tensor(array: np.ndarray, dtype: type) -> Any:
    import open3d as o3d

    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(array, dtype=dtype))


def sample_raster(raster: HeightRaster, xy: np.ndarray, outside_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear height and normal from a raster; points off the raster get ``outside_height`` and +z."""
    ny, nx = raster.height.shape
    u = (xy[:, 0] - raster.origin[0]) / raster.resolution
    v = (xy[:, 1] - raster.origin[1]) / raster.resolution
    inside = (u >= 0) & (v >= 0) & (u <= nx - 1) & (v <= ny - 1)
    u = np.clip(u, 0, nx - 1.000001)
    v = np.clip(v, 0, ny - 1.000001)
    i0 = u.astype(np.int64)
    j0 = v.astype(np.int64)
    fu = (u - i0)[:, None]
    fv = (v - j0)[:, None]
    flat_h = raster.height.reshape(-1)
    flat_n = raster.normal.reshape(-1, 3)
    k00 = j0 * nx + i0
    k01, k10, k11 = k00 + 1, k00 + nx, k00 + nx + 1
    h = np.column_stack([flat_h[k00], flat_h[k01], flat_h[k10], flat_h[k11]])
    weights = np.column_stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
    height = np.einsum("ij,ij->i", h, weights)
    normal = flat_n[k00] * weights[:, 0:1] + flat_n[k01] * weights[:, 1:2]
    normal += flat_n[k10] * weights[:, 2:3] + flat_n[k11] * weights[:, 3:4]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    height = np.where(inside, height, outside_height)
    normal[~inside] = (0.0, 0.0, 1.0)
    return height, normal
