"""Sessions: run, resume and replay an exploration, and write its outputs.

A session lives in one directory::

    DIR/session.mcap             the recording (see docs/exploration.md for its channels)
    DIR/session.resume-N.mcap    one more file per resumption
    DIR/cloud.pcd                the tactile cloud, table removed (float32 PCD, as PCL writes it)
    DIR/contacts.npz             every contact: points (float64), forces, modules, vertex ids, table mask

:func:`run_session` explores (or, with ``resume=True``, continues after the last
completed vertex); :func:`replay_session` runs the same controller on replay devices
built from the recording and recomputes the cloud from the raw skin stream.
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from calibration.skin_forces import CalibratedSkin
from drivers.errors import DeviceError, SafetyLimitExceeded, SkinError
from drivers.skin.base import SkinIdentity
from exploration.armlog import RecordingArm, limits_to_dict
from exploration.config import ObjectConfig, SessionConfig
from exploration.contacts import Contacts, module_positions_ee
from exploration.controller import Controller, DeviceClock, SafetyAbort
from exploration.devices import Devices
from exploration.errors import ExplorationAborted, ExplorationError, SessionFileError, Terminated
from exploration.grid import check_workspace
from exploration.recording import SessionWriter, next_segment_path, session_segments
from exploration.recording_schema import FORMAT_VERSION, RECOGNITION
from exploration.replay import encode_raw_chunk
from exploration.sessiondir import (
    RECOGNISED,
    Progress,
    ProgressCallback,
    RecordedSession,
    SessionResult,
    assemble_cloud,
    check_session_output,
    cloud_geometry,
    read_recorded_session,
    write_outputs,
)
from exploration.setup import (
    calibration_from_record,
    load_calibration,
    load_cell,
    make_plan,
    resolve_box,
    skin_mounting,
    table_height_under,
    table_method,
    workspace_floor,
)
from exploration.viewlog import VIEW_NAME, ViewFeed, finish_view

# ------------------------------------------------------------------------------------------- live sessions


def _identity_dict(identity: SkinIdentity) -> dict[str, Any]:
    return {
        "serial_number": identity.serial_number,
        "firmware_version": identity.firmware_version,
        "n_modules": identity.n_modules,
    }


def _abort_reason(exc: BaseException) -> str:
    if isinstance(exc, Terminated):
        return "terminated"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted"
    if isinstance(exc, SafetyAbort):
        return exc.reason
    if isinstance(exc, SafetyLimitExceeded):
        return "force" if "force" in str(exc).lower() else "arm"
    if isinstance(exc, DeviceError):
        return "skin" if isinstance(exc, SkinError) else "arm"
    return "error"


def _check_skin_forces(devices: Devices, skin: CalibratedSkin, timeout: float) -> DeviceClock:
    """Before any motion: the skin streams, its frames give forces; returns the device clock primed on them."""
    try:
        frames = skin.wait_frames(20, timeout=timeout + 1.0)
    except DeviceError as exc:
        raise ExplorationError(f"the skin does not stream ({type(exc).__name__}: {exc})") from exc
    if any(frame.forces is None for frame in frames):
        raise ExplorationError(
            f"the skin's frames carry no forces ({devices.skin_transport} stream of counts only): give a calibration "
            "file with force models (vtac calibrate force)"
        )
    clock = DeviceClock(scale=devices.skin_clock_scale)
    for frame in frames:
        clock.update(frame)
    return clock


def run_session(
    config: SessionConfig,
    devices: Devices,
    output_dir: str | Path,
    *,
    progress: ProgressCallback | None = None,
    resume: bool = False,
    cloud_name: str = "cloud.pcd",
    overwrite: bool = False,
    live: Any = None,
    anytime: Any = None,
) -> SessionResult:
    """Explore the object with the devices and write the session directory.

    Parameters
    ----------
    config
        The session configuration (ignored on resume: the recorded one is used).
    devices
        Connected devices; not closed here.
    output_dir
        Session directory; must not hold a session unless ``resume``.
    progress
        Called after every vertex.
    resume
        Continue the session in ``output_dir`` after its last completed vertex.
    overwrite
        Replace a cloud and contacts file found in ``output_dir`` without a session
        (:func:`check_session_output`); a session is never replaced.
    live
        A live view (:class:`exploration.live.LiveStandard`): sees every record and skin frame of this run.
    anytime
        An :class:`exploration.anytime.AnytimeRecognizer`: the posterior after every press is recorded
        (``/exploration/recognition``, before the press's completed marker, so its checksum covers it) and
        the session ends, the arm at its approach height, as soon as its stop rule holds.

    Returns
    -------
    SessionResult
        With ``abort`` (an :class:`~exploration.errors.ExplorationAborted`) set if the session was
        aborted: the arm retracted, the file closed, the completed vertices' outputs written.

    Raises
    ------
    ExplorationError
        Before any motion: an invalid plan (:class:`~exploration.errors.PlanError`), an existing or
        unreadable session (:class:`~exploration.errors.SessionFileError`), a skin that does not stream
        forces. :class:`~calibration.errors.CalibrationError` for a calibration file of another skin.
    """
    return SessionRun(
        config, devices, output_dir, progress=progress, resume=resume, cloud_name=cloud_name, overwrite=overwrite,
        live=live, anytime=anytime,
    ).run()


class SessionRun:
    """One run of a session, in the steps :meth:`run` takes: :meth:`open` (a new session or a resumed one: its
    plan, calibration and checks, before any motion), :meth:`record` (the file, its header records, the
    listeners), :meth:`explore` (vertex by vertex), :meth:`abort` (an exception: the arm retracted, the abort
    recorded), :meth:`close` (the listeners off, the end recorded, the file closed) and :meth:`finish` (the
    outputs, the result). Arguments as :func:`run_session`'s."""

    def __init__(
        self, config: SessionConfig, devices: Devices, output_dir: str | Path, *, progress: ProgressCallback | None = None,
        resume: bool = False, cloud_name: str = "cloud.pcd", overwrite: bool = False, live: Any = None, anytime: Any = None,
    ) -> None:
        self.started = time.monotonic()
        self.config, self.devices, self.output_dir = config, devices, Path(output_dir)
        self.progress, self.resume, self.cloud_name, self.overwrite = progress, resume, cloud_name, overwrite
        self.live, self.anytime = live, anytime
        self.previous: RecordedSession | None = None
        self.contacts: dict[int, Contacts] = {}
        self.abort_error: ExplorationAborted | None = None
        self.stopped = False
        self.vertex: int | None = None  # what an interruption interrupts

    def run(self) -> SessionResult:
        self.open()
        self.record()
        try:
            self.explore()
        except (Exception, KeyboardInterrupt) as exc:  # every failure, expected or not, retracts the arm
            self.abort(exc)
        finally:
            self.close()
        return self.finish()

    # -- open: the plan and the calibration, new or resumed; everything checked before any motion
    def open(self) -> None:
        devices = self.devices
        self.identity = identity = devices.skin.identify()
        if self.resume:
            self._open_resumed(identity)
        else:
            self._open_new(identity)
        self.T_ee_skin = skin_mounting(self.calibration)
        self.positions = module_positions_ee(self.calibration, self.T_ee_skin)
        check_workspace(self.plan, devices.arm.limits, self.T_ee_skin)
        self.skin = devices.skin
        self.skin.use(self.calibration)
        self.clock = _check_skin_forces(devices, self.skin, self.config.press.frame_timeout)

    def _open_resumed(self, identity: SkinIdentity) -> None:
        output_dir = self.output_dir
        self.previous = previous = read_recorded_session(output_dir)
        self.config, self.plan = previous.config, previous.plan
        self.plan_source = previous.logs[0].first("/session/config").get("plan_source")
        self.calibration = calibration_from_record(previous.logs[0].first("/session/calibration"))
        if self.calibration is not None and self.calibration.serial_number != identity.serial_number:
            raise SessionFileError(
                f"session was recorded with skin {self.calibration.serial_number}, this skin is {identity.serial_number}"
            )
        if previous.completed == len(self.plan):
            raise SessionFileError(f"{output_dir}: the session is complete ({len(self.plan)} vertices); nothing to resume")
        if previous.lost:
            lost = previous.lost
            raise SessionFileError(
                f"{output_dir}: vertices {lost[0]}-{lost[-1]} are lost to damage ({previous.damage[0]}) while later ones "
                "are recorded; a resumption cannot fill them"
            )
        self.path = next_segment_path(output_dir)
        self.first_vertex = previous.completed
        self.contacts = dict(previous.contacts)

    def _open_new(self, identity: SkinIdentity) -> None:
        devices = self.devices
        check_session_output(self.output_dir, overwrite=self.overwrite, cloud_name=self.cloud_name)
        self.calibration = load_calibration(self.config.calibration, identity.serial_number)
        # The table as the cell measured it, recorded in the configuration so that the table filter, a
        # replay and a resumption all use this one plane instead of a RANSAC guess that takes the lower
        # level of a two-level object for the table.
        config, cell_calibration = load_cell(self.config, devices.cell, identity.serial_number)
        camera_pose = getattr(getattr(cell_calibration, "camera", None), "T_base_camera", None)
        box, self.plan_source = resolve_box(config, devices, camera_pose)
        # Without a known table, presses may go as deep as the workspace lets the arm (the press stops on force).
        floor = workspace_floor(devices.arm.limits, skin_mounting(self.calibration))
        self.plan = make_plan(config, box, table_height_under(config, box.xy_min, box.xy_max), floor)
        self.path = self.output_dir / "session.mcap"
        self.first_vertex = 0
        world = devices.description.get("world")
        if world and "object" in world:  # record the resolved object so a resumption rebuilds the same world
            config = config.replace(object=ObjectConfig(world["object"], tuple(world["pose"])))  # type: ignore[arg-type]
        self.config = config

    # -- record: the file, its header records and the listeners (standard messages, the raw stream)
    def record(self) -> None:
        devices = self.devices
        # Standard messages (docs/visualization.md): view.mcap as the session runs (from the recording when
        # resumed), and the live view; listeners before the first record, which sets their clock.
        self.view = None if self.resume else ViewFeed(self.output_dir / VIEW_NAME, overwrite=self.overwrite)
        self.feeds = [f for f in (self.view, self.live) if f is not None]
        try:
            self.writer = writer = SessionWriter(self.path)
        except BaseException:
            if self.view is not None:
                self.view.discard()
            raise
        # Bound once and kept: listeners are removed by identity, and every attribute access binds anew.
        self._listeners = [(feed.record, feed.frame) for feed in self.feeds]
        for record, frame in self._listeners:
            writer.add_listener(record)
            self.skin.add_listener(frame)
        self.sim_start = devices.sim_time() if devices.sim_time else None
        self._write_header()
        self._raw_listener = self._record_raw
        devices.add_raw_listener(self._raw_listener)
        self.controller = Controller(
            RecordingArm(devices.arm, writer),  # type: ignore[arg-type]
            self.skin,
            self.plan,
            self.config.press,
            self.positions,
            self.T_ee_skin,
            writer=writer,
            press_measure=devices.press_measure,
            on_tare_rejected=self._tare_rejected,
            clock=self.clock,
        )

    def _write_header(self) -> None:
        devices, config, calibration, previous = self.devices, self.config, self.calibration, self.previous
        self.writer.write(
            "/session/config",
            {
                "format_version": FORMAT_VERSION,
                "segment": 0 if previous is None else len(previous.segments),
                "first_vertex": self.first_vertex,
                "wall_time": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                "config": config.to_dict(),
                "plan": self.plan.to_dict(),
                "plan_source": self.plan_source,
                "T_ee_skin": self.T_ee_skin.tolist(),
                "skin": {**_identity_dict(self.identity), "transport": devices.skin_transport,
                         **devices.description.get("skin", {})},
                "arm": {"limits": limits_to_dict(devices.arm.limits), **devices.description.get("arm", {})},
                "world": devices.description.get("world"),
            },
        )
        content = None
        if calibration is not None:
            content = json.dumps(calibration.to_dict())
        self.writer.write(
            "/session/calibration",
            {
                "serial_number": self.identity.serial_number if calibration is None else calibration.serial_number,
                "source": None if previous is not None else config.calibration,
                "content": content,
                "module_positions_ee": self.positions.tolist(),
            },
        )

    def _record_raw(self, host_time_ns: int, chunk: Any) -> None:
        transport, data = encode_raw_chunk(chunk)
        self.writer.write(
            "/skin/raw", {"host_time_ns": host_time_ns, "transport": transport, "data": data}, log_time_ns=host_time_ns
        )

    def _tare_rejected(self, vertex: int, message: str) -> None:
        event = {"kind": "warning", "vertex": vertex, "reason": "tare-rejected", "message": message}
        self.writer.write("/exploration/event", event)

    # -- explore: vertex by vertex, the posterior after each press, the stop rule
    def explore(self) -> None:
        writer, plan, contacts, anytime = self.writer, self.plan, self.contacts, self.anytime
        total_contacts = sum(len(c.modules) for c in contacts.values())
        writer.write("/exploration/event", {"kind": "start", "vertex": self.first_vertex, "reason": None, "message": None},
                     flush=True)
        if self.progress:
            self.progress(Progress(self.first_vertex, len(plan), None, 0, total_contacts))
        self.controller.prepare()
        for vertex in range(self.first_vertex, len(plan)):
            self.vertex = vertex
            result = self.controller.explore_vertex(vertex)
            payload = result.contacts.to_dict()
            press = result.press
            payload["press"] = {"reason": press.reason, "depth": press.depth, "max_force": press.max_force}
            writer.write("/exploration/contacts", payload)
            posterior = None
            if anytime is not None:
                posterior = anytime.update({**contacts, vertex: result.contacts}, vertex, len(plan))
                writer.write(RECOGNITION, posterior.to_dict(anytime.rule))
            writer.write("/exploration/vertex_done", {"vertex": vertex, "contacts": len(result.contacts.modules)}, flush=True)
            contacts[vertex] = result.contacts
            total_contacts += len(result.contacts.modules)
            self.vertex = vertex + 1 if vertex + 1 < len(plan) else None  # what an interruption from here on interrupts
            if self.progress:
                self.progress(Progress(vertex + 1, len(plan), vertex, len(result.contacts.modules), total_contacts))
            if posterior is not None and posterior.decided:
                self.stopped = True  # the arm is at the approach height above this vertex: clear of the object
                break
        self.vertex = None

    # -- abort: the arm retracted, the abort recorded, the completed vertices kept
    def abort(self, exc: BaseException) -> None:
        plan, vertex, contacts = self.plan, self.vertex, self.contacts
        reason = _abort_reason(exc)
        retracted = self.controller.retract()
        where = f"vertex {vertex}" if vertex is not None else ("the end" if len(contacts) == len(plan) else "start")
        if vertex is not None:
            x, y = plan.vertices[vertex]
            where += f" ({x:.3f}, {y:.3f}) m"
        what = {"interrupted": "interrupted (Ctrl-C)", "terminated": "terminated (SIGTERM)"}.get(
            reason, f"{type(exc).__name__}: {exc}"
        )
        message = (
            f"aborted at {where} after {len(contacts)} of {len(plan)} vertices: {what}; "
            f"arm {'retracted' if retracted else 'NOT retracted'}; session {self.path} (resume with --resume)"
        )
        self.writer.write("/exploration/event", {"kind": "abort", "vertex": vertex, "reason": reason, "message": message},
                          flush=True)
        self.abort_error = ExplorationAborted(
            message, reason=reason, vertex=vertex, completed=len(contacts), session=str(self.path), retracted=retracted
        )
        self.abort_error.__cause__ = exc

    # -- close: the listeners off, the end recorded, the file closed
    def close(self) -> None:
        devices = self.devices
        devices.remove_raw_listener(self._raw_listener)
        for record, frame in self._listeners:
            self.writer.remove_listener(record)
            self.skin.remove_listener(frame)
        if self.abort_error is None:
            self.writer.write("/exploration/event", {"kind": "end", "vertex": None,
                                                     "reason": RECOGNISED if self.stopped else None, "message": None})
        self.writer.close()

    # -- finish: the cloud, the contacts, view.mcap, the result
    def finish(self) -> SessionResult:
        config, contacts, previous, output_dir = self.config, self.contacts, self.previous, self.output_dir
        replace = self.overwrite or self.resume
        cloud, fit, arrays = assemble_cloud(list(contacts.values()), config)
        geometry = cloud_geometry(config, fit)
        cloud_path, contacts_path = write_outputs(cloud, arrays, output_dir / self.cloud_name, geometry, overwrite=replace)
        finish_view(self.view, output_dir, cloud, overwrite=replace)  # standard messages: view.mcap
        if self.live is not None:
            self.live.cloud(cloud)
        sim_end = self.devices.sim_time() if self.devices.sim_time else None
        return SessionResult(
            vertices=len(self.plan),
            completed=len(contacts),
            contacts=len(arrays["points"]),
            points=len(cloud),
            table_points=int(arrays["table"].sum()),
            aborts=(previous.aborts if previous else 0) + (1 if self.abort_error else 0),
            duration_s=time.monotonic() - self.started,
            sim_duration_s=None if self.sim_start is None or sim_end is None else sim_end - self.sim_start,
            cloud=cloud_path,
            contacts_file=contacts_path,
            session=output_dir / "session.mcap",
            segments=session_segments(output_dir),
            cloud_points=cloud,
            geometry=geometry,
            table_method=table_method(config),
            plan_source=self.plan_source,
            abort=self.abort_error,
            stopped_early=self.stopped,
            posteriors=list(self.anytime.history) if self.anytime is not None else [],
        )


def recognise(
    model: str | Path | Any, cloud: np.ndarray, geometry: Any = None, name: str = "the tactile cloud"
) -> dict[str, Any]:
    """Label and score of a tactile cloud with a trained model: a model file or a loaded recognizer.

    Load the model before exploring (:func:`recognition.model_io.load_model`), so that a file that is
    not a model is refused before the arm moves. ``geometry`` is the session's
    :class:`~recognition.geometry.CloudGeometry` of the cloud (its table plane, skin and grid), for the
    pipelines that use it.
    """
    from recognition.model_io import load_model  # loads scikit-learn: a session without a model never does

    if len(cloud) == 0:
        raise ExplorationError("the session produced no points to recognise")
    recognizer = load_model(model) if isinstance(model, str | Path) else model
    predictions = recognizer.predict([cloud], names=[name], geometries=[geometry])
    result = predictions.per_cloud()[0]
    label = result["label"]
    out = {"label": label, "score": result["scores"].get(label), "scores": result["scores"]}
    if "decision" in result:
        # A calibrated model: the decision may be "unknown" (the unknown-object score rejects the cloud).
        out.update(label=result["decision"], **{"class": label}, confidence=result["confidence"],
                   unknown=result["unknown"], rejected=result["decision"] != label, probabilities=result["probabilities"])
    return out
