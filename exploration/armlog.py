"""Arm calls recorded as they happen, and an arm that replays them.

:class:`RecordingArm` wraps any :class:`~drivers.arm.base.Arm`: before each call it
records the command (``/arm/command``), after it what the arm returned, measured
states and press results (``/arm/result`` and ``/arm/state``), or the error it
raised. :class:`ReplayArm` implements the same protocol from such a recording:
every call returns the next recorded result, after checking that the controller
asks for the same kind of call (and, for motions, the same target pose) as it did
live, so a replay that diverges from the recording fails loudly instead of
producing a different cloud quietly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.arm.base import Arm, ArmBase, ArmState, ImpedanceParams, PressResult, SafetyLimits, SkinMeasure, StopCondition
from drivers.errors import ArmError, DeviceError
from exploration.errors import ReplayMismatch
from exploration.recording import SessionWriter


def state_to_dict(state: ArmState) -> dict[str, Any]:
    return {
        "time_s": state.time_s,
        "T_base_ee": np.asarray(state.T_base_ee).tolist(),
        "wrench": np.asarray(state.wrench).tolist(),
        "T_base_ee_commanded": np.asarray(state.T_base_ee_commanded).tolist(),
        "host_time_ns": state.host_time_ns,
        "fault": state.fault,
    }


def state_from_dict(data: dict[str, Any]) -> ArmState:
    return ArmState(
        time_s=float(data["time_s"]),
        T_base_ee=np.asarray(data["T_base_ee"], dtype=np.float64),
        wrench=np.asarray(data["wrench"], dtype=np.float64),
        T_base_ee_commanded=np.asarray(data["T_base_ee_commanded"], dtype=np.float64),
        host_time_ns=int(data.get("host_time_ns", 0)),
        fault=data.get("fault"),
    )


TRACE_DECIMATION = 10  # a press's per-cycle trace is recorded at a tenth of the arm's rate (100 Hz at 1 kHz)


def press_to_dict(result: PressResult) -> dict[str, Any]:
    out: dict[str, Any] = {
        "reason": result.reason,
        "depth": result.depth,
        "max_force": result.max_force,
        "duration": result.duration,
        "state": state_to_dict(result.state),
    }
    if result.trace:
        out["trace"] = {name: np.asarray(values)[::TRACE_DECIMATION].tolist() for name, values in result.trace.items()}
    return out


def press_from_dict(data: dict[str, Any]) -> PressResult:
    return PressResult(
        reason=data["reason"],
        depth=float(data["depth"]),
        max_force=float(data["max_force"]),
        duration=float(data["duration"]),
        state=state_from_dict(data["state"]),
    )


def limits_to_dict(limits: SafetyLimits) -> dict[str, Any]:
    return dataclasses.asdict(limits)


def limits_from_dict(data: dict[str, Any]) -> SafetyLimits:
    return SafetyLimits(
        workspace_min=tuple(data["workspace_min"]),  # type: ignore[arg-type]
        workspace_max=tuple(data["workspace_max"]),  # type: ignore[arg-type]
        max_speed=float(data["max_speed"]),
        max_force=float(data["max_force"]),
    )


class RecordingArm(ArmBase):
    """An arm that records every call made to the arm it wraps (what was asked and what was executed)."""

    def __init__(self, arm: Arm, writer: SessionWriter) -> None:
        self._arm = arm
        self._writer = writer
        self._index = 0
        self.limits = arm.limits
        self.last_state: ArmState | None = None

    def _call(self, call: str, args: dict[str, Any], function: Any) -> Any:
        index = self._index
        self._index += 1
        self._writer.write("/arm/command", {"call": call, "index": index, "args": args})
        try:
            result = function()
        except DeviceError as exc:
            error = {"type": type(exc).__name__, "message": str(exc)}
            self._writer.write("/arm/result", {"call": call, "index": index, "state": None, "press": None, "error": error})
            raise
        state = result if isinstance(result, ArmState) else result.state if isinstance(result, PressResult) else None
        payload: dict[str, Any] = {"call": call, "index": index, "state": None, "press": None, "error": None}
        if isinstance(result, PressResult):
            payload["press"] = press_to_dict(result)
        elif state is not None:
            payload["state"] = state_to_dict(state)
        self._writer.write("/arm/result", payload)
        if state is not None:
            self.last_state = state
            self._writer.write("/arm/state", state_to_dict(state))
        return result

    def connect(self) -> None:
        self._arm.connect()

    def close(self) -> None:
        self._arm.close()


    def state(self) -> ArmState:
        return self._call("state", {}, self._arm.state)  # type: ignore[no-any-return]

    def set_impedance(self, params: ImpedanceParams) -> None:
        self._call("set_impedance", dataclasses.asdict(params), lambda: self._arm.set_impedance(params))

    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState:
        args = {"T_base_ee": np.asarray(T_base_ee).tolist(), "speed": speed, "timeout": timeout}
        return self._call("move_to", args, lambda: self._arm.move_to(T_base_ee, speed, timeout))  # type: ignore[no-any-return]

    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult:
        args = {"stop": dataclasses.asdict(stop), "speed": speed, "direction": list(direction), "skin": skin is not None}
        return self._call("press", args, lambda: self._arm.press(stop, speed, direction, skin))  # type: ignore[no-any-return]

    def stop(self) -> None:
        self._call("stop", {}, self._arm.stop)

    def recover(self) -> None:
        self._call("recover", {}, self._arm.recover)


class ReplayArm(ArmBase):
    """An :class:`~drivers.arm.base.Arm` that returns a recording's results in order.

    Parameters
    ----------
    commands, results : sequences of dict
        The ``/arm/command`` and ``/arm/result`` payloads of one session file.
    limits : SafetyLimits
        The recorded arm's limits.
    check_targets : bool
        Refuse a ``move_to`` whose target differs from the recorded one.

    What it does not model: anything physical. It cannot answer a call the recording
    does not hold (:class:`~exploration.errors.ReplayMismatch`).
    """

    def __init__(
        self,
        commands: Sequence[dict[str, Any]],
        results: Sequence[dict[str, Any]],
        limits: SafetyLimits,
        check_targets: bool = True,
    ) -> None:
        by_index = {r["index"]: r for r in results}
        self._calls = [(c, by_index.get(c["index"])) for c in commands]
        self._position = 0
        self.limits = limits
        self._check_targets = check_targets
        self._connected = False

    @property
    def remaining(self) -> int:
        return len(self._calls) - self._position

    def _next(self, call: str) -> dict[str, Any]:
        if self._position >= len(self._calls):
            raise ReplayMismatch(f"replay asked for arm call {call!r} after the last recorded one")
        command, result = self._calls[self._position]
        if command["call"] != call:
            raise ReplayMismatch(
                f"replay asked for arm call {call!r} where the recording has {command['call']!r} (call {self._position})"
            )
        if result is None:
            raise ReplayMismatch(f"recording ends inside arm call {self._position} ({call})")
        self._position += 1
        if result.get("error"):
            error = result["error"]
            raise ArmError(f"recorded {error['type']}: {error['message']}")
        return {"command": command, "result": result}

    def connect(self) -> None:
        self._connected = True

    def close(self) -> None:
        self._connected = False


    def state(self) -> ArmState:
        return state_from_dict(self._next("state")["result"]["state"])

    def set_impedance(self, params: ImpedanceParams) -> None:
        self._next("set_impedance")

    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState:
        entry = self._next("move_to")
        recorded = np.asarray(entry["command"]["args"]["T_base_ee"], dtype=np.float64)
        if self._check_targets and not np.allclose(recorded, T_base_ee, rtol=0.0, atol=1e-9):
            raise ReplayMismatch(
                f"replay moves to {np.asarray(T_base_ee)[:3, 3].round(4).tolist()} where the recording moved to "
                f"{recorded[:3, 3].round(4).tolist()} (call {self._position - 1})"
            )
        return state_from_dict(entry["result"]["state"])

    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult:
        return press_from_dict(self._next("press")["result"]["press"])

    def stop(self) -> None:
        self._next("stop")

    def recover(self) -> None:
        self._next("recover")
