from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calibration.model import GridSpec, nominal_calibration
from drivers.arm.base import pose
from drivers.skin.base import DEFAULT_T_EE_SKIN, SkinFrame
from exploration.config import TableConfig
from exploration.contacts import extract_contacts, module_positions_ee, nominal_positions_ee
from exploration.errors import ExplorationError
from exploration.table import remove_table


def test_contacts_are_modules_at_or_above_beta_on_the_averaged_force() -> None:
    forces = np.zeros((2, 36, 3))
    forces[:, 7, 2] = -1.0  # steady contact
    forces[0, 8, 2], forces[1, 8, 2] = -1.5, 0.0  # mean 0.75 N: below beta although one frame is above
    forces[:, 9] = [0.48, 0.0, -0.64]  # norm exactly 0.8 N
    mean = forces.mean(axis=0)  # what the controller averages over a press's frames
    contacts = extract_contacts(mean, np.eye(4), nominal_positions_ee(), beta=0.8, vertex=3)
    assert list(contacts.modules) == [7, 9]
    np.testing.assert_allclose(contacts.force_norms, [1.0, 0.8])
    assert contacts.vertex == 3


def test_points_use_the_measured_pose() -> None:
    T = pose((0.5, 0.1, 0.065))  # tool down, flange 35 mm above the skin surface at z = 0.03
    forces = np.zeros((36, 3))
    forces[0, 2] = forces[35, 2] = -2.0
    contacts = extract_contacts(forces, T, nominal_positions_ee(DEFAULT_T_EE_SKIN), beta=0.8)
    pitch = 0.05 / 6
    # Tool down flips y: module 0 (col 0, row 0) is at -x, +y in the base frame.
    np.testing.assert_allclose(contacts.points[0], [0.5 - 2.5 * pitch, 0.1 + 2.5 * pitch, 0.03], atol=1e-12)
    np.testing.assert_allclose(contacts.points[1], [0.5 + 2.5 * pitch, 0.1 - 2.5 * pitch, 0.03], atol=1e-12)


def test_calibrated_positions_replace_the_nominal_grid() -> None:
    nominal = nominal_calibration("S1")
    shifted = dataclasses.replace(nominal, module_positions_ee=nominal.module_positions_ee + 0.001)
    np.testing.assert_allclose(module_positions_ee(shifted), nominal_positions_ee() + 0.001)
    np.testing.assert_array_equal(module_positions_ee(None), nominal_positions_ee())

    other_grid = nominal_calibration("S1", grid=GridSpec(rows=5, cols=7))
    with pytest.raises(ExplorationError, match=r"\(36, 3\)"):
        module_positions_ee(other_grid)


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    table = np.column_stack([rng.uniform(0.4, 0.7, 400), rng.uniform(-0.1, 0.1, 400), rng.normal(0.01, 0.0003, 400)])
    # A flat object's top (more points than the table) and a slope.
    top = np.column_stack([rng.uniform(0.5, 0.6, 600), rng.uniform(-0.03, 0.03, 600), np.full(600, 0.025)])
    return np.vstack([table, top]), np.r_[np.zeros(400, bool), np.ones(600, bool)]


def test_known_table_height_removes_table_points() -> None:
    points, is_object = _scene(np.random.default_rng(1))
    fit = remove_table(points, TableConfig(height=0.01, height_tolerance=0.002))
    np.testing.assert_array_equal(fit.keep, is_object)


def test_known_table_height_keeps_a_thin_object_above_pressed_table_points() -> None:
    # Table contacts lie below the top by the pads' compression; a 2.5 mm clip pressed 1.7 mm into
    # the pads still lies 0.8 mm above it. The RANSAC band (1.5 mm) would take it for table.
    rng = np.random.default_rng(3)
    table = np.column_stack([rng.uniform(0.4, 0.7, 50), rng.uniform(-0.1, 0.1, 50), -rng.uniform(0.0004, 0.0011, 50)])
    clip = np.column_stack([rng.uniform(0.5, 0.56, 30), rng.uniform(-0.005, 0.005, 30), rng.uniform(0.0008, 0.0018, 30)])
    fit = remove_table(np.vstack([table, clip]), TableConfig(height=0.0))
    np.testing.assert_array_equal(fit.keep, np.r_[np.zeros(50, bool), np.ones(30, bool)])


def test_ransac_finds_the_lowest_plane_not_the_larger_object_top() -> None:
    points, is_object = _scene(np.random.default_rng(2))
    fit = remove_table(points, TableConfig(height=None, tolerance=0.002), seed=0)
    assert fit.method == "ransac"
    np.testing.assert_array_equal(fit.keep, is_object)
    assert fit.offset is not None and -fit.offset == pytest.approx(0.01, abs=5e-4)
    again = remove_table(points, TableConfig(height=None, tolerance=0.002), seed=0)
    np.testing.assert_array_equal(again.keep, fit.keep)


def test_ransac_keeps_a_cloud_that_is_only_the_object_top() -> None:
    rng = np.random.default_rng(3)
    top = np.column_stack([rng.uniform(0.5, 0.6, 300), rng.uniform(-0.03, 0.03, 300), np.full(300, 0.025)])
    fit = remove_table(top, TableConfig(height=None))
    assert fit.keep.all()


def test_device_clock_bounds_sampling_times_by_the_least_latency() -> None:
    from exploration.controller import DeviceClock

    clock = DeviceClock(creep_ns=0)
    base = 10_000_000_000
    latencies_ms = [3.0, 0.5, 2.0, 40.0]  # the 0.5 ms frame shows the real offset; 40 ms is a busy host
    estimates = []
    start_us = (1 << 32) - 100_000  # 0.1 s before the 32-bit device clock wraps
    for k, latency in enumerate(latencies_ms):
        device_us = start_us + k * 6667
        frame = SkinFrame(k, device_us, base + device_us * 1000 + int(latency * 1e6), np.zeros((36, 4), np.uint16), None)
        estimates.append(clock.update(frame))
    sampled = [base + (start_us + k * 6667) * 1000 for k in range(4)]
    # From the least-latency frame on, the estimate is the sampling time within that latency.
    assert all(0 <= e - t <= 0.5e6 for e, t in zip(estimates[1:], sampled[1:], strict=True))
    # The device clock wraps after 2^32 us: unwrapped, time keeps increasing.
    wrapped = SkinFrame(9, 5, base + ((1 << 32) + 5) * 1000 + 500_000, np.zeros((36, 4), np.uint16), None)
    assert 0 <= clock.update(wrapped) - (base + ((1 << 32) + 5) * 1000) <= 0.5e6


def test_device_clock_of_a_time_compressed_skin_dates_frames_in_host_time() -> None:
    from exploration.controller import DeviceClock

    # The device's clock runs twice as fast as the host's: 6.667 ms of device time between frames, 3.333 ms of host time.
    clock, unscaled = DeviceClock(creep_ns=0, scale=2.0), DeviceClock(creep_ns=0)
    base = 5_000_000_000
    latencies_ms = [2.0, 0.5, 1.0, 3.0, 0.7]
    for k, latency in enumerate(latencies_ms):
        device_us = 1_000_000 + k * 6667
        sampled = base + round(device_us * 1000 / 2.0)
        frame = SkinFrame(k, device_us, sampled + int(latency * 1e6), np.zeros((36, 4), np.uint16), None)
        estimate, naive = clock.update(frame), unscaled.update(frame)
        if k >= 1:  # from the least-latency frame on
            assert 0 <= estimate - sampled <= 0.5e6 + 1
    # Read as a real-time clock, the device seems to run ahead and the latency of the last frame is lost.
    assert naive - sampled > 0.6e6
