"""Counts to forces and the tare, in one place: a connected skin read through its calibration.

A skin's driver delivers what the device sends: raw counts in every frame, and forces only where
the device converts on board (a serial skin streaming ``counts+forces``: ``frame.forces`` are then
the device's). :class:`CalibratedSkin` owns the rest. Every frame it hands out, to consumers and to
listeners alike, carries the forces of one source, in this order:

1. the skin calibration's force models on the counts, relative to its current tare (a
   :class:`~calibration.model.SkinCalibration` with force models);
2. a force model the device ships with (``factory``: e.g. a CAN skin's factory conversion, which the
   host applies because CAN carries counts only);
3. the device's own forces.

A tare taken through :meth:`CalibratedSkin.tare` replaces the calibration's zero for everything that
reads forces from then on: the press's stop measure, the contacts, the live view.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np

from calibration.errors import CalibrationError
from calibration.model import SkinCalibration
from calibration.tare import TareConfig, TareResult, estimate_tare
from drivers.skin.base import N_MODULES, ForceCalibration, FrameCallback, RawListener, Skin, SkinCounters, SkinFrame, SkinIdentity


class NoForcesError(CalibrationError):
    """Frames carry counts only and nothing converts them: no force models, no factory model, no device forces."""


def frame_forces(frames: list[SkinFrame], model: ForceCalibration | None) -> np.ndarray:
    """Module forces ``(n, 36, 3)`` N (skin frame): ``model`` on the frames' counts, else the device's forces.

    Raises :class:`NoForcesError` without a model when a frame carries counts only.
    """
    if not frames:
        return np.zeros((0, N_MODULES, 3))
    if model is not None:
        counts = np.stack([np.asarray(f.counts, dtype=np.float64) for f in frames])
        return np.asarray(model.counts_to_force(counts), dtype=np.float64)
    missing = next((f for f in frames if f.forces is None), None)
    if missing is not None:
        raise NoForcesError(
            f"skin frame {missing.sequence} has no forces (a stream of counts only): give a calibration with force "
            "models (vtac calibrate force) or stream the device's forces"
        )
    return np.stack([np.asarray(f.forces, dtype=np.float64) for f in frames])


def force_model(calibration: SkinCalibration | None) -> SkinCalibration | None:
    """``calibration`` when it converts counts to forces (force models and a tare), else None."""
    return calibration if calibration is not None and calibration.has_force else None


class CalibratedSkin:
    """A :class:`~drivers.skin.base.Skin` whose frames carry forces from one owner (see the module docstring).

    Parameters
    ----------
    skin
        The driver (serial, CAN or replay), connected or not; its lifecycle stays the caller's.
    calibration
        The skin's calibration: its force models and tare convert counts (when it has both); its
        geometry is read by whoever plans with it.
    factory
        A force model that comes with the device, used when the calibration has no force models.
    """

    def __init__(
        self, skin: Skin, calibration: SkinCalibration | None = None, *, factory: ForceCalibration | None = None
    ) -> None:
        self.skin = skin
        self.factory = factory
        self._calibration = calibration
        self._listeners: dict[FrameCallback, FrameCallback] = {}
        # (driver's frame, the model that converted it, the frame with forces): the newest conversion, one
        # tuple swapped whole. The reader thread's listeners and the press polling latest() see the same
        # frames: each is converted once; a new model (a tare) never reuses a conversion of the old one.
        self._recent: tuple[SkinFrame, ForceCalibration, SkinFrame] | None = None

    # ------------------------------------------------------------------------------ the force model
    @property
    def calibration(self) -> SkinCalibration | None:
        """The calibration forces come from, with the latest accepted tare."""
        return self._calibration

    @property
    def has_force_models(self) -> bool:
        return force_model(self._calibration) is not None

    @property
    def can_tare(self) -> bool:
        """A tare changes the forces only where the calibration's force models convert the counts."""
        return self.has_force_models

    @property
    def source(self) -> str:
        """Where forces come from: ``calibration``, ``factory`` or ``device``."""
        if self.has_force_models:
            return "calibration"
        return "factory" if self.factory is not None else "device"

    def forces(self, frames: list[SkinFrame]) -> np.ndarray:
        """Module forces ``(n, 36, 3)`` N (skin frame) of ``frames``; :class:`NoForcesError` if a frame has none."""
        return frame_forces(frames, self._model())

    def with_forces(self, frame: SkinFrame) -> SkinFrame:
        """``frame`` with this skin's forces (the frame itself when they are the device's)."""
        model = self._model()
        if model is None:
            return frame
        recent = self._recent
        if recent is not None and recent[0] is frame and recent[1] is model:
            return recent[2]
        forces = model.counts_to_force(np.asarray(frame.counts, dtype=np.float64))
        converted = replace(frame, forces=np.asarray(forces, dtype=np.float64))
        self._recent = (frame, model, converted)
        return converted

    def _model(self) -> ForceCalibration | None:
        model = force_model(self._calibration)
        return self.factory if model is None else model

    def use(self, calibration: SkinCalibration | None) -> None:
        """Read forces through ``calibration`` from now on (its force models and tare, when it has them)."""
        self._calibration = calibration

    def using(self, calibration: SkinCalibration | None) -> CalibratedSkin:
        """Another reader of the same driver (and factory model) through ``calibration``; this one is unchanged."""
        return CalibratedSkin(self.skin, calibration, factory=self.factory)

    def tare(self, frames: list[SkinFrame], wrenches: np.ndarray | None = None, config: TareConfig | None = None) -> TareResult:
        """Zero the force models on ``frames`` taken off contact (``wrenches`` (M, 6): the arm's during them).

        Raises :class:`~calibration.errors.TareRejectedError` when the frames show load (the zero is then
        kept), :class:`NoForcesError` without force models to tare.
        """
        calibration = force_model(self._calibration)
        if calibration is None:
            raise NoForcesError("a tare needs a calibration with force models (vtac calibrate force)")
        counts = np.stack([np.asarray(f.counts, dtype=np.float64) for f in frames])
        result = estimate_tare(counts, wrenches, calibration, config)
        self._calibration = calibration.with_tare(result.counts, result.record())
        return result

    # ------------------------------------------------------------------- the skin, with forces
    def connect(self) -> None:
        self.skin.connect()

    def close(self) -> None:
        self.skin.close()

    def __enter__(self) -> CalibratedSkin:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def identify(self) -> SkinIdentity:
        return self.skin.identify()

    @property
    def counters(self) -> SkinCounters:
        return self.skin.counters

    def frames(self, timeout: float | None = None) -> Iterator[SkinFrame]:
        return (self.with_forces(frame) for frame in self.skin.frames(timeout))

    def wait_frames(self, n: int, timeout: float) -> list[SkinFrame]:
        return [self.with_forces(frame) for frame in self.skin.wait_frames(n, timeout)]

    def latest(self) -> SkinFrame | None:
        """The driver's latest frame with forces (converted once, however often the press polls it)."""
        frame = self.skin.latest()
        return None if frame is None else self.with_forces(frame)

    def add_listener(self, callback: FrameCallback) -> None:
        """``callback(frame)`` from the reader thread for every frame, with this skin's forces."""
        wrapped = self._listeners.setdefault(callback, self._converting(callback))
        self.skin.add_listener(wrapped)

    def remove_listener(self, callback: FrameCallback) -> None:
        wrapped = self._listeners.pop(callback, None)
        if wrapped is not None:
            self.skin.remove_listener(wrapped)

    def _converting(self, callback: FrameCallback) -> Callable[[SkinFrame], None]:
        def deliver(frame: SkinFrame) -> None:
            callback(self.with_forces(frame))

        return deliver

    def add_raw_listener(self, callback: RawListener) -> None:
        self.skin.add_raw_listener(callback)

    def remove_raw_listener(self, callback: RawListener) -> None:
        self.skin.remove_raw_listener(callback)
