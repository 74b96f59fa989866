"""The simulated arm's physics: Cartesian impedance dynamics carrying the skin's pads over a simulated world.

Model
-----
The end effector is a 6-axis mass-spring-damper about the impedance setpoint,
integrated with semi-implicit Euler at ``cycle_s`` (1 kHz by default)::

    M a = K (x_d - x) - D v + w_ext,      D = 2 zeta sqrt(K M)   (per axis)

with ``K`` and ``zeta`` from :class:`~drivers.arm.base.ImpedanceParams`, an apparent
mass of 2 kg per translational axis and 0.05 kg m^2 per rotational axis, and the
orientation error as a rotation vector (base frame, ``R = exp(theta) R_d``). The
external wrench ``w_ext`` is the sum of the skin's pad forces
(:mod:`drivers.sim.pads`) with its moment about the TCP: the arm feels exactly the
module forces that :meth:`SimArmPhysics.module_forces` hands to the simulated skin.

Out of contact the dynamics are linear per axis: :meth:`SimArmPhysics._coast` integrates
many cycles at once (:mod:`drivers.sim.coasting`); the commands that coast are in
:mod:`drivers.sim.arm`.

Measurement: :meth:`SimArmPhysics.state` reports the *measured* state, which may be
``measurement_latency_s`` old (whole cycles: a ring of the last states) and carry
white noise on the pose (``pose_noise_std``, drawn once per cycle at the first
``state()`` of that cycle) and the wrench (``wrench_noise_std``). The reported time
is the current one: a measurement arrives late, stamped on arrival, as in an FRI
packet. The press's force stop sees the same delayed, noisy wrench; its depth stop,
the moves' settling and safety limit and the hold poses of ``stop`` / ``recover``
run on the true state (the controller's own, exact), as does the physics.

Not modelled: joint space (no kinematics, joint limits, singularities or
redundancy; the Cartesian impedance is ideal and decoupled), gravity compensation
errors, controller delay and the 7-DOF arm's configuration-dependent apparent
mass, collisions of anything but the skin's pads (the flange and the skin's edges
pass through objects), and object motion.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.arm.base import ArmState, ImpedanceParams, SafetyLimits, pose
from drivers.arm.motion import rotation_exp, rotation_log, validate_impedance
from drivers.errors import ConfigError
from drivers.sim.coasting import accumulate_time, coast, coast_groups
from drivers.sim.pads import PadArray, PadParams
from drivers.sim.world import World
from drivers.skin.base import DEFAULT_T_EE_SKIN, N_MODULES, nominal_module_positions

DEFAULT_MASS = (2.0, 2.0, 2.0, 0.05, 0.05, 0.05)  # kg x3, kg m^2 x3
BOARD_CYCLES = 10  # unpaced, module forces go to a force board every this many cycles (and after every command)
ROTATION_REBUILD = 1e-5  # rad of orientation change on an axis before the skin's rotation is recomputed


class SimArmPhysics:
    """The state and dynamics of the simulated arm (:class:`~drivers.sim.arm.SimArm` adds the commands).

    Parameters
    ----------
    world
        The world the pads touch (default: an empty table at z = 0).
    true_module_positions
        ``(36, 3)`` module centres in the skin frame (m) used by the physics; the
        nominal grid by default. Calibration studies pass perturbed positions here.
    T_ee_skin
        ``(4, 4)`` true mounting of the skin on the flange (default ``DEFAULT_T_EE_SKIN``).
    pads
        Pad parameters (default :class:`~drivers.sim.pads.PadParams`).
    limits, impedance
        Safety limits and initial impedance.
    start_position
        Initial TCP position (m), tool down, at rest.
    cycle_s
        Integration step (s).
    seed
        Seed of the measurement noise (the only random element).
    pacing
        Pace commands to the wall clock (real time).
    wrench_noise_std
        White noise (N, N m) on the measured wrench; the dynamics use the true wrench.
    coasting
        Unpaced, integrate free-space stretches many cycles at a time
        (:mod:`drivers.sim.coasting`; the same checks, cycle by cycle, the same wrench
        noise draws, and the same states to rounding). False steps every cycle.
        ``cycles_coasted`` counts them.
    pose_noise_std
        White noise (m, rad) on the measured TCP position (per axis) and orientation
        (a rotation vector, per axis, applied in the base frame); the controller uses the
        true pose. From a generator of its own (seeded from ``seed``), so that it does not
        change the wrench noise's draws.
    measurement_latency_s
        The measured state (pose and wrench) is this old, rounded to whole cycles.
    stop_forces
        ``(36, 3) N skin frame -> (36, 3) N``: the skin stops of an unpaced press are checked
        on ``stop_forces(pad forces)`` instead of the pad forces themselves (the forces as the
        skin reports them, :class:`~drivers.sim.skin_forces.ReportedForces`).
    stop_period_s
        With ``stop_forces``: the skin's sample period (s). The skin stops of an unpaced press
        then see a new measurement once per period, as a controller reading the skin stream
        does (the latest frame changes at the skin's rate, not at the arm's 1 kHz).
    """

    def __init__(
        self,
        world: World | None = None,
        *,
        true_module_positions: np.ndarray | None = None,
        T_ee_skin: np.ndarray | None = None,
        pads: PadParams | None = None,
        limits: SafetyLimits | None = None,
        impedance: ImpedanceParams | None = None,
        start_position: tuple[float, float, float] = (0.55, 0.0, 0.25),
        mass: tuple[float, ...] = DEFAULT_MASS,
        cycle_s: float = 0.001,
        acceleration: float = 0.5,
        settle_speed: float = 0.002,
        seed: int = 0,
        pacing: bool = False,
        wrench_noise_std: tuple[float, float] = (0.0, 0.0),
        coasting: bool = True,
        pose_noise_std: tuple[float, float] = (0.0, 0.0),
        measurement_latency_s: float = 0.0,
        stop_forces: Callable[[np.ndarray], np.ndarray] | None = None,
        stop_period_s: float | None = None,
    ) -> None:
        self.world = world if world is not None else World()
        self.limits = limits or SafetyLimits()
        positions = nominal_module_positions() if true_module_positions is None else np.asarray(true_module_positions, float)
        if positions.shape != (N_MODULES, 3):
            raise ConfigError(f"true_module_positions must be ({N_MODULES}, 3), got {positions.shape}")
        self.true_module_positions = positions.copy()
        self.T_ee_skin = (DEFAULT_T_EE_SKIN if T_ee_skin is None else np.asarray(T_ee_skin, dtype=np.float64)).copy()
        if self.T_ee_skin.shape != (4, 4):
            raise ConfigError("T_ee_skin must be 4x4")
        self.pad_params = pads or PadParams()
        if cycle_s <= 0 or min(mass) <= 0:
            raise ConfigError("cycle and masses must be positive")
        self.cycle_s = float(cycle_s)
        self.acceleration = float(acceleration)
        self.settle_speed = float(settle_speed)
        self.pacing = bool(pacing)
        self.coasting = bool(coasting)
        self.cycles_coasted = 0
        self.seed = seed
        self._noise_std = (float(wrench_noise_std[0]), float(wrench_noise_std[1]))
        self._rng = np.random.default_rng(seed)
        self._noise_scale = np.repeat(self._noise_std, 3)
        self.pose_noise_std = (float(pose_noise_std[0]), float(pose_noise_std[1]))
        if not all(math.isfinite(v) and v >= 0 for v in (*self._noise_std, *self.pose_noise_std)):
            raise ConfigError("noise standard deviations must be finite and >= 0")
        self._pose_rng = np.random.default_rng([seed, 1])
        self._pose_noise_key = math.nan  # the time of the cycle whose pose noise was drawn
        self._pose_noise = (np.zeros(3), np.eye(3))
        if not (math.isfinite(measurement_latency_s) and measurement_latency_s >= 0):
            raise ConfigError(f"measurement_latency_s must be finite and >= 0, got {measurement_latency_s!r}")
        self.latency_cycles = int(round(measurement_latency_s / cycle_s))
        self.stop_forces = stop_forces
        if stop_period_s is not None and not (math.isfinite(stop_period_s) and stop_period_s > 0):
            raise ConfigError(f"stop_period_s must be positive, got {stop_period_s!r}")
        self.stop_period_s = stop_period_s
        self._stop_cache: tuple[Any, np.ndarray | None] = (None, None)
        self._mass = np.asarray(mass, dtype=np.float64)
        # The TCP (flange origin) in the skin frame: pad moments are taken about it.
        tcp_in_skin = np.linalg.inv(self.T_ee_skin)[:3, 3]
        self._pads = PadArray(self.world, self.true_module_positions, self.pad_params, moment_reference=tcp_in_skin)
        self._lock = threading.RLock()
        self._stop_event = threading.Event()
        self._connected = False
        self._fault: str | None = None
        self._impedance = impedance or ImpedanceParams()
        validate_impedance(self._impedance)
        self._set_gains(self._impedance)
        self._start_position = np.asarray(start_position, dtype=np.float64)
        self._t = 0.0
        self._T_skin = np.eye(4)
        self._reset_state(pose(self._start_position))

    # ------------------------------------------------------------------------------------------ state

    def _set_gains(self, params: ImpedanceParams) -> None:
        self._K = np.asarray(params.stiffness, dtype=np.float64)
        self._D = 2.0 * np.asarray(params.damping, dtype=np.float64) * np.sqrt(self._K * self._mass)
        self._K_dt_M = self._K * self.cycle_s / self._mass
        self._D_dt_M = self._D * self.cycle_s / self._mass
        self._dt_M = self.cycle_s / self._mass
        self._coast_groups = coast_groups(self._K_dt_M, self._D_dt_M, self.cycle_s)
        # Semi-implicit Euler is stable for omega * dt < 2; keep a wide margin.
        omega = np.sqrt(self._K / self._mass)
        if float(omega.max()) * self.cycle_s > 0.5:
            raise ConfigError("impedance too stiff for the simulation cycle")

    def _reset_state(self, T: np.ndarray) -> None:
        self._x = np.zeros(6)
        self._x[:3] = T[:3, 3]
        self._v = np.zeros(6)
        self._velocity3 = self._v[:3]  # a view: the pads' damping reads the current linear velocity
        self._buffer6 = np.zeros(6)
        self._xd = np.zeros(6)
        self._xd[:3] = T[:3, 3]
        self._R_d = T[:3, :3].copy()
        self._wrench = np.zeros(6)
        self._measured_wrench = np.zeros(6)
        self._rotation_key = 0
        self._pads.reset()
        self._rebuild_rotation()
        self._latest_forces: tuple[np.ndarray, np.ndarray] = (np.zeros((N_MODULES, 3)), self._T_skin[:3, :3].copy())
        self._update_contact()
        # The last latency_cycles + 1 states (x, wrench, setpoint rotation), a ring. The pads hand back a new
        # wrench every cycle in contact (and one zero wrench out of it), and a rotation change a new R_d:
        # only x, updated in place, is copied.
        length = self._history_length = self.latency_cycles + 1
        self._history_x = [self._x.copy() for _ in range(length)]
        self._history_wrench = [self._wrench] * length
        self._history_R_d = [self._R_d] * length
        self._recorded = 0

    def _rebuild_rotation(self) -> None:
        self._theta_built = self._x[3:].copy()
        self._R = rotation_exp(self._theta_built) @ self._R_d
        self._rotation_key += 1
        self._T_ee = pose(self._x[:3], self._R)
        self._T_skin = self._T_ee @ self.T_ee_skin
        self._skin_translation = self._T_skin[:3, 3]  # a view, updated in place every cycle
        self._skin_offset = self._T_skin[:3, 3] - self._T_ee[:3, 3]

    def _update_contact(self) -> None:
        """Pad forces at the current pose; publishes them for module_forces()."""
        x, built = self._x, self._theta_built
        # Rebuild the rotation only once the orientation error has changed by 10 urad on an axis: 0.25 um at
        # the skin's edge (25 mm from its centre), far below the pads' compression (~1 mm) and the press's
        # setpoint step (20 um per 1 ms cycle at 20 mm/s). Scalar compares are cheap; a rebuild is not.
        limit = ROTATION_REBUILD
        if abs(x[3] - built[0]) > limit or abs(x[4] - built[1]) > limit or abs(x[5] - built[2]) > limit:
            self._rebuild_rotation()
        np.add(x[:3], self._skin_offset, out=self._skin_translation)
        forces, wrench = self._pads.evaluate(self._T_skin, self._velocity3, self._rotation_key)
        self._wrench = wrench
        rotated = self._rotation_key != self._published_key
        if rotated:
            self._published_rotation = self._T_skin[:3, :3].copy()
            self._published_key = self._rotation_key
        board = self._force_board
        if board is not None and (rotated or forces is not self._latest_forces[0]):
            # Free space hands back the same zero array every cycle: nothing new to publish. Unpaced, the arm
            # outruns the skin's wall-clock sampling many times over: publish every BOARD_CYCLES cycles, and
            # at the end of every command (_flush_board), so a skin measuring a held press sees its end state.
            self._board_due -= 1
            if rotated or self._board_due <= 0 or self.pacing:
                board.write(forces, self._published_rotation if rotated else None)
                self._board_due = BOARD_CYCLES
                self._board_stale = False
            else:
                self._board_stale = True
        self._latest_forces = (forces, self._published_rotation)

    def _flush_board(self) -> None:
        if self._force_board is not None and self._board_stale:
            self._force_board.write(self._latest_forces[0])
            self._board_stale = False

    _published_key = -1
    _published_rotation = np.eye(3)
    _force_board: Any = None
    _board_due = 0
    _board_stale = False

    def publish_forces_to(self, board: Any) -> None:
        """Also write every cycle's module forces to ``board`` (a :class:`~drivers.sim.skin_process.ForceBoard`).

        For a simulated skin in another process, which cannot call :meth:`module_forces`.
        """
        self._force_board = board
        if board is not None:
            board.write(self._latest_forces[0], self._latest_forces[1])

    def _step(self) -> None:
        """One control cycle: integrate the impedance dynamics (semi-implicit Euler), then update the contact."""
        # v += dt (K (x_d - x) - D v + w) / M, with K dt / M etc. precomputed; then x += v dt.
        error = np.subtract(self._xd, self._x, out=self._buffer6)
        error *= self._K_dt_M
        error -= self._D_dt_M * self._v
        error += self._wrench * self._dt_M
        self._v += error
        self._x += self._v * self.cycle_s
        self._t += self.cycle_s
        self._update_contact()
        if self.latency_cycles:
            self._record()

    def _record(self, x: np.ndarray | None = None) -> None:
        """Keep the current cycle's state (or position ``x`` out of contact) for the measurement ``latency_cycles`` later."""
        i = self._recorded % self._history_length
        self._history_x[i] = self._x.copy() if x is None else x
        self._history_wrench[i] = self._wrench
        self._history_R_d[i] = self._R_d
        self._recorded += 1

    def _measurement(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The measured (x (6,), R_d, true wrench (6,)): the current state, or ``latency_cycles`` old."""
        if not self.latency_cycles:
            return self._x, self._R_d, self._wrench
        i = self._recorded % self._history_length  # the oldest in the ring: latency_cycles before the last
        return self._history_x[i], self._history_R_d[i], self._history_wrench[i]

    def _can_coast(self, press: bool = False) -> bool:
        """Whether the coming cycles may be coasted: unpaced, the pads clear of the world now; for a press, no
        contact still in the delayed measurement its force stop sees."""
        if not self.coasting or self.pacing or self._wrench.any():
            return False
        if press and self.latency_cycles and any(w.any() for w in self._history_wrench):
            return False
        return bool(self._pads.clear_of_world(self._T_skin[2, 3], self._T_skin, self._rotation_key))

    def _coast(self, setpoints: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """The free-space states of the coming cycles, with setpoint positions ``setpoints`` (k, 3).

        Returns how many of them, from the first, :meth:`_step` would have run without
        touching the world and without recomputing the skin's rotation, and the states
        (positions and velocities, (k, 6)). Nothing is committed.
        """
        targets = np.empty((len(setpoints), 6))
        targets[:, :3] = setpoints
        targets[:, 3:] = self._xd[3:]
        positions, velocities = coast(self._x, self._v, targets, self._coast_groups, self.cycle_s)
        clear = self._pads.clear_of_world(positions[:, 2] + self._skin_offset[2], self._T_skin, self._rotation_key)
        clear &= (np.abs(positions[:, 3:] - self._theta_built) <= ROTATION_REBUILD).all(axis=1)
        blocked = np.flatnonzero(~clear)
        return (int(blocked[0]) if len(blocked) else len(clear)), positions, velocities

    def _commit_coast(self, n: int, setpoints: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """Take the state after the first ``n`` coasted cycles; returns the simulated times of all ``n``."""
        self._x[:] = positions[n - 1]
        self._v[:] = velocities[n - 1]
        self._xd[:3] = setpoints[n - 1]
        times = accumulate_time(self._t, self.cycle_s, n)
        self._t = float(times[-1])
        self.cycles_coasted += n
        self._update_contact()
        if self.latency_cycles:
            # Only the last latency_cycles + 1 coasted states can still be measured.
            first = max(n - self._history_length, 0)
            self._recorded += first
            for k in range(first, n):
                self._record(positions[k])
        return times

    def _measured(self) -> np.ndarray:
        """The measured wrench: delayed by ``latency_cycles``, with white noise."""
        wrench = self._history_wrench[self._recorded % self._history_length] if self.latency_cycles else self._wrench
        if self._noise_std == (0.0, 0.0):
            return wrench
        # One draw of six: the same numbers as three forces, then three torques.
        return wrench + self._rng.standard_normal(6) * self._noise_scale

    def _pose_noise_now(self) -> tuple[np.ndarray, np.ndarray]:
        """This cycle's pose noise (position offset (3,) m, rotation (3, 3)), drawn at its first request."""
        if self._pose_noise_key != self._t:
            offset = self._pose_rng.normal(0.0, self.pose_noise_std[0], 3)
            rotation = rotation_exp(self._pose_rng.normal(0.0, self.pose_noise_std[1], 3))
            self._pose_noise = (offset, rotation)
            self._pose_noise_key = self._t
        return self._pose_noise

    def _true_pose(self) -> np.ndarray:
        return pose(self._x[:3].copy(), rotation_exp(self._x[3:]) @ self._R_d)

    def _reported_stop_forces(self) -> np.ndarray:
        """``stop_forces`` of the latest pad forces (skin frame); free space's unchanged zeros are converted once."""
        latest = self._latest_forces
        key, result = self._stop_cache
        if key is not None and key[0] is latest[0] and key[1] is latest[1] and result is not None:
            return result
        assert self.stop_forces is not None
        result = np.asarray(self.stop_forces(latest[0] @ latest[1]), dtype=np.float64)
        self._stop_cache = (latest, result)
        return result

    def _setpoint_pose(self) -> np.ndarray:
        return pose(self._xd[:3], self._R_d)

    def _set_setpoint_rotation(self, R_d: np.ndarray) -> None:
        if np.abs(R_d - self._R_d).max() == 0.0:
            return
        R = rotation_exp(self._x[3:]) @ self._R_d
        self._R_d = R_d.copy()
        self._x[3:] = rotation_log(R @ R_d.T)
        self._rebuild_rotation()


    # ------------------------------------------------------------------------------------------ measurement

    def state(self) -> ArmState:
        """The measured state (lock-free snapshot; consistent between commands).

        With ``measurement_latency_s`` the pose and wrench are that old, with ``pose_noise_std`` and
        ``wrench_noise_std`` noisy; the time and the commanded pose are the current ones.
        """
        x, R_d, _ = self._measurement()
        position, R = x[:3].copy(), rotation_exp(x[3:]) @ R_d
        if self.pose_noise_std != (0.0, 0.0):
            offset, rotation = self._pose_noise_now()
            position += offset
            R = rotation @ R
        return ArmState(
            time_s=self._t,
            T_base_ee=pose(position, R),
            wrench=self._measured().copy(),
            T_base_ee_commanded=self._setpoint_pose(),
            host_time_ns=time.monotonic_ns(),
            fault=self._fault,
        )

    # ------------------------------------------------------------------------------------------ simulation read-outs

    def module_forces(self) -> np.ndarray:
        """Latest pad forces ``(36, 3)`` on the skin, newtons, skin frame (thread-safe; for the simulated skin)."""
        forces, R_base_skin = self._latest_forces  # one tuple, swapped atomically by the simulation
        return forces @ R_base_skin

    def module_forces_base(self) -> np.ndarray:
        """Latest pad forces ``(36, 3)`` on the skin, newtons, base frame."""
        return self._latest_forces[0].copy()

    def T_base_skin(self) -> np.ndarray:
        """True pose of the skin frame (4x4) at the true end-effector pose (not the measured one)."""
        return self._true_pose() @ self.T_ee_skin

    def module_positions_base(self) -> np.ndarray:
        """True module centres ``(36, 3)`` in the base frame (m)."""
        T = self.T_base_skin()
        return self.true_module_positions @ T[:3, :3].T + T[:3, 3]

    def reference_wrench(self, frame: str = "skin", noise_std: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """A reference force/torque sensor between flange and skin: the exact pad wrench plus optional noise.

        Parameters
        ----------
        frame
            ``"skin"``: force and moment about the skin origin in the skin frame;
            ``"base"``: about the skin origin in the base frame.
        noise_std
            Standard deviation of white noise on force (N) and torque (N m), drawn from the arm's seeded generator.

        Returns
        -------
        (6,) Fx Fy Fz (N) Tx Ty Tz (N m), the wrench the pads exert on the skin.
        """
        if frame not in ("skin", "base"):
            raise ConfigError("frame must be 'skin' or 'base'")
        forces_base, R = self._latest_forces
        T = self.T_base_skin()
        lever = self.true_module_positions @ T[:3, :3].T
        force = forces_base.sum(axis=0)
        torque = np.cross(lever, forces_base).sum(axis=0)
        if frame == "skin":
            force, torque = force @ T[:3, :3], torque @ T[:3, :3]
        wrench = np.concatenate([force, torque])
        if noise_std[0] > 0 or noise_std[1] > 0:
            wrench = wrench + np.concatenate([self._rng.normal(0, noise_std[0], 3), self._rng.normal(0, noise_std[1], 3)])
        return wrench
