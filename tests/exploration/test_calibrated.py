"""A session with a force calibration: tare above every vertex, forces from the raw counts, replay."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exploration.recording_reader import read_session_file
from exploration.replaying import replay_session
from exploration.sessiondir import SessionResult
from tests.exploration.conftest import run_simulated, session_config


@pytest.fixture(scope="module")
def calibration_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from calibration.force import fit_force_calibration
    from vtac.app.benches import record_force_on_simulated_rig

    # The simulated skin of seed 0 on the indenter rig; sessions below use the same skin (seed 0).
    recording = record_force_on_simulated_rig(seed=0, trials_per_module=3, steps_per_trial=6)
    return fit_force_calibration(recording).calibration.save(tmp_path_factory.mktemp("cal") / "skin.json")


@pytest.fixture(scope="module")
def calibrated(calibration_file: Path, tmp_path_factory: pytest.TempPathFactory) -> SessionResult:
    config = session_config("small_tape", seed=0, calibration=str(calibration_file))
    return run_simulated(config, tmp_path_factory.mktemp("calibrated"))


@pytest.mark.slow
def test_calibrated_session_tares_and_records_its_calibration(calibrated: SessionResult, calibration_file: Path) -> None:
    assert calibrated.abort is None and calibrated.points > 10
    log = read_session_file(calibrated.session)
    purposes = [a["purpose"] for a in log.topic("/skin/acquisition")]
    assert purposes == ["tare", "contact"] * calibrated.vertices
    record = log.first("/session/calibration")
    assert record["source"] == str(calibration_file) and record["content"]
    assert not [e for e in log.topic("/exploration/event") if e["kind"] == "warning"]  # no tare refused


@pytest.mark.slow
def test_calibrated_session_replays_bit_for_bit_without_the_file(calibrated: SessionResult, tmp_path: Path) -> None:
    # The calibration travels in the session file: the replay needs nothing else.
    replayed = replay_session(calibrated.session, tmp_path / "again.pcd")
    assert replayed.identical is True
    assert (tmp_path / "again.pcd").read_bytes() == calibrated.cloud.read_bytes()  # type: ignore[union-attr]


@pytest.mark.slow
def test_replay_with_a_calibration_recomputes_device_forces(calibration_file: Path, tmp_path: Path) -> None:
    # Recorded without a calibration (the device's own forces), replayed with one: forces from the raw counts.
    plain = run_simulated(session_config("small_tape", seed=0), tmp_path / "plain")
    recomputed = replay_session(plain.session, tmp_path / "recomputed.pcd", calibration=str(calibration_file))
    device, fitted = np.load(plain.contacts_file), np.load(recomputed.contacts_file)  # type: ignore[arg-type]
    assert not np.array_equal(device["forces"], fitted["forces"][: len(device["forces"])]) or len(device["forces"]) != len(
        fitted["forces"]
    )
    # The fitted model agrees with the device's factory calibration to within a few percent: mostly the same contacts.
    a = set(zip(device["vertices"].tolist(), device["modules"].tolist(), strict=True))
    b = set(zip(fitted["vertices"].tolist(), fitted["modules"].tolist(), strict=True))
    assert len(a & b) >= 0.8 * max(len(a), len(b))
