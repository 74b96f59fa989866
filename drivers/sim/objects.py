"""Object models for the simulated world: procedural built-ins, fixtures and user meshes.

An :class:`ObjectModel` is a rigid body made of one or more closed triangle meshes
("parts", open3d legacy meshes) in the object's own frame: the object rests on the
plane ``z = 0`` and its footprint is centred on the origin. Parts may overlap (a
spanner is a bar plus two jaws); the body is their union. Keeping the parts apart
lets the world compute an exact signed distance per closed part and take the
minimum, which is the signed distance of the union outside the body.

The fifteen built-ins are modelled on the everyday quasi-planar objects of Falco
et al. (IEEE T-RO 2019) with realistic dimensions. They are built from extruded
2-D outlines, rings, annular sectors, boxes, hexagonal bars and domes so that each
has a distinctive top surface. What they do not model: texture, colour, fine
features below ~1 mm (knurling, engraved scales), moving parts, and compliance
(every object is rigid).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.errors import ConfigError

MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".gltf", ".glb")


# --------------------------------------------------------------------------------------------------------------
# Primitive solids, each a closed, outward-oriented triangle mesh given as (vertices, triangles) arrays.


def _polygon_area(outline: np.ndarray) -> float:
    x, y = outline[:, 0], outline[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _clean_outline(outline: np.ndarray) -> np.ndarray:
    outline = np.asarray(outline, dtype=np.float64).reshape(-1, 2)
    keep = np.linalg.norm(outline - np.roll(outline, 1, axis=0), axis=1) > 1e-9
    outline = outline[keep]
    if len(outline) < 3:
        raise ConfigError("an outline needs at least three distinct points")
    if _polygon_area(outline) < 0:
        outline = outline[::-1]
    return np.ascontiguousarray(outline)


def triangulate_polygon(outline: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation of a simple polygon.

    Parameters
    ----------
    outline : (M, 2) array
        Vertices of a simple (non-self-intersecting) polygon, counter-clockwise.

    Returns
    -------
    (M - 2, 3) int array of vertex indices, counter-clockwise triangles.
    """
    outline = np.asarray(outline, dtype=np.float64)
    remaining = list(range(len(outline)))
    triangles: list[tuple[int, int, int]] = []

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    guard = 0
    while len(remaining) > 3:
        guard += 1
        if guard > 10 * len(outline) ** 2:
            raise ConfigError("outline is not a simple polygon; cannot triangulate it")
        n = len(remaining)
        for k in range(n):
            i_prev, i, i_next = remaining[(k - 1) % n], remaining[k], remaining[(k + 1) % n]
            a, b, c = outline[i_prev], outline[i], outline[i_next]
            if cross(a, b, c) <= 1e-15:  # reflex or degenerate corner: not an ear
                continue
            inside = False
            for j in remaining:
                if j in (i_prev, i, i_next):
                    continue
                p = outline[j]
                if cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0:
                    inside = True
                    break
            if inside:
                continue
            triangles.append((i_prev, i, i_next))
            remaining.pop(k)
            break
        else:
            raise ConfigError("outline is not a simple polygon; cannot triangulate it")
    triangles.append((remaining[0], remaining[1], remaining[2]))
    return np.asarray(triangles, dtype=np.int64)


Solid = tuple[np.ndarray, np.ndarray]  # (V, 3) float64 vertices, (T, 3) int64 triangles


def extrude_polygon(outline: np.ndarray, height: float, z0: float = 0.0) -> Solid:
    """Prism of a simple 2-D outline (metres) from ``z0`` to ``z0 + height``."""
    outline = _clean_outline(outline)
    m = len(outline)
    caps = triangulate_polygon(outline)
    bottom = np.column_stack([outline, np.full(m, z0)])
    top = np.column_stack([outline, np.full(m, z0 + height)])
    vertices = np.vstack([bottom, top])
    i = np.arange(m)
    j = (i + 1) % m
    sides = np.vstack([np.column_stack([i, j, j + m]), np.column_stack([i, j + m, i + m])])
    triangles = np.vstack([caps[:, ::-1], caps + m, sides])
    return vertices, triangles


def box(size_x: float, size_y: float, height: float, centre: tuple[float, float] = (0.0, 0.0), z0: float = 0.0) -> Solid:
    cx, cy = centre
    hx, hy = size_x / 2, size_y / 2
    return extrude_polygon(np.array([[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]]), height, z0)


def circle_outline(radius: float, centre: tuple[float, float] = (0.0, 0.0), segments: int = 64) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])


def cylinder(
    radius: float, height: float, centre: tuple[float, float] = (0.0, 0.0), z0: float = 0.0, segments: int = 64
) -> Solid:
    return extrude_polygon(circle_outline(radius, centre, segments), height, z0)


def rounded_rectangle_outline(size_x: float, size_y: float, radius: float, segments_per_corner: int = 8) -> np.ndarray:
    radius = min(radius, size_x / 2 - 1e-6, size_y / 2 - 1e-6)
    hx, hy = size_x / 2 - radius, size_y / 2 - radius
    points = []
    for (cx, cy), start in zip(((hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)), (-np.pi / 2, 0.0, np.pi / 2, np.pi), strict=True):
        for a in np.linspace(start, start + np.pi / 2, segments_per_corner):
            points.append((cx + radius * np.cos(a), cy + radius * np.sin(a)))
    return np.asarray(points)


def annular_sector_outline(
    r_inner: float,
    r_outer: float,
    angle_from: float,
    angle_to: float,
    centre: tuple[float, float] = (0.0, 0.0),
    segments: int = 48,
) -> np.ndarray:
    """A ring segment from ``angle_from`` to ``angle_to`` (radians, counter-clockwise): a C-shaped jaw."""
    a = np.linspace(angle_from, angle_to, segments)
    outer = np.column_stack([r_outer * np.cos(a), r_outer * np.sin(a)])
    inner = np.column_stack([r_inner * np.cos(a[::-1]), r_inner * np.sin(a[::-1])])
    return np.vstack([outer, inner]) + np.asarray(centre)


def ring(
    r_inner: float, r_outer: float, height: float, centre: tuple[float, float] = (0.0, 0.0), z0: float = 0.0, segments: int = 96
) -> Solid:
    """A closed annulus (a roll of tape, a spanner's ring end)."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    n = segments
    rings = [
        np.column_stack([centre[0] + r * c, centre[1] + r * s, np.full(n, z)])
        for r, z in ((r_outer, z0), (r_outer, z0 + height), (r_inner, z0), (r_inner, z0 + height))
    ]
    vertices = np.vstack(rings)
    i = np.arange(n)
    j = (i + 1) % n
    ob, ot, ib, it = 0, n, 2 * n, 3 * n
    quads = [
        (ob + i, ob + j, ot + j, ot + i),  # outer wall, facing out
        (ib + j, ib + i, it + i, it + j),  # inner wall, facing the hole
        (ot + i, ot + j, it + j, it + i),  # top
        (ib + i, ib + j, ob + j, ob + i),  # bottom
    ]
    triangles = np.vstack([np.vstack([np.column_stack([a0, a1, a2]), np.column_stack([a0, a2, a3])]) for a0, a1, a2, a3 in quads])
    return vertices, triangles


def dome(semi_x: float, semi_y: float, height: float, segments: int = 48, rings: int = 16, peak_shift: float = 0.0) -> Solid:
    """Upper half of an ellipsoid on a flat base (a computer mouse).

    ``peak_shift`` in [0, 1) moves the highest point towards +x as a fraction of ``semi_x``.
    """
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    theta = np.linspace(0.0, np.pi / 2, rings + 1)[:-1]  # elevation of each latitude ring, equator first
    vertices = []
    for t in theta:
        x = semi_x * np.cos(t) * np.cos(phi)
        y = semi_y * np.cos(t) * np.sin(phi)
        z = height * np.sin(t) * (1.0 + peak_shift * x / semi_x) / (1.0 + peak_shift)
        vertices.append(np.column_stack([x, y, z]))
    top = len(theta) * segments
    bottom = top + 1
    peak_z = height / (1.0 + peak_shift)
    verts = np.vstack([*vertices, [[0.0, 0.0, peak_z]], [[0.0, 0.0, 0.0]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    tris = []
    for r in range(len(theta) - 1):
        a, b = r * segments, (r + 1) * segments
        tris.append(np.column_stack([a + i, a + j, b + j]))
        tris.append(np.column_stack([a + i, b + j, b + i]))
    last = (len(theta) - 1) * segments
    tris.append(np.column_stack([last + i, last + j, np.full(segments, top)]))
    tris.append(np.column_stack([j, i, np.full(segments, bottom)]))
    return verts, np.vstack(tris)


def sphere(radius: float, centre: tuple[float, float, float] = (0.0, 0.0, 0.0), resolution: int = 24) -> Solid:
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=resolution)
    return np.asarray(mesh.vertices) + np.asarray(centre), np.asarray(mesh.triangles, dtype=np.int64)


def hex_bar(across_flats: float, length: float, start_x: float = 0.0, y: float = 0.0) -> Solid:
    """A hexagonal bar lying along +x on a flat face (an allen key's leg)."""
    r = across_flats / np.sqrt(3.0)  # circumradius
    a = np.deg2rad(30.0 + np.arange(6) * 60.0)  # flats face +-x, which becomes -+z: a flat rests on the table
    hexagon = np.column_stack([r * np.cos(a), r * np.sin(a)])
    vertices, triangles = extrude_polygon(hexagon, length, 0.0)
    # Map the prism's axis (z) to +x; the hexagon's (x, y) plane to the (z, y) plane, keeping orientation.
    rotated = np.column_stack([vertices[:, 2] + start_x, vertices[:, 1] + y, -vertices[:, 0] + across_flats / 2])
    return rotated, triangles  # (x, y, z) -> (z, y, -x) is a proper rotation: orientation is kept


def transform_solid(solid: Solid, rotation_z: float = 0.0, translation: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Solid:
    c, s = math.cos(rotation_z), math.sin(rotation_z)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return solid[0] @ R.T + np.asarray(translation), solid[1]


# --------------------------------------------------------------------------------------------------------------


@dataclass
class ObjectModel:
    """A rigid object: closed part meshes in the object frame (resting on z = 0, footprint centred)."""

    name: str
    parts: list[Solid]
    description: str = ""
    source: str = "built-in"
    _merged: Solid | None = field(default=None, init=False, repr=False, compare=False)

    def merged(self) -> Solid:
        """All parts as one (vertices, triangles) pair (overlapping parts stay overlapping)."""
        if self._merged is None:
            vertices, triangles, offset = [], [], 0
            for v, t in self.parts:
                vertices.append(v)
                triangles.append(t + offset)
                offset += len(v)
            self._merged = (np.vstack(vertices), np.vstack(triangles))
        return self._merged

    def mesh(self):  # -> open3d.geometry.TriangleMesh (open3d is imported lazily)
        import open3d as o3d

        v, t = self.merged()
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t.astype(np.int32)))
        mesh.compute_vertex_normals()
        return mesh

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        v, _ = self.merged()
        return v.min(axis=0), v.max(axis=0)

    @property
    def dimensions(self) -> np.ndarray:
        """Bounding-box extent (length x, width y, height z), metres."""
        low, high = self.bounds
        return high - low

    def normalised(self) -> ObjectModel:
        """The same object moved so that it rests on z = 0 with its footprint centred on the origin."""
        low, high = self.bounds
        shift = -np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2]])
        return ObjectModel(self.name, [(v + shift, t) for v, t in self.parts], self.description, self.source)


def _model(name: str, description: str, parts: list[Solid]) -> ObjectModel:
    return ObjectModel(name, parts, description).normalised()


def _cup_mat() -> ObjectModel:
    # A round coaster, 100 mm across, 4 mm thick, with a 2.5 mm raised rim.
    return _model("cup_mat", "round coaster with a raised rim", [cylinder(0.050, 0.004, segments=96), ring(0.043, 0.050, 0.0065)])


def _mat() -> ObjectModel:
    # A small rubber mat with rounded corners and a raised central pad.
    return _model(
        "mat",
        "rectangular rubber mat, rounded corners, raised centre panel",
        [extrude_polygon(rounded_rectangle_outline(0.150, 0.110, 0.012), 0.003), box(0.090, 0.060, 0.0045)],
    )


def _tweezers() -> ObjectModel:
    # Two tapered legs joined at the back, spread into a V; 120 mm long, legs 6 -> 2 mm wide.
    legs = []
    for side in (-1.0, 1.0):
        outline = np.array([[0.0, side * 0.0005], [0.0, side * 0.0065], [0.120, side * 0.0090], [0.120, side * 0.0070]])
        legs.append(extrude_polygon(outline, 0.004))
    return _model("tweezers", "V-shaped tweezers, 120 mm", [box(0.020, 0.013, 0.0055, centre=(0.010, 0.0)), *legs])


def _spanner() -> ObjectModel:
    # Combination spanner, 160 mm: flat bar, open jaw at one end, ring at the other.
    bar = extrude_polygon(np.array([[-0.060, -0.006], [0.060, -0.0075], [0.060, 0.0075], [-0.060, 0.006]]), 0.005)
    jaw = extrude_polygon(annular_sector_outline(0.0070, 0.0150, np.deg2rad(35), np.deg2rad(325), centre=(-0.066, 0.0)), 0.006)
    jaw = transform_solid(jaw, np.pi, (0.0, 0.0, 0.0))
    ring_end = ring(0.0065, 0.0130, 0.0075, centre=(-0.066, 0.0))
    return _model("spanner", "combination spanner: open jaw and ring end", [bar, jaw, ring_end])


def _socket_wrench() -> ObjectModel:
    # Ratchet handle 160 mm with a round head and a socket standing on it.
    handle = extrude_polygon(rounded_rectangle_outline(0.130, 0.018, 0.008), 0.010)
    handle = transform_solid(handle, 0.0, (0.020, 0.0, 0.0))
    head = cylinder(0.018, 0.014, centre=(-0.055, 0.0))
    socket = cylinder(0.011, 0.030, centre=(-0.055, 0.0), z0=0.0)
    lever = box(0.010, 0.006, 0.003, centre=(-0.055, 0.012), z0=0.014)
    return _model("socket_wrench", "ratchet with a 22 mm socket", [handle, head, socket, lever])


def _wrench() -> ObjectModel:
    # Adjustable wrench, 215 mm: handle, C-shaped head with a worm screw.
    handle = extrude_polygon(np.array([[-0.030, -0.009], [0.140, -0.012], [0.150, 0.0], [0.140, 0.012], [-0.030, 0.009]]), 0.008)
    head = extrude_polygon(annular_sector_outline(0.011, 0.026, np.deg2rad(-140), np.deg2rad(140), centre=(-0.045, 0.0)), 0.011)
    worm = hex_bar(0.009, 0.020, start_x=-0.040, y=0.013)
    worm = (worm[0] + np.array([0.0, 0.0, 0.001]), worm[1])
    hole = ring(0.004, 0.008, 0.009, centre=(0.130, 0.0))
    return _model("wrench", "adjustable wrench with open head", [handle, head, worm, hole])


def _allen_key() -> ObjectModel:
    # L-shaped hex key, 6 mm across flats, legs 90 and 35 mm, both lying on the table.
    long_leg = hex_bar(0.006, 0.090, start_x=0.0)
    short_leg = transform_solid(hex_bar(0.006, 0.035, start_x=0.0), np.pi / 2, (0.0, 0.0, 0.0))
    return _model("allen_key", "L-shaped hex key", [long_leg, short_leg])


def _ruler() -> ObjectModel:
    # 200 mm steel-edged plastic ruler, 30 mm wide, 3 mm, with a bevelled edge.
    outline = np.array([[-0.100, -0.015], [0.100, -0.015], [0.100, 0.015], [-0.100, 0.015]])
    body = extrude_polygon(outline, 0.0015)
    spine = box(0.200, 0.012, 0.0030, centre=(0.0, 0.009))
    return _model("ruler", "flat ruler with a thick spine", [body, spine])


def _shaver() -> ObjectModel:
    # Disposable razor: 100 mm handle with a wider, taller head.
    handle = extrude_polygon(np.array([[0.0, -0.005], [0.095, -0.007], [0.100, 0.0], [0.095, 0.007], [0.0, 0.005]]), 0.009)
    head = box(0.018, 0.040, 0.014, centre=(-0.008, 0.0))
    blade = box(0.006, 0.036, 0.003, centre=(-0.010, 0.0), z0=0.014)
    return _model("shaver", "disposable razor", [handle, head, blade])


def _hairpin() -> ObjectModel:
    # Hair clip: two prongs 65 mm joined by a round end, one prong wavy.
    a = np.linspace(np.pi / 2, 3 * np.pi / 2, 20)
    outer = [(0.065, 0.0055), *[(0.0055 * np.cos(t), 0.0055 * np.sin(t)) for t in a], (0.065, -0.0055)]
    inner = [(0.065, -0.0025), *[(0.0025 * np.cos(t), 0.0025 * np.sin(t)) for t in a[::-1]], (0.065, 0.0025)]
    body = extrude_polygon(np.array(outer + inner), 0.0025)
    bumps = [cylinder(0.0022, 0.0035, centre=(x, 0.004), segments=24) for x in (0.020, 0.035, 0.050)]
    return _model("hairpin", "hair clip with a wavy prong", [body, *bumps])


def _pincers() -> ObjectModel:
    # Pliers, 180 mm: jaws, pivot and two diverging handles.
    jaws = extrude_polygon(np.array([[-0.090, -0.004], [-0.040, -0.011], [-0.040, 0.011], [-0.090, 0.004]]), 0.010)
    pivot = cylinder(0.012, 0.013, centre=(-0.035, 0.0))
    handles = []
    for side in (-1.0, 1.0):
        outline = np.array([[-0.035, side * 0.002], [-0.035, side * 0.012], [0.090, side * 0.028], [0.090, side * 0.016]])
        handles.append(extrude_polygon(outline if side > 0 else outline[::-1], 0.011))
    return _model("pincers", "pliers with diverging handles", [jaws, pivot, *handles])


def _holder() -> ObjectModel:
    # A desk tray: base plate and four walls 25 mm high.
    size_x, size_y, wall, height = 0.110, 0.070, 0.004, 0.025
    parts = [
        box(size_x, size_y, 0.003),
        box(size_x, wall, height, centre=(0.0, size_y / 2 - wall / 2)),
        box(size_x, wall, height, centre=(0.0, -size_y / 2 + wall / 2)),
        box(wall, size_y, height, centre=(size_x / 2 - wall / 2, 0.0)),
        box(wall, size_y, height, centre=(-size_x / 2 + wall / 2, 0.0)),
        box(0.003, size_y - 2 * wall, 0.015, centre=(0.015, 0.0)),
    ]
    return _model("holder", "open tray with a divider", parts)


def _small_tape() -> ObjectModel:
    # Roll of adhesive tape lying flat: 25 mm core, 62 mm outside, 12 mm wide.
    return _model("small_tape", "small roll of tape", [ring(0.0125 + 0.006, 0.031, 0.012)])


def _tape() -> ObjectModel:
    # Masking tape: 76 mm core, 110 mm outside, 25 mm wide, on a 3 mm cardboard core wall.
    return _model("tape", "roll of masking tape", [ring(0.038, 0.055, 0.025), ring(0.035, 0.038, 0.026)])


def _mouse() -> ObjectModel:
    # Computer mouse 110 x 62 x 32 mm, highest towards the palm rest, with a scroll wheel.
    body = dome(0.055, 0.031, 0.036, peak_shift=0.25)
    wheel = box(0.010, 0.004, 0.006, centre=(-0.025, 0.0), z0=0.026)
    return _model("mouse", "computer mouse", [body, wheel])


BUILTIN_OBJECTS: dict[str, Callable[[], ObjectModel]] = {
    "cup_mat": _cup_mat,
    "mat": _mat,
    "tweezers": _tweezers,
    "spanner": _spanner,
    "socket_wrench": _socket_wrench,
    "wrench": _wrench,
    "allen_key": _allen_key,
    "ruler": _ruler,
    "shaver": _shaver,
    "hairpin": _hairpin,
    "pincers": _pincers,
    "holder": _holder,
    "small_tape": _small_tape,
    "tape": _tape,
    "mouse": _mouse,
}


def builtin_object_names() -> list[str]:
    return list(BUILTIN_OBJECTS)


def load_object(path: str | os.PathLike[str], name: str | None = None, scale: float = 1.0) -> ObjectModel:
    """Load a user's mesh (STL, OBJ, PLY, ...) as one part, resting on z = 0 and centred.

    ``scale`` converts the file's units to metres (0.001 for a CAD export in millimetres).
    """
    import open3d as o3d

    path = Path(path)
    if not (np.isfinite(scale) and scale > 0):
        raise ConfigError(f"{path}: mesh scale must be a finite number > 0, got {scale!r}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ConfigError(f"{path}: unknown mesh format {path.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    mesh = o3d.io.read_triangle_mesh(path)
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * scale
    triangles = np.asarray(mesh.triangles, dtype=np.int64)
    if len(triangles) == 0:
        raise ConfigError(f"{path}: mesh has no triangles")
    return ObjectModel(name or path.stem, [(vertices, triangles)], f"mesh from {path.name}", str(path)).normalised()


# Fixtures for calibration: shapes whose contact geometry is known exactly.


def pin_fixture(tip_radius: float = 0.004, height: float = 0.040, shaft_radius: float = 0.003) -> ObjectModel:
    """A vertical pin ending in a sphere; the sphere's top is at ``height`` above the table."""
    shaft = cylinder(shaft_radius, height - tip_radius, segments=32)
    tip = sphere(tip_radius, (0.0, 0.0, height - tip_radius))
    description = f"pin with a {tip_radius * 1e3:.1f} mm spherical tip, {height * 1e3:.0f} mm tall"
    return ObjectModel("pin", [shaft, tip], description, "fixture")


def sphere_fixture(radius: float = 0.020) -> ObjectModel:
    """A sphere resting on the table (top at ``2 * radius``)."""
    solid = sphere(radius, (0.0, 0.0, radius), resolution=48)
    return ObjectModel("sphere", [solid], f"sphere r = {radius * 1e3:.0f} mm", "fixture")


def plate_fixture(size_x: float = 0.120, size_y: float = 0.120, thickness: float = 0.010) -> ObjectModel:
    """A flat rigid plate (top at ``thickness``)."""
    description = f"flat plate {size_x * 1e3:.0f} x {size_y * 1e3:.0f} mm"
    return ObjectModel("plate", [box(size_x, size_y, thickness)], description, "fixture")
