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
