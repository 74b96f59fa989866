"""The exploration controller: one press per grid vertex (Falco et al. 2019, Algorithm 3).

Per vertex:

1. move (stiff in x-y, compliant in z) to the approach pose above the vertex;
2. take ``tare_frames`` skin frames off contact and tare (when the calibration has force models);
3. descend fast (guarded) to just above the object's top, then press slowly along base -z
   until the first module reaches beta (or the arm feels beta, ``contact_source="arm"``),
   capped by the force limit and the deepest planned height (a few mm under a known table);
4. press on by ``extra_depth`` of setpoint travel, or until the skin's total force reaches
   ``total_force``, or one module carries ``module_force_max``;
5. settle on the final setpoint, average ``n_frames`` skin frames, take the modules
   at or above beta as contacts, their points from the measured pose;
6. retract to the approach pose.

Safety: a measured force above the limit, a lost skin stream (a typed
:class:`~drivers.errors.DeviceError` from the skin), an arm error or fault, or
Ctrl-C abort the session: the arm is stopped and retracted straight up to the
approach height, and :class:`~exploration.errors.ExplorationAborted` says what
happened and at which vertex. Every target pose is checked against the arm's
workspace before it is sent.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calibration.errors import CalibrationError
from calibration.skin_forces import CalibratedSkin
from drivers.arm.base import Arm, ArmState, ImpedanceParams, PressResult, StopCondition
from drivers.errors import DeviceError, SkinTimeout
from drivers.skin.base import SkinFrame
from exploration.config import PressConfig
from exploration.contacts import Contacts, extract_contacts
from exploration.errors import ExplorationError, PlanError
from exploration.grid import GridPlan, ee_pose_for_skin
from exploration.recording import SessionWriter


class DeviceClock:
    """Maps the skin's device clock to host time, to tell when a frame was *sampled*.

    A frame is decoded some time after the device sampled it (transport, host scheduling): on a
    busy host, frames decoded after the arm settled may have been sampled while it still moved.
    The offset ``host_time_ns - device_time`` of the frame with the least latency bounds the
    sampling time of every frame from above; it is tracked as a running minimum that creeps up by
    ``creep_ns`` per frame, so it follows a device clock running slower than the host (150 ppm at
    150 Hz). The 32-bit microsecond device clock is unwrapped. A device clock that runs ``scale``
    times faster than the host's (a time-compressed simulated skin) is divided by it first.
    """

    def __init__(self, creep_ns: int = 1000, scale: float = 1.0) -> None:
        if not scale > 0:
            raise ExplorationError(f"device clock scale must be positive, got {scale}")
        self.creep_ns = creep_ns
        self.scale = scale
        self._offset: int | None = None
        self._last_raw: int | None = None
        self._wraps = 0

    def _device_ns(self, device_time_us: int) -> int:
        if self._last_raw is not None and device_time_us < self._last_raw - (1 << 31):
            self._wraps += 1
        self._last_raw = device_time_us
        device_ns = (device_time_us + self._wraps * (1 << 32)) * 1000
        return device_ns if self.scale == 1.0 else int(round(device_ns / self.scale))

    def update(self, frame: SkinFrame) -> int:
        """Feed a frame (in decoding order); returns its estimated sampling time, host ns."""
        device_ns = self._device_ns(int(frame.device_time_us))
        offset = int(frame.host_time_ns) - device_ns
        self._offset = offset if self._offset is None else min(self._offset + self.creep_ns, offset)
        return device_ns + self._offset


class SafetyAbort(ExplorationError):
    """A safety condition the controller detected itself (force, fault); carries the abort reason."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class VertexResult:
    """What one vertex produced."""

    vertex: int
    contacts: Contacts
    press: PressResult  # the last press phase
    first_contact: PressResult  # the phase that found the first contact (or reached the planned depth)


class Controller:
    """Runs the per-vertex press cycle on an arm and a skin; records what it does.

    Parameters
    ----------
    arm
        The connected arm (usually a :class:`~exploration.armlog.RecordingArm`).
    skin
        The connected skin read through its calibration (:class:`~calibration.skin_forces.CalibratedSkin`):
        it owns counts to forces and the tare the controller takes above every vertex.
    plan
        The grid.
    press
        Press settings.
    positions_ee : (36, 3)
        Module positions in the end-effector frame, metres.
    T_ee_skin : (4, 4)
        Skin mounting (targets put the skin-frame origin on the vertex).
    writer
        Session file (None: nothing recorded, e.g. replay).
    press_measure
        Module forces for the stop condition; default the skin's latest frame.
    tare
        Take tare frames above every vertex (default: when the skin's calibration has force models to tare).
    clock
        Live sessions: keep only frames sampled after an acquisition starts (see :class:`DeviceClock`);
        None (replay): the frames the skin hands out.
    """

    def __init__(
        self,
        arm: Arm,
        skin: CalibratedSkin,
        plan: GridPlan,
        press: PressConfig,
        positions_ee: np.ndarray,
        T_ee_skin: np.ndarray,
        writer: SessionWriter | None = None,
        press_measure: Callable[[], np.ndarray] | None = None,
        on_tare_rejected: Callable[[int, str], None] | None = None,
        tare: bool | None = None,
        clock: DeviceClock | None = None,
    ) -> None:
        self.arm = arm
        self.skin = skin
        self.plan = plan
        self.press_config = press
        self.positions_ee = positions_ee
        self.T_ee_skin = T_ee_skin
        self.writer = writer
        self.press_measure = press_measure or self._latest_skin_forces
        self.on_tare_rejected = on_tare_rejected
        self.clock = clock
        self.tare = skin.can_tare if tare is None else tare
        self.last_state: ArmState | None = None

    # ----------------------------------------------------------------------------------- helpers

    def _latest_skin_forces(self) -> np.ndarray:
        """The press's skin measure: the latest frame's forces, refused once the stream has gone quiet."""
        frame = self.skin.latest()
        if frame is None or time.monotonic_ns() - frame.host_time_ns > self.press_config.frame_timeout * 1e9:
            raise SkinTimeout(f"no skin frame for {self.press_config.frame_timeout} s during a press")
        if frame.forces is None:  # the session checks this before any motion: a stream that changed its content
            raise ExplorationError(f"skin frame {frame.sequence} carries no forces during a press")
        return frame.forces

    def _check_target(self, T_base_ee: np.ndarray) -> None:
        low, high = np.asarray(self.arm.limits.workspace_min), np.asarray(self.arm.limits.workspace_max)
        position = T_base_ee[:3, 3]
        if np.any(position < low) or np.any(position > high):
            raise PlanError(f"target {position.round(4).tolist()} m is outside the workspace {low.tolist()} .. {high.tolist()}")

    def _check_state(self, state: ArmState, vertex: int) -> ArmState:
        self.last_state = state
        if state.fault:
            raise SafetyAbort(f"arm fault at vertex {vertex}: {state.fault}", "arm")
        force = float(np.linalg.norm(np.asarray(state.wrench)[:3]))
        if force > self.press_config.force_limit:
            raise SafetyAbort(
                f"measured force {force:.1f} N above the limit {self.press_config.force_limit:.1f} N at vertex {vertex}", "force"
            )
        return state

    def _move(self, T_base_ee: np.ndarray, speed: float, vertex: int) -> ArmState:
        self._check_target(T_base_ee)
        return self._check_state(self.arm.move_to(T_base_ee, speed), vertex)

    def _acquire(self, vertex: int, purpose: str, n: int) -> list[SkinFrame]:
        """``n`` frames sampled after the call (live), or the recorded acquisition's frames (replay)."""
        timeout = self.press_config.frame_timeout + n * 0.05
        if self.clock is None:
            frames = self.skin.wait_frames(n, timeout=timeout)
        else:
            called = time.monotonic_ns()
            deadline = time.monotonic() + timeout
            frames = []
            while len(frames) < n:
                batch = self.skin.wait_frames(n - len(frames), timeout=max(deadline - time.monotonic(), 0.01))
                frames.extend(f for f in batch if self.clock.update(f) >= called)
        if self.writer is not None:
            self.writer.write(
                "/skin/acquisition",
                {
                    "vertex": vertex,
                    "purpose": purpose,
                    "sequences": [f.sequence for f in frames],
                    "device_time_us": [f.device_time_us for f in frames],
                    "host_time_ns": [f.host_time_ns for f in frames],
                },
            )
        return frames

    def approach_pose(self, vertex: int) -> np.ndarray:
        return ee_pose_for_skin(self.plan.skin_target(vertex, self.plan.approach_z), self.T_ee_skin)

    # ----------------------------------------------------------------------------------- the cycle

    def prepare(self) -> None:
        """Compliant along z, stiff elsewhere (the paper's Cartesian impedance for exploration)."""
        c = self.press_config
        self.arm.set_impedance(ImpedanceParams(stiffness=(c.stiffness_xy, c.stiffness_xy, c.stiffness_z, 200.0, 200.0, 200.0)))

    def _tare(self, vertex: int, frames: list[SkinFrame]) -> None:
        if not self.skin.can_tare:
            return  # frames recorded all the same: a replay with a calibration can tare from them
        wrench = None if self.last_state is None else np.asarray(self.last_state.wrench, dtype=np.float64)[None, :]
        try:
            self.skin.tare(frames, wrench)
        except CalibrationError as exc:
            # A tare refused for load keeps the previous zero: the press itself is still valid.
            if self.on_tare_rejected is not None:
                self.on_tare_rejected(vertex, str(exc))

    def _stop(self, depth: float | None, first_contact: bool) -> StopCondition:
        c = self.press_config
        if first_contact and c.contact_source == "arm":
            return StopCondition(force_above=c.beta, skin_force_above=c.total_force, depth=depth, timeout=c.press_timeout)
        return StopCondition(
            force_above=c.force_limit,
            module_force_above=c.beta if first_contact else c.module_force_max,
            skin_force_above=c.total_force,
            depth=depth,
            timeout=c.press_timeout,
        )

    def explore_vertex(self, vertex: int) -> VertexResult:
        """Press at one vertex and return its contacts; raises on any safety condition (see the module docstring)."""
        c, plan = self.press_config, self.plan
        approach = self.approach_pose(vertex)
        lowest = ee_pose_for_skin(plan.skin_target(vertex, plan.lowest_z), self.T_ee_skin)
        self._check_target(lowest)
        self._move(approach, c.travel_speed, vertex)
        if self.tare:
            self._tare(vertex, self._acquire(vertex, "tare", c.tare_frames))

        budget = plan.approach_z - plan.lowest_z
        measure = self.press_measure if c.contact_source == "skin" else None
        # Guarded descent: fast down to just above the object's top, stopping on any contact on the way.
        descent = min(max(plan.approach_z - plan.box.top_z - c.descent_margin, 0.0), budget)
        first: PressResult | None = None
        travelled = 0.0
        if descent > 0:
            first = self.arm.press(self._stop(descent, True), speed=c.descent_speed, skin=measure)
            self._check_press(first, vertex, contact_phase=True)
            travelled = descent
        if first is None or first.reason == "depth":
            first = self.arm.press(self._stop(budget - travelled, True), speed=c.press_speed, skin=measure)
            self._check_press(first, vertex, contact_phase=True)
        last = first
        if first.reason in ("module_force", "force") and (c.extra_depth is None or c.extra_depth > 0):
            # Never command below the workspace: the setpoint may travel at most down to its floor.
            floor = self.arm.limits.workspace_min[2] + 0.001
            room = max(float(first.state.T_base_ee_commanded[2, 3]) - floor, 0.0)
            extra = room if c.extra_depth is None else min(c.extra_depth, room)
            if extra > 0:
                last = self.arm.press(self._stop(extra, False), speed=c.press_speed, skin=self.press_measure)
                self._check_press(last, vertex, contact_phase=False)
        # Settle on the final setpoint before measuring: the skin frames must see a static press.
        self._move(last.state.T_base_ee_commanded, c.press_speed, vertex)
        frames = self._acquire(vertex, "contact", c.n_frames)
        state = self._check_state(self.arm.state(), vertex)
        forces = self.skin.forces(frames).mean(axis=0)
        contacts = extract_contacts(forces, state.T_base_ee, self.positions_ee, c.beta, vertex)
        self._move(approach, c.travel_speed, vertex)
        return VertexResult(vertex, contacts, last, first)

    def _check_press(self, result: PressResult, vertex: int, contact_phase: bool) -> None:
        self._check_state(result.state, vertex)
        c = self.press_config
        if result.reason == "force_limit" or (result.reason == "force" and not (contact_phase and c.contact_source == "arm")):
            raise SafetyAbort(
                f"press at vertex {vertex} stopped on force {result.max_force:.1f} N (limit {c.force_limit:.1f} N)", "force"
            )
        if result.max_force > c.force_limit:
            raise SafetyAbort(f"force {result.max_force:.1f} N above the limit {c.force_limit:.1f} N at vertex {vertex}", "force")
        if result.reason == "timeout":
            raise SafetyAbort(
                f"press at vertex {vertex} timed out after {result.duration:.1f} s at depth {result.depth * 1e3:.1f} mm", "arm"
            )

    def retract(self) -> bool:
        """Stop, recover a fault, and move straight up (``retract_lift``, at least to the approach height).

        Returns True if the arm got there.
        """
        try:
            self.arm.stop()
        except DeviceError:
            pass
        state: ArmState | None
        try:
            state = self.arm.state()
        except DeviceError:
            state = self.last_state
        if state is not None and state.fault:
            try:
                self.arm.recover()
            except DeviceError:
                return False
        if state is None:
            return False
        # Straight up from the measured position: no lateral motion while possibly in contact.
        target = np.array(state.T_base_ee, dtype=np.float64)
        approach_ee_z = ee_pose_for_skin(np.array([0.0, 0.0, self.plan.approach_z]), self.T_ee_skin)[2, 3]
        lifted = max(target[2, 3] + self.press_config.retract_lift, approach_ee_z)
        target[2, 3] = min(lifted, self.arm.limits.workspace_max[2])
        target[:3, :3] = self.approach_pose(0)[:3, :3]
        try:
            self._check_target(target)
            self.arm.move_to(target, self.press_config.travel_speed / 2)
        except (DeviceError, ExplorationError):
            return False
        return True
