from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import write_cloud
from vtac import __version__
from vtac.cli import main


def run_vtac(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "vtac", *args], capture_output=True, text=True, timeout=120)


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_help_lists_info() -> None:
    result = run_vtac("--help")
    assert result.returncode == 0
    assert "info" in result.stdout


def test_info_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pts = np.array([[0, 0, 0], [0.1, 0.2, 0.3], [np.nan, 1, 1]])
    a = write_cloud(tmp_path / "a.pcd", pts)
    b = write_cloud(tmp_path / "b.xyz", pts[:2] + 1)
    assert main(["info", str(a), str(b), "--json"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["path"] for line in lines] == [str(a), str(b)]
    assert lines[0]["points"] == 2 and lines[0]["dropped"] == 1
    assert lines[0]["extent"] == pytest.approx([0.1, 0.2, 0.3])
    assert lines[1]["centroid"] == pytest.approx([1.05, 1.1, 1.15])


def test_info_text(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_cloud(tmp_path / "a.ply", np.eye(3))
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "points    3" in out and "centroid" in out


@pytest.mark.parametrize(
    ("name", "content"),
    [("malformed.pcd", "this is not a cloud\n"), ("empty.xyz", ""), ("nan.xyz", "nan nan nan\ninf 0 0\n")],
)
def test_info_bad_cloud_one_line_exit_2(tmp_path: Path, name: str, content: str) -> None:
    path = tmp_path / name
    path.write_text(content)
    result = run_vtac("info", str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert str(path) in lines[0]
    assert "Traceback" not in result.stderr


def test_debug_shows_traceback(tmp_path: Path) -> None:
    path = tmp_path / "empty.xyz"
    path.write_text("")
    result = run_vtac("--debug", "info", str(path))
    assert result.returncode != 0
    assert "Traceback" in result.stderr


def test_missing_file_exit_2(tmp_path: Path) -> None:
    result = run_vtac("info", str(tmp_path / "nope.pcd"))
    assert result.returncode == 2
    assert "no such file" in result.stderr


def test_os_errors_name_the_path_without_errno_wording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    assert main(["calibrate", "show", str(blocker / "cal.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"vtac calibrate: error: {blocker / 'cal.json'}: {blocker} is a file, not a directory"
    assert main(["calibrate", "show", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == f"vtac calibrate: error: {tmp_path}: is a directory, not a file"
    assert main(["calibrate", "show", str(tmp_path / "missing.json")]) == 2
    assert capsys.readouterr().err.strip() == f"vtac calibrate: error: {tmp_path / 'missing.json'}: no such file or directory"


def test_os_error_messages(tmp_path: Path) -> None:
    import errno
    import os

    from vtac.cli import os_error_message

    blocker = tmp_path / "afile"
    blocker.write_text("x")
    exists = FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(blocker))
    assert os_error_message(exists) == f"{blocker}: exists as a file where a directory is needed"
    moved = OSError(errno.EXDEV, os.strerror(errno.EXDEV), "a", None, "b")
    assert os_error_message(moved) == "a -> b: invalid cross-device link"
    assert os_error_message(OSError("plain")) == "plain"
