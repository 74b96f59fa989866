"""Geometric calibration: where each module sits in the end-effector frame, and how the skin is mounted.

Two references at known base-frame positions, touched by the arm with the skin facing down:

**Flat plate (skin plane).** The skin is lowered onto a level plate in small set-point steps under a stiff
impedance; at every step the measured pose and the module forces are recorded. A pad on a flat surface
follows Hertz's law ``F ~ delta^1.5`` (drivers/sim/pads.py; a rounded silicone pad), so ``F^(2/3)`` is linear
in the module's height above the plate: each module's line crosses zero where its sensing surface meets
the plate, which gives the module's coordinate along the end-effector z axis (least squares per module).

**Sphere (module centres).** A sphere of known top position is pressed by one module at a time, with the
skin levelled (its plane perpendicular to the press, from the plate fit). The module's pad and the sphere
are both symmetric, so the module's normal force with the sphere at ``c + o`` equals the force at
``c - o`` exactly when ``c`` is the module's centre, whatever the contact law. Per axis (base x, then y:
in the levelled skin's plane) the procedure presses at ``estimate +- d`` and moves the estimate towards the
stronger side by ``d (f+ - f-) / (f+ + f-)`` (mirror balance); three iterations converge. The contact
points come from the arm's measured poses, and each press corrects its setpoint until the measured depth
is the target, so the arm's compliance (a neighbour touching the sphere lifts it on one side only) does
not bias the balance.

The module positions are the result (the point cloud is built from them); the mounting ``T_ee_skin`` is the
rigid transform that best maps the nominal grid onto them (least squares, Kabsch), and the normals are
the plate-fitted skin plane's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration.errors import InsufficientDataError, NotCalibratedError, SerialMismatchError
from calibration.model import ProcedureRecord, SkinCalibration, transform_points, utc_now
from calibration.sampling import SkinForceReader
from calibration.skin_forces import CalibratedSkin
from drivers.arm.base import TOOL_DOWN, Arm, ArmState, ImpedanceParams, pose
from drivers.skin.base import N_MODULES, Skin

ForceReader = Callable[[], np.ndarray]  # () -> (36, 3) module forces, N, skin frame


@contextmanager
def held_impedance(arm: Arm, params: ImpedanceParams) -> Iterator[None]:
    """Run a procedure at ``params``, then give the arm back the impedance it had (when it says which)."""
    previous = getattr(arm, "impedance", None)
    arm.set_impedance(params)
    try:
        yield
    finally:
        if previous is not None:
            arm.set_impedance(previous)


@dataclass(frozen=True)
class SphereReference:
    """A rigid sphere whose top (highest point) is at ``top_base`` (m, base frame)."""

    top_base: tuple[float, float, float]
    radius_m: float


@dataclass(frozen=True)
class PlateReference:
    """A level rigid plate: top face at ``height_m`` (base z), large enough under ``centre_xy``."""

    height_m: float
    centre_xy: tuple[float, float]


@dataclass(frozen=True)
class GeometryConfig:
    """Parameters of the geometric calibration (metres, seconds, newtons)."""

    probe_offset_m: float = 2.5e-3  # mirror-balance half-distance d
    press_depth_m: float = 0.3e-3  # set-point below the sphere top
    iterations: int = 3
    settle_s: float = 0.15  # rest at each press pose before measuring (impedance settling time ~4 / (zeta omega))
    depth_corrections: int = 2  # setpoint corrections per sphere press so the measured depth is the target
    clearance_m: float = 1.5e-3  # approach height above the reference
    speed: float = 0.03  # m/s for the short moves
    transit_speed: float = 0.1  # m/s between modules
    plate_start_m: float = 1.5e-3  # first plate step, skin plane above the plate (nominal)
    plate_step_m: float = 0.05e-3
    plate_max_force_n: float = 25.0  # stop stepping onto the plate at this total force
    plate_fit_force_n: tuple[float, float] = (0.03, 1.5)  # module forces used in the Hertz fit
    min_balance_force_n: float = 0.02  # below this on both sides the sphere missed the module
    stiffness: ImpedanceParams = field(
        default_factory=lambda: ImpedanceParams(stiffness=(5000.0, 5000.0, 5000.0, 300.0, 300.0, 300.0))
    )


@dataclass(frozen=True, eq=False)
class GeometryResult:
    calibration: SkinCalibration
    module_positions_ee: np.ndarray  # (36, 3)
    T_ee_skin: np.ndarray  # (4, 4)
    plane_normal_ee: np.ndarray  # (3,)
    balance_residual: np.ndarray  # (36, 2) last normalised force imbalance per axis
    presses: int
    details: dict[str, Any]


def normal_force(forces_skin: np.ndarray) -> np.ndarray:
    """Pressing force per module (N): minus the skin-frame z component, clipped at zero."""
    return np.maximum(-np.asarray(forces_skin)[..., 2], 0.0)


def _pose_for(point_ee: np.ndarray, target_base: np.ndarray, rotation: np.ndarray = TOOL_DOWN) -> np.ndarray:
    """End-effector pose with ``rotation`` that puts the end-effector point ``point_ee`` at ``target_base``."""
    return pose(np.asarray(target_base) - rotation @ np.asarray(point_ee), rotation)


def levelling_rotation(normal_ee: np.ndarray) -> np.ndarray:
    """Tool-down orientation turned so that a skin with outward normal ``normal_ee`` faces exactly base -z.

    The smallest rotation (Rodrigues) taking ``normal_ee`` to the end effector's z axis, after TOOL_DOWN.
    """
    n = np.asarray(normal_ee, dtype=float) / np.linalg.norm(normal_ee)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(n, z)
    sin, cos = float(np.linalg.norm(axis)), float(n @ z)
    if sin < 1e-12:
        return TOOL_DOWN.copy()
    k = axis / sin
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    align = np.eye(3) + sin * K + (1.0 - cos) * K @ K
    return TOOL_DOWN @ align


def hertz_zero_crossings(
    heights: np.ndarray, normal_forces: np.ndarray, fit_force_n: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Where each module's force would vanish, from a descent onto a rigid flat surface.

    ``heights`` ``(M, K)`` are the modules' estimated points along the pressing axis at the K steps
    (metres, any origin), ``normal_forces`` ``(M, K)`` their normal forces (N). A Hertzian pad gives
    ``F^(2/3) = a (c - h)``: fitted by least squares on the readings within ``fit_force_n``, the zero
    crossing ``c`` is the height at which the module's pad meets the surface unloaded. Modules with fewer
    than three usable readings (the last to touch a tilted skin) use the median slope of the others.

    Returns the crossings ``(M,)`` (NaN where a module never read a usable force) and the line fit's
    residual rms ``(M,)`` in N^(2/3) (NaN where not fitted on its own line).
    """
    n_modules = heights.shape[0]
    residual = np.full(n_modules, np.nan)
    lo, hi = fit_force_n
    response = np.clip(normal_forces, 0.0, None) ** (2.0 / 3.0)
    usable = (response >= lo ** (2.0 / 3.0)) & (response <= hi ** (2.0 / 3.0))
    slopes = np.full(n_modules, np.nan)
    crossings = np.full(n_modules, np.nan)
    for i in range(n_modules):
        use = usable[i].copy()
        for _ in range(2):  # fit, drop readings far off the line (a disturbed frame), refit
            if use.sum() < 3:
                break
            A = np.column_stack([heights[i, use], np.ones(int(use.sum()))])
            (slope, intercept), *_ = np.linalg.lstsq(A, response[i, use], rcond=None)
            error = np.abs(heights[i] * slope + intercept - response[i])
            spread = 1.4826 * float(np.median(error[use])) + 1e-3
            use &= error <= 4.0 * spread
        if use.sum() < 3:
            continue
        A = np.column_stack([heights[i, use], np.ones(int(use.sum()))])
        (slope, intercept), *_ = np.linalg.lstsq(A, response[i, use], rcond=None)
        if slope < 0:
            slopes[i] = slope
            crossings[i] = -intercept / slope
            residual[i] = float(np.sqrt(np.mean((A @ [slope, intercept] - response[i, use]) ** 2)))
    if np.isfinite(slopes).any():
        common = float(np.nanmedian(slopes))
        for k in np.flatnonzero(~np.isfinite(crossings) & usable.any(axis=1)):
            use = usable[k]
            crossings[k] = float(np.mean(heights[k, use] - response[k, use] / common))
    return crossings, residual


def fit_plate_heights(
    poses: np.ndarray, forces: np.ndarray, plate: PlateReference, positions_ee: np.ndarray, config: GeometryConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Module z coordinates (end-effector frame) from plate descents.

    Returns z (36,), fully fitted (36,) bool (own line; the others used the median slope or kept their
    previous z) and the line fit's residual rms (36,, NaN where not fully fitted).

    For module ``i`` at step ``j`` the height of its estimated point above the plate is
    ``h_ij = (T_j p_i)_z - plate``; ``F_ij^(2/3) = a_i (c_i - h_ij)`` by least squares, and the zero
    crossing ``h = c_i`` means the true point is ``c_i`` further along the pressing direction. Modules
    with fewer than three usable steps (the last to touch a tilted skin) use the median slope of the others.
    """
    z = positions_ee[:, 2].copy()
    heights = np.einsum("jk,ik->ij", poses[:, 2, :3], positions_ee) + poses[None, :, 2, 3] - plate.height_m  # (36, K)
    crossings, residual = hertz_zero_crossings(heights, normal_force(forces).T, config.plate_fit_force_n)
    R22 = float(np.mean(poses[:, 2, 2]))
    fitted = np.isfinite(crossings)
    fully_fitted = np.isfinite(residual)
    # (R p_true)_z = (R p_est)_z - crossing, with R[2, 2] the z-to-z term of the (tool-down) poses.
    z[fitted] = positions_ee[fitted, 2] - crossings[fitted] / R22
    return z, fully_fitted, residual


def rigid_fit(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rigid ``T`` (4, 4) minimising ``sum |T source_i - target_i|^2`` (Kabsch; SVD of the cross-covariance)."""
    a = source - source.mean(axis=0)
    b = target - target.mean(axis=0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = target.mean(axis=0) - R @ source.mean(axis=0)
    return T


def fit_mounting(nominal_skin: np.ndarray, positions_ee: np.ndarray) -> np.ndarray:
    """Rigid ``T_ee_skin`` that best maps the nominal grid onto the measured module positions (least squares)."""
    return rigid_fit(nominal_skin, positions_ee)


def fit_plane_normal(positions_ee: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Unit normal of the best plane through the points, oriented like ``reference``."""
    centred = positions_ee - positions_ee.mean(axis=0)
    normal = np.linalg.svd(centred)[2][-1]
    return normal if normal @ reference >= 0 else -normal


class GeometryProcedure:
    """Runs the plate descent and the sphere mirror balance on an arm, reading module forces.

    Parameters
    ----------
    arm
        Connected arm carrying the skin.
    read_forces
        ``() -> (36, 3)`` module forces (N, skin frame) measured after the call, e.g.
        :class:`calibration.sampling.SkinForceReader`.
    sphere, plate
        The references, at known base-frame positions.
    """

    def __init__(
        self,
        arm: Arm,
        read_forces: ForceReader,
        sphere: SphereReference,
        plate: PlateReference,
        config: GeometryConfig | None = None,
    ) -> None:
        self.arm = arm
        self.read_forces = read_forces
        self.sphere = sphere
        self.plate = plate
        self.config = config or GeometryConfig()
        self.presses = 0
        # Sphere presses level the skin (its plane perpendicular to the press): a tilted finite pad would
        # make the force-versus-offset response lopsided and bias the balance by ~R * tilt.
        self.press_rotation = TOOL_DOWN.copy()

    # -------------------------------------------------------------------------------------------------------

    def plate_descent(self, positions_ee: np.ndarray, rotation: np.ndarray = TOOL_DOWN) -> tuple[np.ndarray, np.ndarray]:
        """Step the skin onto the plate; returns measured poses ``(K, 4, 4)`` and forces ``(K, 36, 3)``."""
        c = self.config
        centre_ee = positions_ee.mean(axis=0)
        target = np.array([self.plate.centre_xy[0], self.plate.centre_xy[1], self.plate.height_m])
        above = _pose_for(centre_ee, target + [0.0, 0.0, c.clearance_m + c.plate_start_m], rotation)
        self.arm.move_to(above, c.transit_speed)
        poses, forces = [], []
        offset = c.plate_start_m
        while offset > -20 * c.plate_start_m:
            self.arm.move_to(_pose_for(centre_ee, target + [0.0, 0.0, offset], rotation), c.speed)
            state = self._settle()
            poses.append(state.T_base_ee)
            forces.append(self.read_forces())
            self.presses += 1
            if float(np.linalg.norm(state.wrench[:3])) >= c.plate_max_force_n:
                break
            offset -= c.plate_step_m
        self.arm.move_to(above, c.speed)
        return np.stack(poses), np.stack(forces)

    def _settle(self) -> ArmState:
        """Let the arm come to rest at its setpoint (the arm's own settling tolerance is coarser than a
        calibration needs, and a pad's damping makes a still-moving contact read high)."""
        settle = getattr(self.arm, "settle", None)
        if callable(settle):  # a simulated arm advances its clock only while commanded
            state = settle(self.config.settle_s)
            return state if isinstance(state, ArmState) else self.arm.state()
        time.sleep(self.config.settle_s)
        return self.arm.state()

    def _sphere_press(self, point_ee: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Press the end-effector point ``point_ee`` onto the sphere (``press_depth_m`` beyond first contact).

        Returns the module normal forces (36,) and where the contact point actually was in the end-effector
        frame, from the measured pose (the arm may trail its setpoint a little).
        """
        c = self.config
        top, R = np.asarray(self.sphere.top_base, dtype=float), self.press_rotation
        self.arm.move_to(_pose_for(point_ee, top + [0.0, 0.0, c.clearance_m], R), c.speed)
        target = _pose_for(point_ee, top - [0.0, 0.0, c.press_depth_m], R)
        setpoint = target.copy()
        self.arm.move_to(setpoint, c.speed)
        state = self._settle()
        for _ in range(c.depth_corrections):
            # Hold the measured depth, not the setpoint's: a neighbour touching the sphere too would
            # otherwise lift the compliant arm more on one side of the balance than on the other.
            setpoint[2, 3] -= state.T_base_ee[2, 3] - target[2, 3]
            self.arm.move_to(setpoint, c.speed)
            state = self._settle()
        forces = self.read_forces()
        measured_ee = transform_points(np.linalg.inv(state.T_base_ee), top[None, :])[0]
        self.arm.move_to(_pose_for(point_ee, top + [0.0, 0.0, c.clearance_m], R), c.speed)
        self.presses += 1
        return normal_force(forces), measured_ee

    def balance_module(self, module: int, estimate_ee: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mirror-balance one module's centre in the skin plane; returns (position in the EE frame, last imbalance).

        The offsets run along base x and y, which lie in the levelled skin's plane (offsets along a tilted
        axis would also change the press depth and break the symmetry). With the contact measured at
        ``u+`` and ``u-`` along the axis (nominally ``+- d``), forces ``f+`` and ``f-``, the centre moves to
        ``(u+ + u-)/2 + (f+ - f-)/(f+ + f-) * (u+ - u-)/2``.
        """
        c = self.config
        estimate = np.asarray(estimate_ee, dtype=float).copy()
        imbalance = np.zeros(2)
        top, R = np.asarray(self.sphere.top_base, dtype=float), self.press_rotation
        self.arm.move_to(_pose_for(estimate, top + [0.0, 0.0, c.clearance_m + 0.005], R), c.transit_speed)
        for _ in range(c.iterations):
            for axis in (0, 1):
                direction = R.T @ np.eye(3)[axis]  # base x or y, in the end-effector frame
                forces_plus, q_plus = self._sphere_press(estimate + c.probe_offset_m * direction)
                forces_minus, q_minus = self._sphere_press(estimate - c.probe_offset_m * direction)
                f_plus, f_minus = forces_plus[module], forces_minus[module]
                total = f_plus + f_minus
                if total < c.min_balance_force_n:
                    raise InsufficientDataError(
                        f"module {module}: the sphere was not felt on either side ({total:.3f} N); "
                        "check the sphere position and the module heights"
                    )
                imbalance[axis] = (f_plus - f_minus) / total
                u_plus, u_minus = (q_plus - estimate) @ direction, (q_minus - estimate) @ direction
                middle = 0.5 * (u_plus + u_minus)
                step = middle + imbalance[axis] * 0.5 * (u_plus - u_minus)
                estimate = estimate + direction * step
        self.arm.move_to(_pose_for(estimate, top + [0.0, 0.0, c.clearance_m + 0.005], R), c.transit_speed)
        return estimate, imbalance

    # -------------------------------------------------------------------------------------------------------

    def run(self, base: SkinCalibration, modules: list[int] | None = None) -> GeometryResult:
        """Plate, then sphere, then the plate fit again with the refined centres; returns the new calibration."""
        c = self.config
        with held_impedance(self.arm, c.stiffness):
            positions = base.module_positions_ee.copy()
            # Pass 1 tool-down; the modules of a tilted skin's high corner may barely touch before the force
            # limit, so pass 2 repeats the descent with the skin levelled by the plane of pass 1's modules.
            poses, forces = self.plate_descent(positions)
            positions[:, 2], fitted, _ = fit_plate_heights(poses, forces, self.plate, positions, c)
            if fitted.sum() < 3:
                raise InsufficientDataError(f"only {int(fitted.sum())} modules felt the plate; check the plate height")
            self.press_rotation = levelling_rotation(fit_plane_normal(positions[fitted], base.T_ee_skin[:3, 2]))
            poses_2, forces_2 = self.plate_descent(positions, self.press_rotation)
            poses, forces = np.concatenate([poses, poses_2]), np.concatenate([forces, forces_2])
            positions[:, 2], fitted, _ = fit_plate_heights(poses, forces, self.plate, positions, c)
            self.press_rotation = levelling_rotation(fit_plane_normal(positions[fitted], base.T_ee_skin[:3, 2]))
            imbalance = np.zeros((N_MODULES, 2))
            for module in modules if modules is not None else range(N_MODULES):
                positions[module], imbalance[module] = self.balance_module(module, positions[module])
            positions[:, 2], fitted, plate_residual = fit_plate_heights(poses, forces, self.plate, positions, c)
            if not fitted.all():
                raise InsufficientDataError(f"modules {np.flatnonzero(~fitted).tolist()} did not feel the plate enough for a fit")
        nominal_skin = base.grid.module_positions()
        T_ee_skin = fit_mounting(nominal_skin, positions)
        normal = fit_plane_normal(positions, T_ee_skin[:3, 2])
        deviation = positions - transform_points(T_ee_skin, nominal_skin)
        details = {
            "sphere": {"top_base": list(self.sphere.top_base), "radius_m": self.sphere.radius_m},
            "plate": {"height_m": self.plate.height_m, "centre_xy": list(self.plate.centre_xy)},
            "presses": self.presses,
            "plate_steps": int(poses.shape[0]),
            "plate_fit_residual_max": float(np.nanmax(plate_residual)) if np.isfinite(plate_residual).any() else None,
            "balance_imbalance_max": float(np.abs(imbalance).max()),
            "deviation_from_rigid_grid_rms_m": float(np.sqrt(np.mean(np.sum(deviation**2, axis=1)))),
            "shift_from_previous_rms_m": float(np.sqrt(np.mean(np.sum((positions - base.module_positions_ee) ** 2, axis=1)))),
            "config": {k: v for k, v in c.__dict__.items() if k != "stiffness"},
        }
        record = ProcedureRecord(utc_now(), "plate-and-sphere", details)
        normals = np.tile(normal, (N_MODULES, 1))
        calibration = base.with_geometry(T_ee_skin, positions, normals, record)
        return GeometryResult(calibration, positions, T_ee_skin, normal, imbalance, self.presses, details)


def calibrate_geometry(
    arm: Arm,
    skin: Skin,
    base: SkinCalibration,
    sphere: SphereReference,
    plate: PlateReference,
    config: GeometryConfig | None = None,
    modules: list[int] | None = None,
    frames_per_reading: int = 8,
) -> GeometryResult:
    """Run the geometric calibration with a connected arm and skin; ``base`` must have force models.

    Raises
    ------
    SerialMismatchError
        ``base`` is for another skin than the connected one.
    NotCalibratedError
        ``base`` has no force models (the procedure measures module forces).
    """

    serial = skin.identify().serial_number
    if serial != base.serial_number:
        raise SerialMismatchError(f"calibration is for skin {base.serial_number!r}, the connected skin is {serial!r}")
    if not base.has_force:
        raise NotCalibratedError(
            f"skin {serial}: the geometric calibration needs force models (run `vtac calibrate force` first)"
        )
    reader = SkinForceReader(CalibratedSkin(skin, base), n_frames=frames_per_reading)
    return GeometryProcedure(arm, reader, sphere, plate, config).run(base, modules)
