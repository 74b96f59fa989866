"""Replay a recorded session: the same controller on replay devices built from the recording, the cloud
recomputed from the raw skin stream (bit for bit, or with another contact threshold or calibration)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from calibration.skin_forces import CalibratedSkin
from drivers.skin.base import DEFAULT_T_EE_SKIN, SkinIdentity
from exploration.armlog import ReplayArm, limits_from_dict
from exploration.config import SessionConfig
from exploration.contacts import Contacts, module_positions_ee
from exploration.controller import Controller
from exploration.recording import session_segments
from exploration.recording_schema import VERTEX_DONE
from exploration.replay import session_skin
from exploration.sessiondir import (
    Progress,
    ProgressCallback,
    RecordedSession,
    SessionResult,
    assemble_cloud,
    check_replay_output,
    cloud_geometry,
    read_recorded_session,
    write_outputs,
)
from exploration.setup import calibration_from_record, load_calibration, table_method


def replay_session(
    session: str | Path,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    beta: float | None = None,
    calibration: str | None = None,
    progress: ProgressCallback | None = None,
    anytime: Any = None,
) -> SessionResult:
    """Run the controller again on replay devices built from a recording and rebuild the cloud.

    With the recorded settings the contacts are the recorded ones bit for bit
    (``identical`` in the result); ``beta`` or ``calibration`` recompute them from the raw
    skin stream (the motions stay the recorded ones).

    Parameters
    ----------
    session
        Session directory or file.
    output
        Cloud file to write (default ``replay.pcd`` in the session directory), its contacts beside it;
        never one of the session's own files (:func:`check_replay_output`).
    overwrite
        Replace existing output files.
    anytime
        An :class:`exploration.anytime.AnytimeRecognizer` fed every replayed press as the session fed it:
        its ``history`` is the posterior after each (see :func:`exploration.anytime.compare_decisions`).
    """
    started = time.monotonic()
    segments = session_segments(session)
    cloud_path = Path(output) if output is not None else segments[0].parent / "replay.pcd"
    check_replay_output(segments, cloud_path, overwrite=overwrite)
    recorded = read_recorded_session(session)
    config = _replay_config(recorded.config, beta)
    total = len(recorded.plan)
    contacts = _replay_vertices(recorded, config, calibration, progress, anytime)
    recomputed = beta is not None or calibration is not None
    identical = None if recomputed else _same_contacts(contacts, recorded.contacts)
    cloud, fit, arrays = assemble_cloud(list(contacts.values()), config)
    written, contacts_path = write_outputs(cloud, arrays, cloud_path, cloud_geometry(config, fit), overwrite=overwrite)
    return SessionResult(
        vertices=total,
        completed=len(contacts),
        contacts=len(arrays["points"]),
        points=len(cloud),
        table_points=int(arrays["table"].sum()),
        aborts=recorded.aborts,
        duration_s=time.monotonic() - started,
        sim_duration_s=None,
        cloud=written,
        contacts_file=contacts_path,
        session=recorded.segments[0],
        segments=recorded.segments,
        cloud_points=cloud,
        table_method=table_method(config),
        plan_source=recorded.logs[0].first("/session/config").get("plan_source"),
        identical=identical,
        damage=recorded.damage,
        stopped_early=recorded.stopped_early,
        posteriors=list(anytime.history) if anytime is not None else [],
        geometry=cloud_geometry(config, fit),
    )


def _replay_config(config: SessionConfig, beta: float | None) -> SessionConfig:
    """The recorded configuration, with the contact threshold ``beta`` instead of the recorded one if given."""
    if beta is None:
        return config
    # The motions are the recorded ones: only the contact threshold matters, so a beta above the
    # recorded per-module press cap is fine here.
    cap = config.press.module_force_max
    return config.replace(press__beta=beta, press__module_force_max=cap if cap is None or cap > beta else None)


def _replay_vertices(
    recorded: RecordedSession, config: SessionConfig, calibration: str | None, progress: ProgressCallback | None, anytime: Any
) -> dict[int, Contacts]:
    """The contacts of every completed vertex of every segment, explored again on the segment's replay devices."""
    contacts: dict[int, Contacts] = {}
    total = len(recorded.plan)
    total_contacts = 0
    for log in recorded.logs:
        done = [p["vertex"] for p in log.topic(VERTEX_DONE)]
        if not done:
            continue
        start = log.first("/session/config")
        controller = _replay_controller(log, start, recorded.plan, config, calibration)
        controller.prepare()
        for vertex in range(int(start["first_vertex"]), max(done) + 1):
            result = controller.explore_vertex(vertex)
            contacts[vertex] = result.contacts
            total_contacts += len(result.contacts.modules)
            if anytime is not None:
                anytime.update(contacts, vertex, total)
            if progress:
                progress(Progress(len(contacts), total, vertex, len(result.contacts.modules), total_contacts))
    return contacts


def _replay_controller(log: Any, start: dict[str, Any], plan: Any, config: Any, calibration: str | None) -> Controller:
    """The controller of one recorded segment on its replay devices: the recorded arm, the skin decoded from its
    raw stream, the recorded calibration (or ``calibration``, a file, instead)."""
    skin_record = start.get("skin", {})
    identity = SkinIdentity(str(skin_record.get("serial_number", "")), str(skin_record.get("firmware_version", "")), 36)
    if calibration is not None:
        cal = load_calibration(calibration, identity.serial_number)
    else:
        cal = calibration_from_record(log.first("/session/calibration"))
    T_ee_skin = np.asarray(start.get("T_ee_skin", DEFAULT_T_EE_SKIN) if cal is None else cal.T_ee_skin, dtype=np.float64)
    positions = module_positions_ee(cal, T_ee_skin)
    arm = ReplayArm(log.topic("/arm/command"), log.topic("/arm/result"), limits_from_dict(start["arm"]["limits"]))
    transport = skin_record.get("transport", "serial")
    skin = session_skin(log.topic("/skin/raw"), log.topic("/skin/acquisition"), identity, transport)
    recorded_tare = any(a.get("purpose") == "tare" for a in log.topic("/skin/acquisition"))
    return Controller(arm, CalibratedSkin(skin, cal), plan, config.press, positions, T_ee_skin, tare=recorded_tare)


def _same_contacts(a: dict[int, Contacts], b: dict[int, Contacts]) -> bool:
    if sorted(a) != sorted(b):
        return False
    for vertex in a:
        x, y = a[vertex], b[vertex]
        if not (
            np.array_equal(x.modules, y.modules)
            and np.array_equal(x.points, y.points)
            and np.array_equal(x.forces, y.forces)
            and np.array_equal(x.T_base_ee, y.T_base_ee)
        ):
            return False
    return True
