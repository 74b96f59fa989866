"""Session files fuzzed: bit flips, garbage, insertions, deletions and cuts never give a traceback or silent acceptance.

The property reads a mutated copy of a real recorded session. Either the reader refuses it
(:class:`~exploration.errors.SessionFileError`, one line at the CLI), or every vertex it
accepts is bit for bit the recorded one and lies wholly before the first changed byte.
Normal runs try ``FAST_EXAMPLES``; ``bench/fuzz_sessions.py`` runs the same property with 10,000.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exploration.errors import SessionFileError
from exploration.sessiondir import RecordedSession, read_recorded_session
from tests.exploration.conftest import run_simulated, session_config
from vtac.cli import main

FAST_EXAMPLES = 100


@dataclass(frozen=True)
class Recorded:
    """A recorded session's bytes, what its reader gives, and where each vertex's marker ends."""

    data: bytes
    session: RecordedSession
    marker_ends: list[int]


def record_session(directory: Path) -> Recorded:
    """A short complete session (a 3 x 3 grid on the simulated devices) in ``directory``."""
    result = run_simulated(session_config("small_tape", grid__step=0.03), directory)
    assert result.abort is None and result.completed == result.vertices
    data = result.session.read_bytes()
    ends = [m.end() for m in re.finditer(rb'\{"vertex":\d+,"contacts":\d+,"crc32":"[0-9a-f]{8}"\}', data)]
    return Recorded(data, read_recorded_session(directory), ends)


def mutations(size: int) -> st.SearchStrategy[list[tuple[str, int, bytes]]]:
    """One to three edits of a file of ``size`` bytes: (kind, offset, bytes or a length/bit)."""
    # Hypothesis favours small integers (the file's header and start); half the offsets are uniform over the file
    # (a Random seeded by Hypothesis: its own draws favour small values too).
    offset = st.one_of(st.integers(0, size - 1), st.randoms(use_true_random=True).map(lambda r: r.randrange(size)))
    edit = st.one_of(
        st.tuples(st.just("flip"), offset, st.integers(0, 7).map(lambda b: bytes([1 << b]))),
        st.tuples(st.just("overwrite"), offset, st.binary(min_size=1, max_size=64)),
        st.tuples(st.just("insert"), offset, st.binary(min_size=1, max_size=64)),
        st.tuples(st.just("delete"), offset, st.integers(1, 4096).map(lambda n: n.to_bytes(2, "little"))),
        st.tuples(st.just("cut"), offset, st.just(b"")),
    )
    return st.lists(edit, min_size=1, max_size=3)


def mutate(data: bytes, edits: list[tuple[str, int, bytes]]) -> bytes:
    out = bytearray(data)
    for kind, offset, value in edits:
        offset = min(offset, len(out))
        if kind == "flip" and offset < len(out):
            out[offset] ^= value[0]
        elif kind == "overwrite":
            out[offset : offset + len(value)] = value
        elif kind == "insert":
            out[offset:offset] = value
        elif kind == "delete":
            del out[offset : offset + int.from_bytes(value, "little")]
        elif kind == "cut":
            del out[offset:]
    return bytes(out)


def first_difference(a: bytes, b: bytes) -> int | None:
    n = min(len(a), len(b))
    diff = np.flatnonzero(np.frombuffer(a[:n], np.uint8) != np.frombuffer(b[:n], np.uint8))
    if len(diff):
        return int(diff[0])
    return None if len(a) == len(b) else n


def check_mutated(recorded: Recorded, directory: Path, mutated: bytes) -> str:
    """Read the mutated session in ``directory``; return the outcome ("refused", "damaged", "intact")."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "session.mcap").write_bytes(mutated)
    try:
        session = read_recorded_session(directory)
    except SessionFileError as exc:
        assert str(exc).strip() and "\n" not in str(exc).strip()
        return "refused"
    changed = first_difference(recorded.data, mutated)
    for vertex, contacts in session.contacts.items():
        original = recorded.session.contacts[vertex]
        assert np.array_equal(contacts.points, original.points) and np.array_equal(contacts.modules, original.modules)
        assert np.array_equal(contacts.forces, original.forces) and np.array_equal(contacts.T_base_ee, original.T_base_ee)
        # Accepted only if nothing it depends on changed: its bytes end before the first changed byte.
        assert changed is None or recorded.marker_ends[vertex] <= changed, (vertex, changed)
    if changed is not None and changed < recorded.marker_ends[-1]:
        assert session.damage, "bytes a vertex depends on changed, yet no damage reported"
    return "damaged" if session.damage else "intact"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    return record_session(tmp_path_factory.mktemp("fuzz-source"))


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def test_mutated_session_files_are_refused_or_verified(recorded: Recorded, scratch: Path) -> None:
    @settings(max_examples=FAST_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(edits=mutations(len(recorded.data)))
    def property_(edits: list[tuple[str, int, bytes]]) -> None:
        check_mutated(recorded, scratch / "session", mutate(recorded.data, edits))

    property_()


def test_replay_of_mutated_sessions_is_one_line_and_a_documented_code(
    recorded: Recorded, scratch: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    @settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(edits=mutations(len(recorded.data)))
    def property_(edits: list[tuple[str, int, bytes]]) -> None:
        directory = scratch / "replayed"
        shutil.rmtree(directory, ignore_errors=True)
        directory.mkdir()
        (directory / "session.mcap").write_bytes(mutate(recorded.data, edits))
        code = main(["replay", str(directory), "-o", str(directory / "out.pcd")])
        err = capsys.readouterr().err
        assert code in (0, 2, 3) and "Traceback" not in err
        assert code == 0 or err.count("\n") == 1, err

    property_()
