from __future__ import annotations

import json
from pathlib import Path

import pytest

from calibration.model import SkinCalibration, nominal_calibration
from vtac.cli import main


@pytest.mark.slow  # about 10 s: a whole (short) indenter run through the serial driver
def test_record_fit_show_tare(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recording, cal, png = tmp_path / "rec.npz", tmp_path / "cal.json", tmp_path / "cal.png"
    assert main(["calibrate", "record-force", "-o", str(recording), "--trials", "3", "--steps", "4", "--seed", "2"]) == 0
    assert main(["calibrate", "force", "--recording", str(recording), "-o", str(cal)]) == 0
    out = capsys.readouterr().out
    assert "SK-5C000002" in out and "36/36 modules usable" in out
    loaded = SkinCalibration.load(cal, expected_serial="SK-5C000002")
    assert loaded.has_force

    assert main(["calibrate", "show", str(cal), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "skin SK-5C000002" in out and "force-fit" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["calibrate", "show", str(cal), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["serial_number"] == "SK-5C000002"

    assert main(["calibrate", "tare", "--seed", "2", "--calibration", str(cal)]) == 0
    assert SkinCalibration.load(cal).records["tare"].procedure == "tare"
    # A steady 2 N on a module: refused, one line, exit 2, the file untouched.
    before = cal.read_text()
    assert main(["calibrate", "tare", "--seed", "2", "--calibration", str(cal), "--load-n", "2"]) == 2
    assert "tare rejected: module 14" in capsys.readouterr().err
    assert cal.read_text() == before


def test_calibration_of_another_skin_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    other = nominal_calibration("SK-OTHER").save(tmp_path / "other.json")
    assert main(["calibrate", "tare", "--seed", "1", "--calibration", str(other)]) == 2
    err = capsys.readouterr().err
    assert "SK-OTHER" in err and "SK-5C000001" in err and len(err.strip().splitlines()) == 1


def test_missing_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "show", str(tmp_path / "nope.json")]) == 2
    assert "nope.json" in capsys.readouterr().err


def _unusable_calibration(path: Path, serial: str) -> Path:
    import numpy as np

    from calibration.force_model import ModuleForceModel
    from calibration.model import ProcedureRecord

    models = [ModuleForceModel.uncalibrated()] * 36
    return nominal_calibration(serial).with_force(models, np.full((36, 4), 2800.0), ProcedureRecord("", "force-fit")).save(path)


def test_force_fit_without_usable_module_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recording, cal = tmp_path / "rec.npz", tmp_path / "cal.json"
    assert main(["calibrate", "record-force", "-o", str(recording), "--trials", "2", "--steps", "3"]) == 0
    capsys.readouterr()
    assert main(["calibrate", "force", "--recording", str(recording), "-o", str(cal)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(recording) in err[0] and "no module could be calibrated" in err[0]
    assert not cal.exists()
    data = recording.read_bytes()
    recording.write_bytes(data[: len(data) // 3])  # a recording cut short
    assert main(["calibrate", "force", "--recording", str(recording), "-o", str(cal)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(recording) in err[0] and "damaged" in err[0]


def test_tare_without_a_previous_zero_says_it_cannot_see_a_steady_load(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "tare", "--seed", "1", "--load-n", "5", "--frames", "10", "-o", str(tmp_path / "t.json")]) == 0
    captured = capsys.readouterr()
    assert "from 10 frames" in captured.out
    assert "could not be detected" in captured.err


def test_tare_refusals_before_any_device(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "tare", "--skin", "serial:/dev/null", "--load-n", "1"]) == 2
    assert "--load-n loads the simulated skin only" in capsys.readouterr().err


def test_tare_config_with_too_few_frames_reads_nothing() -> None:
    from calibration.errors import InsufficientDataError
    from calibration.tare import TareConfig, tare_skin

    class Untouchable:  # any call to the skin would fail the test
        def __getattr__(self, name: str) -> object:
            raise AssertionError(f"the skin was used: {name}")

    with pytest.raises(InsufficientDataError, match="at least 10 frames, asked for 3"):
        tare_skin(Untouchable(), nominal_calibration("SK-X"), config=TareConfig(n_frames=3))  # type: ignore[arg-type]


def test_a_calibration_without_usable_module_is_refused_by_a_session(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    cal = _unusable_calibration(tmp_path / "cal.json", "SK-5C000000")
    out = tmp_path / "session"
    assert main(["explore", "--object", "hairpin", "--calibration", str(cal), "-o", str(out), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(cal) in err[0] and "usable force model" in err[0]
    assert not (out / "session.mcap").exists()
