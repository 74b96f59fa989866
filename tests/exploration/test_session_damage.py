"""Damaged session files: corruption and truncation found, located, the verified vertices recovered, replay's exit code."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from exploration.errors import SessionFileError
from exploration.recording_reader import read_session_file
from exploration.recording_schema import VERTEX_DONE
from exploration.sessiondir import SessionResult, read_recorded_session
from tests.exploration.conftest import run_simulated, session_config
from vtac.cli import main


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> SessionResult:
    """One short, complete session on the simulated devices (a 3 x 3 grid)."""
    result = run_simulated(session_config("small_tape", grid__step=0.03), tmp_path_factory.mktemp("recorded"))
    assert result.abort is None and result.completed == result.vertices >= 6
    return result


def _damaged_copy(tmp_path: Path, data: bytes) -> Path:
    directory = tmp_path / "session"
    directory.mkdir()
    (directory / "session.mcap").write_bytes(data)
    return directory


def _marker_ends(data: bytes) -> list[int]:
    """Byte offset just past each vertex-completed marker's payload (markers are the only payloads with crc32)."""
    return [m.end() for m in re.finditer(rb'\{"vertex":\d+,"contacts":\d+,"crc32":"[0-9a-f]{8}"\}', data)]


def _replay(directory: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict, str]:
    code = main(["replay", str(directory), "-o", str(tmp_path / "replayed.pcd"), "--json"])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def test_a_complete_session_reads_without_damage_and_replays_with_exit_0(
    recorded: SessionResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = read_session_file(recorded.session)
    assert log.complete and log.damage is None
    assert all(re.fullmatch("[0-9a-f]{8}", p["crc32"]) for p in log.topic(VERTEX_DONE))
    code, summary, err = _replay(recorded.session.parent, tmp_path, capsys)
    assert code == 0 and err == "" and summary["identical"] is True and "damage" not in summary


def test_garbage_bytes_are_located_and_the_vertices_before_them_recovered(
    recorded: SessionResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(recorded.session.read_bytes())
    ends = _marker_ends(bytes(data))
    offset = ends[2] + 100  # inside vertex 3's records
    data[offset : offset + 50_000] = np.random.default_rng(0).integers(0, 256, 50_000, dtype=np.uint8).tobytes()
    directory = _damaged_copy(tmp_path, bytes(data))

    session = read_recorded_session(directory)
    (damage,) = session.damage
    assert damage.kind == "corrupt" and damage.vertex == 3 and damage.recovered == (0, 1, 2)
    assert ends[2] <= damage.offset <= offset + 50_000
    assert sorted(session.contacts) == [0, 1, 2]
    original = read_recorded_session(recorded.session.parent)
    for vertex in range(3):
        np.testing.assert_array_equal(session.contacts[vertex].points, original.contacts[vertex].points)

    code, summary, err = _replay(directory, tmp_path, capsys)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("vtac replay: error: ") and "Traceback" not in err
    assert f"corrupt at byte {damage.offset} in vertex 3" in err and "session.mcap" in err
    assert f"holds 3 of {recorded.vertices} vertices" in err
    assert summary["completed"] == 3 and summary["identical"] is True
    assert summary["damage"][0]["offset"] == damage.offset and (tmp_path / "replayed.pcd").is_file()


def test_a_bit_flip_that_still_parses_is_a_checksum_mismatch_in_its_vertex(recorded: SessionResult, tmp_path: Path) -> None:
    data = bytearray(recorded.session.read_bytes())
    contacts_of_4 = data.index(b'{"vertex":4,"modules":')
    digit = data.index(b'"points":[[', contacts_of_4) + len(b'"points":[[') + 3  # a digit of the first coordinate
    assert chr(data[digit]).isdigit()
    data[digit] ^= 1  # still a digit: the JSON parses, one coordinate changed
    directory = _damaged_copy(tmp_path, bytes(data))
    session = read_recorded_session(directory)
    (damage,) = session.damage
    assert damage.kind == "corrupt" and damage.vertex == 4 and "checksum mismatch" in damage.detail
    ends = _marker_ends(bytes(data))
    assert damage.offset == ends[3]  # the checked range starts right after vertex 3's marker
    assert sorted(session.contacts) == [0, 1, 2, 3]  # vertex 4 (and everything after) is not trusted


def test_many_bit_flips_give_one_line_and_exit_2(
    recorded: SessionResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(recorded.session.read_bytes())
    rng = np.random.default_rng(1)
    for position in rng.integers(len(data) // 2, len(data), 200):
        data[position] ^= 1 << int(rng.integers(0, 8))
    directory = _damaged_copy(tmp_path, bytes(data))
    code, summary, err = _replay(directory, tmp_path, capsys)
    assert code == 2 and err.count("\n") == 1 and "corrupt at byte" in err
    assert 0 < summary["completed"] < recorded.vertices


def test_flips_before_the_first_vertex_leave_nothing_and_say_so(
    recorded: SessionResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(recorded.session.read_bytes())
    data[_marker_ends(bytes(data))[0] - 300] ^= 0x10
    directory = _damaged_copy(tmp_path, bytes(data))
    with pytest.raises(SessionFileError, match=r"corrupt at byte \d+ in vertex 0 .*nothing readable"):
        read_recorded_session(directory)
    assert main(["replay", str(directory), "-o", str(tmp_path / "replayed.pcd")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vtac replay: error: ") and err.count("\n") == 1
    assert not (tmp_path / "replayed.pcd").exists()


def test_truncation_anywhere_keeps_a_verified_prefix_and_says_truncated(recorded: SessionResult, tmp_path: Path) -> None:
    data = recorded.session.read_bytes()
    ends = _marker_ends(data)
    for i, cut in enumerate(range(ends[0], len(data), len(data) // 23)):
        path = tmp_path / f"cut{i}.mcap"
        path.write_bytes(data[:cut])
        log = read_session_file(path)
        vertices = [p["vertex"] for p in log.topic(VERTEX_DONE)]
        assert vertices == list(range(len(vertices))) and vertices == [v for v, end in enumerate(ends) if end <= cut]
        assert log.damage is not None and log.damage.kind == "truncated" and log.damage.offset <= cut
        assert log.damage.recovered == tuple(vertices)


def test_a_truncated_session_replays_what_it_holds_and_exits_3(
    recorded: SessionResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = recorded.session.read_bytes()
    cut = _marker_ends(data)[3] + 5000  # a crash while vertex 4 was being explored
    directory = _damaged_copy(tmp_path, data[:cut])
    code, summary, err = _replay(directory, tmp_path, capsys)
    assert code == 3 and summary["completed"] == 4 and summary["identical"] is True
    assert err.startswith("vtac replay: incomplete session: ") and err.count("\n") == 1
    assert "truncated at byte" in err and "in vertex 4" in err and "--resume" in err


def test_a_truncated_tail_after_the_last_vertex_is_a_warning(
    recorded: SessionResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = recorded.session.read_bytes()
    directory = _damaged_copy(tmp_path, data[: _marker_ends(data)[-1] + 40])
    code, summary, err = _replay(directory, tmp_path, capsys)
    assert code == 0 and summary["completed"] == recorded.vertices
    assert err.startswith("vtac replay: warning: ") and "truncated" in err and "after the last vertex" in err


def test_a_resumption_file_damaged_before_its_first_message_leaves_the_earlier_files(
    recorded: SessionResult, tmp_path: Path
) -> None:
    directory = _damaged_copy(tmp_path, recorded.session.read_bytes())
    shutil.copy(recorded.session, directory / "session.resume-1.mcap")
    resumed = bytearray((directory / "session.resume-1.mcap").read_bytes())
    resumed[40:200] = bytes(160)
    (directory / "session.resume-1.mcap").write_bytes(bytes(resumed))
    session = read_recorded_session(directory)
    assert session.completed == recorded.vertices
    assert [d.path.name for d in session.damage] == ["session.resume-1.mcap"]


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A session interrupted after vertex 5 (closed, intact), kept as it was aborted."""
    directory = tmp_path_factory.mktemp("interrupted")

    def interrupt_after_vertex_5(progress: object) -> None:
        if getattr(progress, "vertex", None) == 5:
            raise KeyboardInterrupt

    result = run_simulated(session_config("small_tape", grid__step=0.03), directory, progress=interrupt_after_vertex_5)
    assert result.abort is not None and result.completed == 6
    return directory


def test_an_aborted_session_replays_its_vertices_and_exits_3(
    interrupted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    directory = tmp_path / "session"
    shutil.copytree(interrupted, directory)
    code, summary, err = _replay(directory, tmp_path, capsys)
    assert code == 3 and summary["completed"] == 6 and summary["identical"] is True and "damage" not in summary
    assert err.startswith("vtac replay: incomplete session: the session was aborted") and err.count("\n") == 1


def test_damage_that_leaves_a_hole_before_a_resumption_is_replayed_around_and_not_resumed(
    interrupted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    directory = tmp_path / "session"
    shutil.copytree(interrupted, directory)
    config = read_recorded_session(directory).config
    resumed = run_simulated(config, directory, resume=True)  # vertices 6.. in session.resume-1.mcap
    assert resumed.completed == resumed.vertices
    data = bytearray((directory / "session.mcap").read_bytes())
    contacts_of_3 = data.index(b'{"vertex":3,"modules":')
    data[data.index(b'"points":[[', contacts_of_3) + 14] ^= 1
    (directory / "session.mcap").write_bytes(bytes(data))

    session = read_recorded_session(directory)
    assert session.lost == [3, 4, 5] and sorted(session.contacts) == [0, 1, 2, *range(6, resumed.vertices)]
    code, summary, err = _replay(directory, tmp_path, capsys)
    assert code == 2 and summary["completed"] == resumed.vertices - 3
    assert "corrupt at byte" in err and "in vertex 3" in err
    with pytest.raises(SessionFileError, match=r"vertices 3-5 are lost to damage .* a resumption cannot fill them"):
        run_simulated(config, directory, resume=True)
