from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.errors import ConfigError
from drivers.sim.catalog import builtin_object
from drivers.sim.object_sets import object_set_names, set_members
from drivers.sim.objects import (
    BUILTIN_OBJECTS,
    ObjectModel,
    box,
    extrude_polygon,
    load_object,
    pin_fixture,
    plate_fixture,
    ring,
    sphere_fixture,
    triangulate_polygon,
)
from drivers.sim.world import NO_HIT, TABLE_ID, World


def _signed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    a, b, c = vertices[triangles[:, 0]], vertices[triangles[:, 1]], vertices[triangles[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _assert_closed_outward_on_the_table(model: ObjectModel, name: str) -> None:
    low, high = model.bounds
    assert low[2] == pytest.approx(0.0, abs=1e-12), name
    assert (low[:2] + high[:2]) == pytest.approx([0.0, 0.0], abs=1e-9), name
    for vertices, triangles in model.parts:
        assert _signed_volume(vertices, triangles) > 0, name  # outward-oriented closed part
        edges = np.sort(np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert np.all(counts == 2), name  # every edge shared by exactly two triangles


def test_fifteen_builtins_are_closed_outward_and_rest_on_the_table() -> None:
    assert len(BUILTIN_OBJECTS) == 15
    for name in BUILTIN_OBJECTS:
        model = builtin_object(name)
        _assert_closed_outward_on_the_table(model, name)
        assert 0.02 < model.dimensions[0] < 0.25 and 0.0025 <= model.dimensions[2] < 0.04, name



@pytest.mark.parametrize("set_name", object_set_names())
def test_every_procedural_set_has_twelve_closed_outward_objects_on_the_table(set_name: str) -> None:
    members = set_members(set_name)
    assert len(members) == 12
    for name in members:
        _assert_closed_outward_on_the_table(builtin_object(name), name)


def test_the_size_pairs_of_shapes_d_differ_by_scale_alone() -> None:
    small, large = builtin_object("shapes-d/small_triangle"), builtin_object("shapes-d/large_triangle")
    assert np.asarray(large.dimensions) == pytest.approx(1.5 * np.asarray(small.dimensions), rel=1e-6)


def test_objects_have_distinct_top_surfaces() -> None:
    rasters = {}
    for name in BUILTIN_OBJECTS:
        world = World(raster_resolution=0.002)
        world.add(builtin_object(name), (0.0, 0.0))
        g = np.linspace(-0.11, 0.11, 56)
        gx, gy = np.meshgrid(g, g)
        rasters[name] = world.height_at(np.column_stack([gx.ravel(), gy.ravel()]))
    names = list(rasters)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert np.abs(rasters[a] - rasters[b]).max() > 0.002, (a, b)


def test_triangulation_covers_a_concave_outline() -> None:
    outline = np.array([[0, 0], [4, 0], [4, 3], [2, 1], [0, 3]], dtype=float)  # a notched shape, area 8
    triangles = triangulate_polygon(outline)
    area = 0.0
    for i, j, k in triangles:
        (x1, y1), (x2, y2), (x3, y3) = outline[i], outline[j], outline[k]
        area += 0.5 * ((x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1))
    assert len(triangles) == 3 and area == pytest.approx(8.0)


def test_extruded_box_volume() -> None:
    v, t = box(0.1, 0.05, 0.02)
    assert _signed_volume(v, t) == pytest.approx(1e-4)
    v, t = ring(0.01, 0.02, 0.01, segments=400)
    assert _signed_volume(v, t) == pytest.approx(np.pi * (0.02**2 - 0.01**2) * 0.01, rel=1e-3)


def test_height_raster_matches_exact_ray_casts() -> None:
    world = World()
    world.add(builtin_object("wrench"), (0.55, 0.02), yaw=0.4)
    world.add(builtin_object("mouse"), (0.40, -0.10))
    rng = np.random.default_rng(1)
    xy = np.column_stack([rng.uniform(0.3, 0.7, 4000), rng.uniform(-0.2, 0.15, 4000)])
    fast, exact = world.height_at(xy), world.height_at(xy, exact=True)
    error = np.abs(fast - exact)
    assert np.median(error) < 1e-5
    assert np.quantile(error, 0.98) < 5e-4  # only at vertical walls does the bilinear raster blur
    assert exact.max() == pytest.approx(builtin_object("mouse").dimensions[2], abs=1e-3)


def test_surface_normals_point_up_and_follow_slopes() -> None:
    world = World()
    world.add(sphere_fixture(0.02), (0.5, 0.0))
    h, n = world.surface_at(np.array([[0.5, 0.0], [0.51, 0.0], [0.7, 0.0]]), exact=True)
    assert h[0] == pytest.approx(0.04, abs=2e-4) and h[2] == 0.0
    assert np.all(n[:, 2] > 0)
    # On the sphere's flank the normal leans outwards, towards +x (30 degrees at x = r / 2).
    assert n[1, 0] > 0.4 and n[1, 2] == pytest.approx(np.sqrt(3) / 2, abs=0.05)


def test_signed_distance_and_ray_casts() -> None:
    world = World()
    world.add(plate_fixture(0.1, 0.1, 0.01), (0.55, 0.0), name="plate")
    d = world.signed_distance(np.array([[0.55, 0.0, 0.03], [0.55, 0.0, 0.005], [0.8, 0.0, 0.02], [0.8, 0.0, -0.01]]))
    assert d == pytest.approx([0.02, -0.005, 0.02, -0.01], abs=1e-5)
    hits = world.raycast(
        np.array([[0.55, 0.0, 1.0], [0.8, 0.0, 1.0], [0.55, 0.0, 1.0]]), np.array([[0, 0, -1.0], [0, 0, -1], [0, 0, 1]])
    )
    assert hits.distance[:2] == pytest.approx([0.99, 1.0], abs=1e-5)
    assert hits.object_index.tolist() == [0, TABLE_ID, NO_HIT]
    assert hits.normal[0] == pytest.approx([0, 0, 1])


def test_user_mesh_is_loaded_centred_on_the_table(tmp_path: Path) -> None:
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(30.0, 20.0, 5.0)  # millimetres, off-centre
    mesh.translate((100.0, 50.0, 7.0))
    mesh.compute_triangle_normals()
    path = tmp_path / "part.stl"
    assert o3d.io.write_triangle_mesh(str(path), mesh)
    model = load_object(path, scale=0.001)
    assert model.name == "part"
    assert model.dimensions == pytest.approx([0.03, 0.02, 0.005], abs=1e-6)
    world = World()
    world.add(model, (0.5, 0.1))
    assert world.height_at(np.array([[0.5, 0.1], [0.52, 0.1]])) == pytest.approx([0.005, 0.0], abs=1e-5)
    with pytest.raises(ConfigError):
        load_object(tmp_path / "missing.obj")
    with pytest.raises(ConfigError):
        builtin_object("teapot")


def test_fixtures_and_table_height() -> None:
    world = World(table_height=0.1)
    world.add(pin_fixture(tip_radius=0.004, height=0.04), (0.6, 0.0))
    assert world.height_at(np.array([[0.6, 0.0], [0.6, 0.03]]), exact=True) == pytest.approx([0.14, 0.1], abs=1e-4)
    world.remove("pin")
    assert world.height_at(np.array([[0.6, 0.0]])) == pytest.approx([0.1])
    with pytest.raises(ConfigError):
        world.remove("pin")


def test_model_merging_keeps_parts() -> None:
    model = ObjectModel("two", [box(0.01, 0.01, 0.01), box(0.01, 0.01, 0.02, centre=(0.02, 0.0))])
    v, t = model.merged()
    assert len(v) == 16 and len(t) == 24
    assert model.dimensions == pytest.approx([0.03, 0.01, 0.02])
    assert extrude_polygon(np.array([[0, 0], [1, 0], [0, 1]]), 1.0)[1].shape == (8, 3)
