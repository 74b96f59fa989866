"""Full simulated sessions through the real drivers: the cloud, replay, resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exploration.errors import SessionFileError
from exploration.recording_reader import read_session_file
from exploration.replaying import replay_session
from exploration.sessiondir import SessionResult, read_recorded_session
from recognition.clouds import load_points
from tests.exploration.conftest import POSES, run_simulated, session_config, top_surface_errors


@pytest.mark.parametrize("name", list(POSES))
def test_cloud_lies_on_the_top_surface_and_covers_it(explored: dict[str, SessionResult], name: str) -> None:
    result = explored[name]
    assert result.abort is None and result.completed == result.vertices > 0
    points = load_points(result.cloud)  # type: ignore[arg-type]
    assert len(points) == result.points > 10
    distance, on_object, coverage = top_surface_errors(name, result.cloud_points)
    # A point is a module centre on the skin's surface: sunk into the object by its pad's compression
    # (about 0.5-2 mm at these forces), or beside an edge its 4 mm pad overlaps.
    assert np.all(np.abs(distance) < 0.0035) and np.mean(np.abs(distance)) < 0.0015
    assert on_object.mean() > 0.4  # the hairpin's wires are thinner than the module pitch
    assert np.mean(coverage < 0.006) > 0.9  # every part of the top has a point within 6 mm


def test_session_file_holds_every_channel(explored: dict[str, SessionResult]) -> None:
    result = explored["hairpin"]
    log = read_session_file(result.session)
    assert log.complete and not log.truncated_tail
    topics = {m.topic for m in log.messages}
    expected = {"/session/config", "/session/calibration", "/skin/raw", "/skin/acquisition", "/arm/command", "/arm/result"}
    assert expected | {"/arm/state", "/exploration/contacts", "/exploration/vertex_done", "/exploration/event"} <= topics
    start = log.first("/session/config")
    assert start["config"]["object"]["name"] == "hairpin" and start["world"]["object"] == "hairpin"
    assert [p["vertex"] for p in log.topic("/exploration/vertex_done")] == list(range(result.vertices))
    # Contacts are computed from the measured pose recorded just before them.
    contacts = log.topic("/exploration/contacts")
    assert all(np.asarray(c["T_base_ee"]).shape == (4, 4) for c in contacts)


@pytest.mark.parametrize("name", ["hairpin", "small_tape"])
def test_replay_reproduces_the_cloud_bit_for_bit(explored: dict[str, SessionResult], name: str, tmp_path: Path) -> None:
    result = explored[name]
    replayed = replay_session(result.session, tmp_path / "cloud.pcd")
    assert replayed.identical is True
    assert replayed.cloud is not None and result.cloud is not None
    assert replayed.cloud.read_bytes() == result.cloud.read_bytes()
    original, again = np.load(result.contacts_file), np.load(replayed.contacts_file)  # type: ignore[arg-type]
    for key in original.files:
        assert np.array_equal(original[key], again[key]), key


def test_replay_with_another_beta_recomputes_from_the_raw_stream(explored: dict[str, SessionResult], tmp_path: Path) -> None:
    result = explored["small_tape"]
    strict = replay_session(result.session, tmp_path / "strict.pcd", beta=2.0)
    assert strict.identical is None
    original = np.load(result.contacts_file)  # type: ignore[arg-type]
    again = np.load(strict.contacts_file)  # type: ignore[arg-type]
    assert 0 < len(again["points"]) < len(original["points"])
    assert np.all(np.linalg.norm(again["forces"], axis=1) >= 2.0)
    # A beta above the recorded per-module press cap is fine: the motions are the recorded ones.
    stricter = replay_session(result.session, tmp_path / "stricter.pcd", beta=4.5)
    assert stricter.contacts < strict.contacts
    # Every strict contact was a contact at beta = 0.8 N, at the same place with the same force.
    keys = {(v, m) for v, m in zip(original["vertices"], original["modules"], strict=True)}
    assert all((v, m) in keys for v, m in zip(again["vertices"], again["modules"], strict=True))


@pytest.mark.slow
def test_resume_after_an_interruption_gives_the_uninterrupted_cloud(tmp_path: Path) -> None:
    # A noise-free skin: the re-pressed vertices then measure what the uninterrupted run measured.
    # (With sensor noise, a module within the noise of beta may flip; the presses are the same.)
    config = session_config("allen_key")
    quiet = {"noise_counts": 0.0}
    reference = run_simulated(config, tmp_path / "reference", skin_device=quiet)
    tmp_path = tmp_path / "interrupted"

    def interrupt_after_vertex_4(progress: object) -> None:
        if getattr(progress, "vertex", None) == 4:
            raise KeyboardInterrupt

    aborted = run_simulated(config, tmp_path, skin_device=quiet, progress=interrupt_after_vertex_4)
    assert aborted.abort is not None and aborted.abort.reason == "interrupted"
    assert aborted.abort.vertex == 5 and aborted.completed == 5 and aborted.abort.retracted
    with pytest.raises(SessionFileError, match="holds a session"):
        run_simulated(config, tmp_path, skin_device=quiet)
    resumed = run_simulated(config, tmp_path, skin_device=quiet, resume=True)
    assert resumed.abort is None and resumed.completed == resumed.vertices
    assert [p.name for p in resumed.segments] == ["session.mcap", "session.resume-1.mcap"]
    assert resumed.aborts == 1
    a, b = np.load(reference.contacts_file), np.load(resumed.contacts_file)  # type: ignore[arg-type]
    # The vertices after the interruption are pressed from another arm position: the same contacts at the same
    # places within a micrometre, except that a module whose force is within a millinewton of beta (the
    # force payload's resolution) may flip.
    keys_a = {(int(v), int(m)): p for v, m, p in zip(a["vertices"], a["modules"], a["points"], strict=True)}
    keys_b = {(int(v), int(m)): p for v, m, p in zip(b["vertices"], b["modules"], b["points"], strict=True)}
    assert len(set(keys_a) ^ set(keys_b)) <= max(1, len(keys_a) // 50)
    for key in set(keys_a) & set(keys_b):
        np.testing.assert_allclose(keys_a[key], keys_b[key], rtol=0, atol=1e-6)
    before = a["vertices"] < 5  # recorded before the interruption: the very same presses
    np.testing.assert_array_equal(a["points"][before], b["points"][b["vertices"] < 5])
    # The replay of a resumed session walks both files.
    replayed = replay_session(tmp_path, tmp_path / "replay.pcd")
    assert replayed.identical is True and replayed.points == resumed.points
    assert read_recorded_session(tmp_path).completed == resumed.vertices


def test_an_existing_session_is_never_overwritten(explored: dict[str, SessionResult]) -> None:
    result = explored["hairpin"]
    config = session_config("hairpin")
    before = result.session.read_bytes()
    with pytest.raises(SessionFileError):
        run_simulated(config, result.session.parent)
    assert result.session.read_bytes() == before


def test_replay_arm_refuses_to_diverge_from_the_recording(explored: dict[str, SessionResult]) -> None:
    from drivers.arm.base import ImpedanceParams, pose
    from exploration.armlog import ReplayArm, limits_from_dict
    from exploration.errors import ReplayMismatch

    log = read_session_file(explored["hairpin"].session)
    limits = limits_from_dict(log.first("/session/config")["arm"]["limits"])
    arm = ReplayArm(log.topic("/arm/command"), log.topic("/arm/result"), limits)
    with pytest.raises(ReplayMismatch, match="move_to"):
        arm.move_to(pose((0.5, 0.0, 0.1)), 0.1)  # the recording starts with set_impedance
    arm = ReplayArm(log.topic("/arm/command"), log.topic("/arm/result"), limits)
    arm.set_impedance(ImpedanceParams())
    with pytest.raises(ReplayMismatch, match="recording moved to"):
        arm.move_to(pose((0.5, 0.0, 0.1)), 0.1)


def test_live_view_marks_modules_at_or_above_beta() -> None:
    from drivers.skin.base import SkinFrame
    from exploration.view import LiveView

    forces = np.zeros((36, 3))
    forces[7, 2] = -1.0
    forces[30, 2] = -0.5

    class OneFrame:
        def latest(self) -> SkinFrame:
            return SkinFrame(12, 0, 0, np.zeros((36, 4), np.uint16), forces)

    text = LiveView(OneFrame(), beta=0.8, enabled=False).heatmap()  # type: ignore[arg-type]
    lines = text.splitlines()
    assert lines[0].startswith("skin  frame 12") and len(lines) == 7
    assert lines[2].count("[") == 1 and lines[2][2:].index("[") == 3 * 1  # row 1, column 1 (module 7)
    assert "[" not in lines[6]  # module 30 at 0.5 N is shaded but not a contact


@pytest.mark.slow
def test_table_contacts_are_filtered_by_a_known_height_and_by_ransac(tmp_path: Path) -> None:
    from exploration.config import TableConfig
    from exploration.sessiondir import assemble_cloud

    # A light beta and a grid reaching past the tape: presses beside it end on the table with contacts.
    config = session_config("small_tape", grid__step=0.03, grid__margin=0.02, press__beta=0.12)
    result = run_simulated(config, tmp_path)
    # The configured table height: the session records and uses it.
    assert result.abort is None and result.table_method == "config" and result.table_points > 20
    recorded = read_recorded_session(tmp_path)
    assert recorded.config.table.height == 0.0
    arrays = np.load(result.contacts_file)  # type: ignore[arg-type]
    table, points = arrays["table"], arrays["points"]
    assert np.all((points[table, 2] < 0.0) & (points[table, 2] > -0.0015))  # below the top by the pads' compression
    assert np.all(result.cloud_points[:, 2] > 0.005)  # only the tape (12 mm tall) is left
    # Without the known height, RANSAC finds the same table plane.
    unknown = recorded.config.replace(table=TableConfig())
    contacts = list(recorded.contacts.values())
    cloud, fit, _ = assemble_cloud(contacts, unknown)
    assert fit.method == "ransac"
    np.testing.assert_array_equal(cloud, result.cloud_points)


def test_a_finished_session_leaves_no_listener_on_the_skin(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from exploration.session import run_session
    from vtac.app.cell import simulated_devices

    config = session_config("small_tape")
    assert config.object.name is not None
    with simulated_devices(config.object.name, config.object.pose, seed=config.seed) as devices:
        result = run_session(config, devices, tmp_path)
        assert result.abort is None
        with caplog.at_level("ERROR"):
            devices.skin.wait_frames(20, timeout=5.0)  # the stream goes on after the session's file is closed
    assert not [r for r in caplog.records if "listener" in r.getMessage()], [r.getMessage() for r in caplog.records]
