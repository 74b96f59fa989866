"""What the simulated skin feels and what it reports: force sources, the device's identity and on-board calibration.

A force source is ``() -> (36, 3)`` module forces in newtons, skin frame (the simulated arm's contact
model, :class:`ScriptedLoad`, :func:`no_load`). :class:`FactoryCalibration` is a device's on-board
force conversion off its true optics; :class:`ReportedForces` maps true module forces to the forces
the device streams for them, without noise (what a simulated arm's skin stops should see).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.errors import ConfigError
from drivers.skin.base import COUNTS_MAX, N_MODULES, nominal_module_positions
from drivers.skin.codec import format_serial_number
from drivers.skin.optics import FULL_SCALE_NORMAL_N, FULL_SCALE_SHEAR_N, OptoelectronicModel

ForceSource = Callable[[], np.ndarray]


class ScriptedLoad:
    """A force source: a contact patch that presses, travels across the skin and releases, in a loop.

    The patch is a Gaussian pressure distribution of ``radius_m`` centred on a point
    moving on a circle of ``orbit_m`` around the skin centre; its total normal load
    rises and falls as ``peak_N * sin^2(pi t / period_s)``, with a tangential drag of
    ``drag`` times the normal load along the direction of motion. Forces are in the
    skin frame (pressing is -z). Time from ``clock`` (seconds).
    """

    def __init__(self, peak_N: float = 8.0, period_s: float = 2.0, radius_m: float = 0.008, orbit_m: float = 0.012,
                 drag: float = 0.1, clock: Callable[[], float] = time.monotonic) -> None:
        self.peak_N = peak_N
        self.period_s = period_s
        self.radius_m = radius_m
        self.orbit_m = orbit_m
        self.drag = drag
        self.clock = clock
        self._t0 = clock()
        self._positions = nominal_module_positions()[:, :2]

    def __call__(self) -> np.ndarray:
        t = self.clock() - self._t0
        phase = 2.0 * np.pi * t / (4.0 * self.period_s)
        centre = self.orbit_m * np.array([np.cos(phase), np.sin(phase)])
        heading = np.array([-np.sin(phase), np.cos(phase)])
        load = self.peak_N * np.sin(np.pi * t / self.period_s) ** 2
        weights = np.exp(-np.sum((self._positions - centre) ** 2, axis=1) / (2.0 * self.radius_m**2))
        normal = load * weights / max(weights.sum(), 1e-12)
        normal = np.minimum(normal, FULL_SCALE_NORMAL_N)
        forces = np.zeros((N_MODULES, 3))
        forces[:, 2] = -normal
        forces[:, :2] = self.drag * normal[:, None] * heading[None, :]
        return forces


def no_load() -> np.ndarray:
    """A force source with nothing touching the skin."""
    return np.zeros((N_MODULES, 3))


def device_identity(seed: int, serial_number: int | None = None) -> tuple[int, OptoelectronicModel]:
    """A simulated device's serial number (default: from its seed) and its optics, which follow from both."""
    number = serial_number if serial_number is not None else 0x5C000000 + (seed & 0xFFFFFF)
    return number, OptoelectronicModel.from_seed(seed, serial_number=format_serial_number(number))


def check_factory_error(value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and 0 <= value < 0.5):
        raise ConfigError(f"factory_error must be a relative error in [0, 0.5), got {value!r}")
    return float(value)


class FactoryCalibration:
    """A simulated device's on-board force conversion, off its true optics by a per-module gain and crosstalk error.

    ``F = (I + E_m) F_optics(counts)``: the optics' exact inverse (:meth:`OptoelectronicModel.counts_to_force`)
    followed by a 3 x 3 matrix per module whose error entries ``E_m`` are uniform within +- ``error``.
    Over modules and load directions the relative force error is then ``error`` rms
    (``E|E F|^2 = 3 (error^2 / 3) |F|^2``): the conversion a factory calibrated once, before the
    elastomer and the emitters aged. Drawn from the device seed (same seed and error, same matrices).
    A :class:`~drivers.skin.base.ForceCalibration`.
    """

    def __init__(self, model: OptoelectronicModel, gains: np.ndarray) -> None:
        gains = np.asarray(gains, dtype=np.float64)
        if gains.shape != (N_MODULES, 3, 3):
            raise ConfigError(f"factory gains must be ({N_MODULES}, 3, 3), got {gains.shape}")
        self.model = model
        self.gains = gains

    @classmethod
    def from_seed(cls, model: OptoelectronicModel, seed: int, error: float) -> FactoryCalibration:
        rng = np.random.default_rng([int(seed), _FACTORY_STREAM])
        return cls(model, np.eye(3) + rng.uniform(-error, error, (N_MODULES, 3, 3)))

    @property
    def serial_number(self) -> str:
        return self.model.serial_number

    def counts_to_force(self, counts: np.ndarray) -> np.ndarray:
        forces = self.model.counts_to_force(counts)
        return np.einsum("mij,...mj->...mi", self.gains, forces)


_FULL_SCALE = np.array([FULL_SCALE_SHEAR_N, FULL_SCALE_SHEAR_N, FULL_SCALE_NORMAL_N])  # per module: no channel clips inside
_FACTORY_STREAM = 0xFAC  # the factory error's random stream of a device seed (its optics use the seed itself)


class ReportedForces:
    """True module forces -> the forces a simulated device streams for them, without noise or drift.

    ``(36, 3)`` N skin frame in, ``(36, 3)`` N skin frame out: the true optics' counts (clipped as
    by the ADC; rounded too with ``quantize``) converted by the device's on-board calibration (its
    optics' inverse, or :class:`FactoryCalibration` with ``factory_error``); dead modules report
    zero. Inside the optics' full scale (10 N normal, 3 N shear per module) no channel clips and the
    inverse is exact, so without ``quantize`` this is the factory gains applied to the forces (a few
    microseconds); beyond it the counts are computed. The rounding ``quantize`` adds is 0.3 count
    rms, well below the device's count noise (2 counts by default).

    A plain object (picklable): the ``stop_forces`` of :class:`~drivers.sim.arm.SimArm`, so that an
    unpaced arm stops its presses on the forces the skin will report rather than on its own pad
    forces. The arguments are the device's (:class:`SimulatedSkin`): :meth:`from_options` takes the
    keyword arguments a ``SimulatedSkin`` or ``SkinProcess`` was built with.
    """

    def __init__(self, seed: int = 0, *, factory_error: float = 0.0, serial_number: int | None = None,
                 dead_modules: tuple[int, ...] | list[int] = (), quantize: bool = False) -> None:
        factory_error = check_factory_error(factory_error)
        _, self.model = device_identity(int(seed), serial_number)
        self.calibration: FactoryCalibration | OptoelectronicModel = self.model
        self.gains: np.ndarray | None = None
        if factory_error:
            self.calibration = FactoryCalibration.from_seed(self.model, seed, factory_error)
            self.gains = self.calibration.gains
        self.quantize = bool(quantize)
        self.dead = np.zeros(N_MODULES, dtype=bool)
        self.dead[list(dead_modules)] = True
        self._any_dead = bool(self.dead.any())
        # The per-module gains as one block-diagonal (108, 108) matrix: one matrix-vector product is
        # cheaper than any batched 3 x 3 product numpy has for 36 modules.
        self._block: np.ndarray | None = None
        if self.gains is not None:
            self._block = np.zeros((3 * N_MODULES, 3 * N_MODULES))
            for m in range(N_MODULES):
                self._block[3 * m:3 * m + 3, 3 * m:3 * m + 3] = self.gains[m]

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> ReportedForces:
        """For the device built with ``SimulatedSkin(**options)`` (other keys are ignored)."""
        return cls(int(options.get("seed", 0)), factory_error=float(options.get("factory_error", 0.0)),
                   serial_number=options.get("serial_number"), dead_modules=tuple(options.get("dead_modules", ())))

    def __call__(self, true_forces: np.ndarray) -> np.ndarray:
        forces = np.asarray(true_forces, dtype=np.float64)
        if forces.shape != (N_MODULES, 3):
            raise ConfigError(f"module forces must be ({N_MODULES}, 3), got {forces.shape}")
        if not self.quantize and np.count_nonzero(np.abs(forces) >= _FULL_SCALE) == 0:
            out = forces.copy() if self._block is None else (self._block @ forces.reshape(-1)).reshape(N_MODULES, 3)
            if self._any_dead:
                out[self.dead] = 0.0
            return out
        return self.through_counts(forces)

    def through_counts(self, true_forces: np.ndarray) -> np.ndarray:
        """The full path: counts of the true optics (rounded with ``quantize``), clipped, converted on board."""
        counts = self.model.force_to_counts(true_forces, quantize=False)
        counts[self.dead] = 0.0
        if self.quantize:
            np.rint(counts, out=counts)
        np.clip(counts, 0, COUNTS_MAX, out=counts)
        forces = np.asarray(self.calibration.counts_to_force(counts), dtype=np.float64)
        forces[self.dead] = 0.0
        return forces
