"""Degenerate clouds are refused by name before equalization, instead of getting a confident label."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from recognition.cloud_checks import MAX_EXTENT_M, MIN_POINTS, check_recognisable
from recognition.composition import make_config_descriptor, make_equalizer
from recognition.errors import DegenerateCloudError
from recognition.features import compute_descriptors
from recognition.pipeline import make_config


def blob(n: int = 300, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.03, 0.03, (n, 3)) + [0.5, 0.0, 0.02]


def degenerate_clouds() -> dict[str, tuple[np.ndarray, str]]:
    rng = np.random.default_rng(1)
    t = rng.uniform(0, 0.1, 200)
    far = blob()
    far[17] = 1e30
    overflow = blob()
    overflow[3] = [1.7e308, -1.7e308, 0.0]
    return {
        "identical": (np.full((200, 3), 0.01), "coincident"),
        "nearly identical": (0.01 + rng.normal(scale=1e-9, size=(200, 3)), "coincident"),
        "collinear": (np.column_stack([t, 2 * t, -t]) + [0.5, 0, 0], "collinear"),
        "two places": (np.repeat([[0.0, 0, 0], [0.05, 0.01, 0]], 50, axis=0), "collinear"),
        "outlier at 1e30": (far, "spans 1e+30 m"),
        "coordinates near the float limit": (overflow, "more than 10 m"),
        "millimetres": (blob() * 1000, "in metres"),
        "three points": (blob(3), f"at least {MIN_POINTS}"),
        "no point": (np.zeros((0, 3)), f"at least {MIN_POINTS}"),
    }


@pytest.mark.parametrize("name", list(degenerate_clouds()))
def test_degenerate_clouds_are_refused_by_name(name: str) -> None:
    points, fragment = degenerate_clouds()[name]
    with pytest.raises(DegenerateCloudError, match=re.escape(fragment)) as info:
        check_recognisable(points, "where.pcd")
    assert str(info.value).startswith("where.pcd: ")


@pytest.mark.parametrize(
    "points",
    [
        blob(),
        blob(MIN_POINTS),
        np.column_stack([np.random.default_rng(2).uniform(0, 0.1, (200, 2)), np.zeros(200)]),  # flat: a tactile plate
        blob() + [MAX_EXTENT_M / 2, 0, 0],  # far from the origin, small extent
    ],
    ids=["blob", "fewest points", "flat", "far from the origin"],
)
def test_clouds_with_a_shape_pass(points: np.ndarray) -> None:
    check_recognisable(points, "ok")


def test_compute_descriptors_refuses_before_any_work() -> None:
    config = make_config("cmr", descriptor="esf")
    clouds = [blob(), np.full((200, 3), 0.01)]
    with pytest.raises(DegenerateCloudError, match="^second.npy: all 200 points are coincident"):
        compute_descriptors(clouds, {"esf": make_config_descriptor(config)}, make_equalizer(config),
                            names=[Path("first.npy"), Path("second.npy")])
