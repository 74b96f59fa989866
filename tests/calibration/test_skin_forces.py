"""The one owner of counts -> forces and of the tare, over the real serial and CAN drivers of a simulated skin."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from calibration.errors import TareRejectedError
from calibration.model import ProcedureRecord, SkinCalibration
from calibration.skin_forces import CalibratedSkin, NoForcesError
from drivers.sim.skin_driver import open_simulated_skin
from drivers.skin.base import SkinFrame

SEED = 7  # the optics of tests/calibration/conftest.py's ``fitted`` calibration


def _load(module: int = 14, fz: float = -1.5) -> np.ndarray:
    load = np.zeros((36, 3))
    load[module, 2] = fz
    return load


def test_the_driver_delivers_counts_and_the_adapter_the_calibrations_forces(fitted: SkinCalibration) -> None:
    load = _load()
    with open_simulated_skin(lambda: load, seed=SEED, noise_counts=0.0) as (driver, _device):
        skin = CalibratedSkin(driver, fitted)
        (frame,) = skin.wait_frames(1, timeout=5.0)
        raw = driver.latest()
        assert raw is not None and raw.forces is None
        assert frame.forces is not None and skin.source == "calibration"
        np.testing.assert_allclose(frame.forces[14], load[14], atol=0.1)
        assert np.linalg.norm(np.delete(frame.forces, 14, axis=0), axis=1).max() < 0.1
        for _ in range(50):  # converted once per driver frame: the same object while no new frame arrived
            before, first, second, after = driver.latest(), skin.latest(), skin.latest(), driver.latest()
            if before is after:
                assert first is not None and first is second and first.forces is not None
                break
        else:
            pytest.fail("the driver's latest frame changed between every pair of reads")
        with pytest.raises(NoForcesError, match="counts only"):
            CalibratedSkin(driver).forces([raw])


def test_a_can_skin_is_read_through_its_factory_model() -> None:
    load = _load(fz=-2.0)
    with open_simulated_skin(lambda: load, transport="can", seed=3, noise_counts=0.0) as (driver, device):
        skin = CalibratedSkin(driver, factory=device.factory_calibration)
        frames = skin.wait_frames(3, timeout=5.0)
        assert skin.source == "factory" and not skin.can_tare
    forces = skin.forces(frames)
    assert forces.shape == (3, 36, 3)
    np.testing.assert_allclose(forces[:, 14], np.repeat(load[None, 14], 3, axis=0), atol=0.05)


def test_a_tare_reaches_every_reader(fitted: SkinCalibration) -> None:
    assert fitted.tare_counts is not None
    # A zero 15 counts off on every channel (a warmed-up skin against its morning tare): within what a tare
    # accepts as drift (0.3 N equivalent), yet a load on an idle skin.
    drifted = fitted.with_tare(fitted.tare_counts + 15.0, ProcedureRecord("2026-01-01T00:00:00Z", "tare", {}))
    heard: list[SkinFrame] = []
    lock = threading.Lock()

    def listen(frame: SkinFrame) -> None:
        with lock:
            heard.append(frame)

    with open_simulated_skin(lambda: np.zeros((36, 3)), seed=SEED, noise_counts=1.0) as (driver, _device):
        skin = CalibratedSkin(driver, drifted)
        skin.add_listener(listen)
        before = skin.forces(skin.wait_frames(5, timeout=5.0))
        assert np.linalg.norm(before, axis=2).max() > 0.12
        result = skin.tare(skin.wait_frames(30, timeout=5.0), np.zeros((1, 6)))
        assert result.n_frames == 30 and skin.calibration is not drifted
        assert skin.calibration.records["tare"].procedure == "tare"  # type: ignore[union-attr]
        with lock:
            heard.clear()
        after = skin.wait_frames(5, timeout=5.0)
        latest = skin.latest()
        with lock:
            listened = list(heard)
        skin.remove_listener(listen)
    assert listened and latest is not None and latest.forces is not None
    for frames in (after, listened[-3:], [latest]):
        assert np.linalg.norm(skin.forces(frames), axis=2).max() < 0.05
        assert all(f.forces is not None and np.linalg.norm(f.forces, axis=1).max() < 0.05 for f in frames)


def test_a_tare_under_load_is_refused_and_keeps_the_zero(fitted: SkinCalibration) -> None:
    load = _load(fz=-0.8)
    with open_simulated_skin(lambda: load, seed=SEED, noise_counts=0.0) as (driver, _device):
        skin = CalibratedSkin(driver, fitted)
        with pytest.raises(TareRejectedError, match="module 14"):
            skin.tare(skin.wait_frames(20, timeout=5.0))
        assert skin.calibration is fitted
        with pytest.raises(NoForcesError, match="force models"):
            CalibratedSkin(driver).tare(skin.wait_frames(20, timeout=5.0))


def test_another_reader_leaves_the_first_as_it_was(fitted: SkinCalibration) -> None:
    with open_simulated_skin(lambda: _load(), seed=SEED, noise_counts=0.0) as (driver, _device):
        skin = CalibratedSkin(driver, fitted)
        other = skin.using(None)
        assert other.skin is driver and other.source == "device" and skin.source == "calibration"
        skin.use(None)
        assert skin.source == "device" and skin.calibration is None
