"""How far the simulated cell is from perfect: one set of amounts, and the cell's truth drawn from a seed.

The simulated devices are exact by default: modules on the nominal grid, the skin mounted at
``DEFAULT_T_EE_SKIN``, the skin's on-board force conversion the exact inverse of its optics, the
arm's measured pose the true one, without delay, and its measured wrench without noise. A real
cell is none of these, and its calibrations (docs/calibration.md) exist to correct the first
three. :class:`Imperfections` names each deviation with its amount; :meth:`Imperfections.default`
has the amounts of a real cell (each documented below and in docs/simulated-cell.md), and
:meth:`Imperfections.perfect` the exact devices of today.

What is drawn from a seed, and which seed
-----------------------------------------
A cell has one skin and one mounting: the geometry (:meth:`Imperfections.true_module_positions`,
:meth:`Imperfections.true_T_ee_skin`) is drawn from the *cell's* seed, not a session's, so that a
calibration of the cell applies to all its sessions. The draw is that of
:func:`vtac.app.benches.perturbed_skin` (same seed and amounts, same skin). The on-board
conversion's error is the skin device's own: :class:`~drivers.sim.skin.SimulatedSkin` draws it
from its device seed (``factory_error=``), like its optics and serial number. Measurement noise
(pose, wrench) is drawn from the arm's seed, per session.

Wiring (:meth:`Imperfections.arm_options`, :meth:`Imperfections.skin_options`)::

    imperfect = Imperfections.default()
    skin = SimulatedSkin(source, seed=skin_seed, **imperfect.skin_options())
    arm = SimArm(world, seed=session_seed, **imperfect.arm_options(cell_seed),
                 stop_forces=imperfect.stop_forces(skin_seed))   # ReportedForces(skin_seed, factory_error=...)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import ConfigError
from drivers.sim.skin_forces import ReportedForces
from drivers.skin.base import DEFAULT_T_EE_SKIN, N_MODULES, nominal_module_positions


@dataclass(frozen=True)
class Imperfections:
    """The amounts by which a simulated cell deviates from its nominal model (all >= 0; zero: exact).

    Attributes
    ----------
    module_offset_mm
        Each module's centre lies off its nominal grid position, in the skin plane, by up to this
        much (mm; uniform over a disc of this radius, as ``vtac.app.benches.perturbed_skin``'s
        ``max_offset_m`` and ``vtac calibrate geometry --max-offset-mm``). The geometric calibration
        (plate and sphere) measures it.
    module_height_mm
        Each module's height off the skin plane, uniform within +- this (mm).
    mounting_mm
        The skin's mounting on the flange is translated by this much (mm, a random direction).
    mounting_deg
        ... and tilted by this much (degrees, about a random in-plane axis), with a yaw uniform within
        +- this.
    optics_error
        The skin's on-board ("factory") force conversion is its true optics' inverse followed by a
        per-module 3 x 3 gain and crosstalk error ``I + E``, ``E`` uniform within +- this: streamed
        forces are off by this relative amount (rms over modules and load directions), while counts
        are those of the true optics. A force calibration fitted on counts (calibration.force)
        removes it. Passed to :class:`~drivers.sim.skin.SimulatedSkin` as ``factory_error``.
    pose_noise_mm, pose_noise_deg
        White noise (standard deviation per axis) on the arm's *measured* TCP position (mm) and
        orientation (degrees, a rotation vector's components); the impedance controller runs on the
        true state.
    latency_ms
        The arm's measured state (pose and wrench) is this old (ms, rounded to whole control cycles),
        as an FRI packet carries the previous cycle's measurement.
    wrench_noise_n, wrench_noise_nm
        White noise (standard deviation per axis) on the arm's measured force (N) and torque (N m).
    """

    module_offset_mm: float = 0.0
    module_height_mm: float = 0.0
    mounting_mm: float = 0.0
    mounting_deg: float = 0.0
    optics_error: float = 0.0
    pose_noise_mm: float = 0.0
    pose_noise_deg: float = 0.0
    latency_ms: float = 0.0
    wrench_noise_n: float = 0.0
    wrench_noise_nm: float = 0.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"Imperfections.{name} must be a finite number >= 0, got {value!r}")
        if self.optics_error >= 0.5:
            raise ConfigError(f"Imperfections.optics_error must be below 0.5 (a relative error), got {self.optics_error!r}")

    @classmethod
    def perfect(cls) -> Imperfections:
        """Exact devices: the simulated cell as it was (every amount zero)."""
        return cls()

    @classmethod
    def default(cls) -> Imperfections:
        """The amounts of a real cell (sources in docs/simulated-cell.md).

        - modules 2 mm / 0.2 mm, mounting 1 mm / 0.5 deg: a hand-assembled skin, the amounts the
          geometric calibration is specified and measured against (docs/calibration.md);
        - optics 5 %: the elastomer's stiffness and the LEDs' output drift by several percent with
          ageing and temperature after the factory calibration, against the 0.3 % of full scale a
          fresh force calibration reaches;
        - pose 0.015 mm / 0.002 deg: the KUKA LWR-IV's pose repeatability is +-0.05 mm (ISO 9283,
          mean + 3 sigma of the distance, i.e. sigma ~ 0.014 mm per axis for isotropic noise): the
          measured pose's jitter is at most that; 0.015 mm at the end of a ~0.4 m lever is 0.002 deg;
        - latency 1 ms: one FRI cycle (the measurement of cycle n arrives with packet n + 1);
        - wrench 0.1 N / 0.01 N m: a 6-axis sensor of the JR3 / ATI class resolves ~0.05-0.1 N, the
          LWR's own estimate from its joint torque sensors is noisier, ~0.1-0.5 N; the low end, as
          the tare's 0.5 N check (calibration.tare) assumes a quiet sensor.
        """
        return cls(
            module_offset_mm=2.0,
            module_height_mm=0.2,
            mounting_mm=1.0,
            mounting_deg=0.5,
            optics_error=0.05,
            pose_noise_mm=0.015,
            pose_noise_deg=0.002,
            latency_ms=1.0,
            wrench_noise_n=0.1,
            wrench_noise_nm=0.01,
        )

    # ------------------------------------------------------------------------------- the cell's truth

    def _geometry(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(module positions (36, 3) skin frame, T_ee_skin (4, 4)), drawn as vtac.app.benches.perturbed_skin does."""
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        positions = nominal_module_positions()
        T = DEFAULT_T_EE_SKIN.copy()
        if not (self.module_offset_mm or self.module_height_mm or self.mounting_mm or self.mounting_deg):
            return positions, T  # exact: no arithmetic at all
        max_offset, max_height = self.module_offset_mm * 1e-3, self.module_height_mm * 1e-3
        tilt = math.radians(self.mounting_deg)
        rng = np.random.default_rng(seed)
        radius = max_offset * np.sqrt(rng.uniform(0.0, 1.0, N_MODULES))
        angle = rng.uniform(0.0, 2.0 * math.pi, N_MODULES)
        positions[:, 0] += radius * np.cos(angle)
        positions[:, 1] += radius * np.sin(angle)
        positions[:, 2] += rng.uniform(-max_height, max_height, N_MODULES)
        direction = rng.normal(size=3)
        T[:3, 3] += self.mounting_mm * 1e-3 * direction / np.linalg.norm(direction)
        tilt_axis = np.array([*rng.normal(size=2), 0.0])
        T[:3, :3] = axis_rotation(tilt_axis, tilt) @ axis_rotation(np.array([0.0, 0.0, 1.0]), rng.uniform(-1, 1) * tilt)
        return positions, T

    def true_module_positions(self, seed: int) -> np.ndarray:
        """The cell's true module centres ``(36, 3)`` in the skin frame (m); nominal when exact."""
        return self._geometry(seed)[0]

    def true_T_ee_skin(self, seed: int) -> np.ndarray:
        """The cell's true mounting of the skin on the flange ``(4, 4)``; ``DEFAULT_T_EE_SKIN`` when exact."""
        return self._geometry(seed)[1]

    # ------------------------------------------------------------------------------- device options

    @property
    def pose_noise_std(self) -> tuple[float, float]:
        """``SimArm(pose_noise_std=)``: (m, rad)."""
        return (self.pose_noise_mm * 1e-3, math.radians(self.pose_noise_deg))

    @property
    def wrench_noise_std(self) -> tuple[float, float]:
        """``SimArm(wrench_noise_std=)``: (N, N m)."""
        return (float(self.wrench_noise_n), float(self.wrench_noise_nm))

    @property
    def measurement_latency_s(self) -> float:
        """``SimArm(measurement_latency_s=)``: s."""
        return self.latency_ms * 1e-3

    def arm_options(self, cell_seed: int) -> dict[str, Any]:
        """Keyword arguments of :class:`~drivers.sim.arm.SimArm` for this cell (all but ``stop_forces``)."""
        positions, T = self._geometry(cell_seed)
        return {
            "true_module_positions": positions,
            "T_ee_skin": T,
            "pose_noise_std": self.pose_noise_std,
            "measurement_latency_s": self.measurement_latency_s,
            "wrench_noise_std": self.wrench_noise_std,
        }

    def skin_options(self) -> dict[str, Any]:
        """Keyword arguments of :class:`~drivers.sim.skin.SimulatedSkin` (and ``ReportedForces``)."""
        return {"factory_error": float(self.optics_error)}

    def stop_forces(self, skin_seed: int, dead_modules: tuple[int, ...] = ()) -> ReportedForces:
        """``SimArm(stop_forces=)`` for the skin device of ``skin_seed``: the forces it streams for true ones."""
        return ReportedForces(skin_seed, dead_modules=dead_modules, **self.skin_options())


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K
