"""Procedural object sets beyond the seed's fifteen: the generalization benchmarks' objects.

Four sets of twelve rigid objects each, none of them one of the seed's, chosen for the
shapes a cross-modal recognizer tuned on the seed's quasi-planar tools has not met:
boxes taller than 2 cm with vertical sides, objects narrower than two skin modules
(< 16.7 mm), rings and frames, multi-part tools, domes and wedges, flat plates larger
than the 5 x 5 cm skin, and pairs that differ only in size.

``shapes-a`` to ``shapes-d`` cover the same categories with different objects, so a
design tuned on one can be tested on the others (``shapes-c`` and then ``shapes-d`` were added after
the default recognizer's design was frozen, as sets it had never met). Objects are named ``<set>/<name>``
(``shapes-a/tower``); :func:`drivers.sim.catalog.builtin_object` resolves those names,
and ``vtac capture --object set:shapes-a`` / ``vtac explore --object shapes-a/tower``
use them. Like the built-ins, they model geometry only (rigid, no texture).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from drivers.errors import ConfigError
from drivers.sim.objects import (
    ObjectModel,
    Solid,
    annular_sector_outline,
    box,
    circle_outline,
    cylinder,
    dome,
    extrude_polygon,
    hex_bar,
    ring,
    transform_solid,
)


def wedge(length: float, width: float, high: float, low: float = 0.001) -> Solid:
    """A ramp along +x: ``low`` (m) thick at x = -length/2 rising to ``high`` at +length/2, ``width`` along y."""
    profile = np.array([[-length / 2, 0.0], [length / 2, 0.0], [length / 2, high], [-length / 2, low]])
    vertices, triangles = extrude_polygon(profile, width)  # prism of the (x, z) profile along the third axis
    # (x, p, q) -> (x, q - width / 2, p) swaps two axes, a reflection: reverse the winding to keep normals outward.
    mapped = np.column_stack([vertices[:, 0], vertices[:, 2] - width / 2, vertices[:, 1]])
    return mapped, triangles[:, ::-1].copy()


def frame(outer_x: float, outer_y: float, bar: float, height: float) -> list[Solid]:
    """A rectangular frame (picture frame, window) as four overlapping bars ``bar`` (m) wide."""
    hx, hy = outer_x / 2 - bar / 2, outer_y / 2 - bar / 2
    return [
        box(outer_x, bar, height, centre=(0.0, -hy)),
        box(outer_x, bar, height, centre=(0.0, hy)),
        box(bar, outer_y, height, centre=(-hx, 0.0)),
        box(bar, outer_y, height, centre=(hx, 0.0)),
    ]


def triangle_frame(side: float, bar: float, height: float) -> list[Solid]:
    """An equilateral triangular frame of bars ``bar`` (m) wide."""
    corners = [np.array([np.cos(a), np.sin(a)]) * side / np.sqrt(3.0) for a in np.deg2rad([90.0, 210.0, 330.0])]
    parts = []
    for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
        direction = (b - a) / np.linalg.norm(b - a)
        inward = np.array([-direction[1], direction[0]])  # corners go counter-clockwise: the left normal points inside
        outline = np.array([a, b, b + inward * bar * 1.8, a + inward * bar * 1.8])
        parts.append(extrude_polygon(outline, height))
    return parts


def _model(set_name: str, name: str, description: str, parts: list[Solid]) -> ObjectModel:
    return ObjectModel(f"{set_name}/{name}", parts, description).normalised()


def _shapes_a() -> dict[str, Callable[[], ObjectModel]]:
    s = "shapes-a"
    return {
        "cube_box": lambda: _model(s, "cube_box", "box 40 x 40 x 30 mm, vertical sides", [box(0.040, 0.040, 0.030)]),
        "tower": lambda: _model(s, "tower", "box 30 x 30 x 45 mm, taller than wide", [box(0.030, 0.030, 0.045)]),
        "narrow_bar": lambda: _model(
            s, "narrow_bar", "bar 120 x 12 x 8 mm, narrower than two modules", [box(0.120, 0.012, 0.008)]
        ),
        "pencil": lambda: _model(s, "pencil", "hexagonal pencil 150 mm, 7 mm across flats", [hex_bar(0.007, 0.150)]),
        "square_frame": lambda: _model(
            s, "square_frame", "square frame 80 mm, 10 mm bars, 6 mm high", frame(0.080, 0.080, 0.010, 0.006)
        ),
        "big_ring": lambda: _model(s, "big_ring", "ring 90 mm across, 10 mm wide, 10 mm high", [ring(0.035, 0.045, 0.010)]),
        "hammer": lambda: _model(
            s,
            "hammer",
            "hammer: handle 150 x 20 x 15 mm, head 25 x 80 x 25 mm",
            [box(0.150, 0.020, 0.015, centre=(0.010, 0.0)), box(0.025, 0.080, 0.025, centre=(-0.075, 0.0))],
        ),
        "small_dome": lambda: _model(s, "small_dome", "dome 60 mm across, 25 mm high", [dome(0.030, 0.030, 0.025)]),
        "wedge": lambda: _model(s, "wedge", "wedge 80 x 50 mm rising from 1 to 25 mm", [wedge(0.080, 0.050, 0.025)]),
        "large_plate": lambda: _model(
            s, "large_plate", "plate 120 x 90 x 6 mm, larger than the skin", [box(0.120, 0.090, 0.006)]
        ),
        "small_plate": lambda: _model(
            s, "small_plate", "plate 80 x 60 x 4 mm: the large plate at 2/3 scale", [box(0.080, 0.060, 0.004)]
        ),
        "cross": lambda: _model(
            s,
            "cross",
            "two crossed bars 100 x 15 x 10 mm",
            [box(0.100, 0.015, 0.010), box(0.015, 0.100, 0.010)],
        ),
    }


def _clamp() -> list[Solid]:
    jaw = extrude_polygon(annular_sector_outline(0.018, 0.030, np.deg2rad(40), np.deg2rad(320)), 0.012)
    screw = transform_solid(cylinder(0.005, 0.040, segments=24), 0.0, (0.0, 0.0, 0.0))
    handle = box(0.070, 0.014, 0.009, centre=(0.065, 0.0))
    return [jaw, screw, handle]


def _shapes_b() -> dict[str, Callable[[], ObjectModel]]:
    s = "shapes-b"
    return {
        "big_cube": lambda: _model(s, "big_cube", "box 50 x 50 x 50 mm", [box(0.050, 0.050, 0.050)]),
        "slim_box": lambda: _model(s, "slim_box", "box 60 x 25 x 35 mm, vertical sides", [box(0.060, 0.025, 0.035)]),
        "strip": lambda: _model(s, "strip", "strip 150 x 10 x 3 mm, narrower than two modules", [box(0.150, 0.010, 0.003)]),
        "post": lambda: _model(s, "post", "standing cylinder 20 mm across, 40 mm high", [cylinder(0.010, 0.040, segments=48)]),
        "triangle_frame": lambda: _model(
            s, "triangle_frame", "triangular frame 100 mm sides, 8 mm high", triangle_frame(0.100, 0.008, 0.008)
        ),
        "washer": lambda: _model(s, "washer", "washer 50 mm across, 20 mm hole, 4 mm thick", [ring(0.010, 0.025, 0.004)]),
        "clamp": lambda: _model(s, "clamp", "C-clamp: open jaw, screw post and handle", _clamp()),
        "wide_dome": lambda: _model(s, "wide_dome", "dome 100 x 70 mm, 20 mm high", [dome(0.050, 0.035, 0.020)]),
        "ramp": lambda: _model(s, "ramp", "ramp 120 x 40 mm rising from 1 to 15 mm", [wedge(0.120, 0.040, 0.015)]),
        "tray": lambda: _model(
            s,
            "tray",
            "tray 140 x 100 mm, 3 mm floor, 8 mm rim",
            [box(0.140, 0.100, 0.003), *frame(0.140, 0.100, 0.008, 0.008)],
        ),
        "small_disk": lambda: _model(
            s, "small_disk", "disk 60 mm across, 8 mm thick", [extrude_polygon(circle_outline(0.030), 0.008)]
        ),
        "large_disk": lambda: _model(
            s,
            "large_disk",
            "disk 90 mm across, 12 mm thick: the small disk at 1.5 x scale",
            [extrude_polygon(circle_outline(0.045), 0.012)],
        ),
    }


def _spatula() -> list[Solid]:
    blade = box(0.060, 0.045, 0.003, centre=(-0.045, 0.0))
    handle = box(0.095, 0.016, 0.012, centre=(0.030, 0.0))
    return [blade, handle]


def _shapes_c() -> dict[str, Callable[[], ObjectModel]]:
    s = "shapes-c"
    return {
        "crate": lambda: _model(s, "crate", "box 70 x 45 x 28 mm, vertical sides", [box(0.070, 0.045, 0.028)]),
        "chimney": lambda: _model(s, "chimney", "box 25 x 25 x 55 mm, taller than wide", [box(0.025, 0.025, 0.055)]),
        "rail": lambda: _model(s, "rail", "bar 160 x 12 x 12 mm, narrower than two modules", [box(0.160, 0.012, 0.012)]),
        "hex_rod": lambda: _model(s, "hex_rod", "hexagonal rod 110 mm, 12 mm across flats", [hex_bar(0.012, 0.110)]),
        "square_ring": lambda: _model(
            s, "square_ring", "square frame 60 mm, 8 mm bars, 10 mm high", frame(0.060, 0.060, 0.008, 0.010)
        ),
        "big_washer": lambda: _model(
            s, "big_washer", "washer 64 mm across, 30 mm hole, 6 mm thick", [ring(0.015, 0.032, 0.006)]
        ),
        "spatula": lambda: _model(s, "spatula", "spatula: blade 60 x 45 x 3 mm, handle 95 x 16 x 12 mm", _spatula()),
        "tall_dome": lambda: _model(s, "tall_dome", "dome 50 mm across, 30 mm high", [dome(0.025, 0.025, 0.030)]),
        "steep_wedge": lambda: _model(
            s, "steep_wedge", "wedge 60 x 60 mm rising from 1 to 30 mm", [wedge(0.060, 0.060, 0.030)]
        ),
        "wide_plate": lambda: _model(
            s, "wide_plate", "plate 110 x 110 x 5 mm, larger than the skin", [box(0.110, 0.110, 0.005)]
        ),
        "small_drum": lambda: _model(
            s, "small_drum", "standing cylinder 40 mm across, 20 mm high", [cylinder(0.020, 0.020, segments=48)]
        ),
        "large_drum": lambda: _model(
            s,
            "large_drum",
            "standing cylinder 60 mm across, 30 mm high: the small drum at 1.5 x scale",
            [cylinder(0.030, 0.030, segments=64)],
        ),
    }


def _triangle_plate(side: float, height: float) -> Solid:
    """A solid equilateral triangle ``side`` (m) on a side, ``height`` thick."""
    corners = np.array([[np.cos(a), np.sin(a)] for a in np.deg2rad([90.0, 210.0, 330.0])]) * side / np.sqrt(3.0)
    return extrude_polygon(corners, height)


def _dumbbell() -> list[Solid]:
    bar = box(0.070, 0.012, 0.012)
    return [bar, cylinder(0.018, 0.020, centre=(-0.045, 0.0)), cylinder(0.018, 0.020, centre=(0.045, 0.0))]


def _shapes_d() -> dict[str, Callable[[], ObjectModel]]:
    s = "shapes-d"
    return {
        "block": lambda: _model(s, "block", "box 55 x 35 x 24 mm, vertical sides", [box(0.055, 0.035, 0.024)]),
        "stack": lambda: _model(s, "stack", "box 28 x 20 x 50 mm, taller than wide", [box(0.028, 0.020, 0.050)]),
        "square_rod": lambda: _model(
            s, "square_rod", "rod 140 x 9 x 9 mm, narrower than two modules", [box(0.140, 0.009, 0.009)]
        ),
        "flat_bar": lambda: _model(s, "flat_bar", "bar 130 x 14 x 5 mm, narrower than two modules", [box(0.130, 0.014, 0.005)]),
        "thick_ring": lambda: _model(s, "thick_ring", "ring 60 mm across, 40 mm hole, 15 mm high", [ring(0.020, 0.030, 0.015)]),
        "rect_frame": lambda: _model(
            s, "rect_frame", "rectangular frame 100 x 60 mm, 12 mm bars, 8 mm high", frame(0.100, 0.060, 0.012, 0.008)
        ),
        "dumbbell": lambda: _model(s, "dumbbell", "two discs 36 mm across, 20 mm high, on a 12 mm bar", _dumbbell()),
        "flat_dome": lambda: _model(s, "flat_dome", "dome 80 mm across, 15 mm high", [dome(0.040, 0.040, 0.015)]),
        "long_wedge": lambda: _model(
            s, "long_wedge", "wedge 100 x 35 mm rising from 1 to 20 mm", [wedge(0.100, 0.035, 0.020)]
        ),
        "long_plate": lambda: _model(
            s, "long_plate", "plate 140 x 70 x 4 mm, longer than the skin", [box(0.140, 0.070, 0.004)]
        ),
        "small_triangle": lambda: _model(
            s, "small_triangle", "triangular plate 50 mm sides, 8 mm thick", [_triangle_plate(0.050, 0.008)]
        ),
        "large_triangle": lambda: _model(
            s,
            "large_triangle",
            "triangular plate 75 mm sides, 12 mm thick: the small triangle at 1.5 x scale",
            [_triangle_plate(0.075, 0.012)],
        ),
    }


OBJECT_SETS: dict[str, dict[str, Callable[[], ObjectModel]]] = {
    "shapes-a": _shapes_a(),
    "shapes-b": _shapes_b(),
    "shapes-c": _shapes_c(),
    "shapes-d": _shapes_d(),
}


def object_set_names() -> list[str]:
    return list(OBJECT_SETS)


def set_members(set_name: str) -> list[str]:
    """Full names (``set/object``) of the objects of one set."""
    if set_name not in OBJECT_SETS:
        raise ConfigError(f"unknown object set {set_name!r}; sets: seed, {', '.join(OBJECT_SETS)}")
    return [f"{set_name}/{name}" for name in OBJECT_SETS[set_name]]


def set_object(full_name: str) -> ObjectModel:
    """An object of a set by its full name ``set/object``."""
    set_name, _, name = full_name.partition("/")
    members = OBJECT_SETS.get(set_name)
    if members is None or name not in members:
        raise ConfigError(f"unknown object {full_name!r}")
    return members[name]()
