"""Elastic pads of the skin's modules against the simulated world: compression -> force.

Every module carries a silicone pad whose outer surface is the sensing surface
(the module centre of the skin frame, ``z = 0``); the pad extends ``thickness``
back into the skin. A pad touches the world when the world's top surface under
it rises above the pad's outer surface. The same functions serve the simulated
arm (which feels the sum of the module forces) and, through
:meth:`drivers.sim.arm.SimArm.module_forces`, the simulated skin, so both see one
physics.

Model
-----
Compression (m) of a footprint sample at base point ``p`` over a surface of
height ``h`` and upward unit normal ``n``: ``delta = (h(p_xy) - p_z) * n_z``, the
penetration of the pad point below the local tangent plane.

Normal force (N), per sample, averaged over the footprint samples of a module
(Hunt & Crossley 1975 contact with a Hertz-like elastic term)::

    F = k_h * delta**1.5 * (1 + alpha * d(delta)/dt) + k_b * max(delta - beta * thickness, 0)

``k_h * delta**1.5`` is the Hertz law of a rounded pad on a flat surface
(``4/3 E* sqrt(R)``: E* ~ 1.3 MPa silicone, R ~ 4 mm gives ~1.1e5 N/m^1.5);
the second term is the pad bottoming out on its rigid backing (stiffening beyond
``beta * thickness``); ``alpha`` is the Hunt-Crossley damping of the viscoelastic
silicone (no force jump at first touch, no sticking on release). The force is
clipped to ``[0, max_force]`` (the pad never pulls; the cap keeps a numerically
absurd penetration from producing an absurd force). It acts along the surface
normal, on the skin.

Shear (optional): each module in contact is tied to an anchor point on the surface
by a tangential spring ``k_t`` (the pad's shear stiffness); when the spring force
exceeds ``mu * F_normal`` the pad slides (Coulomb) and the anchor follows. Shear is
resolved in the base xy plane.

Not modelled: coupling between neighbouring pads through the skin's cover,
hysteresis and creep of the silicone beyond Hunt-Crossley damping, temperature,
surfaces that face sideways (contact is a height field seen from above: valid
while the skin's normal is within ~45 degrees of base -z), and adhesion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.errors import ConfigError


@dataclass(frozen=True)
class PadParams:
    """Mechanical parameters of one module's pad (SI units)."""

    thickness: float = 0.0035  # m, silicone layer
    width: float = 0.004  # m, side of the square footprint sampled for contact
    hertz_stiffness: float = 1.1e5  # N / m^1.5
    bottom_out_fraction: float = 0.75  # of thickness, where the backing starts to carry load
    backing_stiffness: float = 2.0e4  # N/m, added stiffness beyond bottom-out
    damping: float = 30.0  # s/m, Hunt-Crossley alpha
    friction_coefficient: float = 0.8  # silicone on hard plastic / metal
    shear_stiffness: float = 1000.0  # N/m per pad (G A / h, G ~ 0.3 MPa, 4 x 4 mm, 3.5 mm thick)
    max_force: float = 100.0  # N per module
    footprint_samples: int = 5  # 1 (centre), 5 (centre and corners) or 9 (3 x 3 grid)
    shear: bool = True

    def __post_init__(self) -> None:
        if self.footprint_samples not in (1, 5, 9):
            raise ConfigError("footprint_samples must be 1, 5 or 9")
        if min(self.thickness, self.hertz_stiffness, self.max_force) <= 0 or self.width < 0:
            raise ConfigError("pad thickness, stiffness and force cap must be positive")


def footprint_offsets(params: PadParams) -> np.ndarray:
    """Sample points of a pad's footprint relative to its module centre, ``(K, 2)`` metres (skin x, y)."""
    half = params.width / 2
    if params.footprint_samples == 1 or half == 0:
        return np.zeros((1, 2))
    if params.footprint_samples == 5:
        return np.array([[0.0, 0.0], [-half, -half], [half, -half], [-half, half], [half, half]])
    g = np.array([-half, 0.0, half])
    gx, gy = np.meshgrid(g, g)
    return np.column_stack([gx.ravel(), gy.ravel()])


def compression(surface_height: np.ndarray, surface_normal_z: np.ndarray, pad_z: np.ndarray) -> np.ndarray:
    """Signed penetration (m) of pad points below the local tangent plane (> 0 means compressed)."""
    return (surface_height - pad_z) * surface_normal_z


def normal_force(delta: np.ndarray, delta_rate: np.ndarray | float, params: PadParams) -> np.ndarray:
    """Normal pad force (N) for compressions ``delta`` (m) and their rates (m/s); see the module docstring."""
    d = np.maximum(delta, 0.0)
    elastic = params.hertz_stiffness * d * np.sqrt(d)
    force = elastic * (1.0 + params.damping * delta_rate)
    force = force + params.backing_stiffness * np.maximum(d - params.bottom_out_fraction * params.thickness, 0.0)
    return np.clip(force, 0.0, params.max_force)


def inverse_static_force(force: float, params: PadParams) -> float:
    """Compression (m) at which one pad carries ``force`` (N) at rest (for predictions and tests)."""
    from scipy.optimize import brentq

    if force <= 0:
        return 0.0
    if force >= params.max_force:
        raise ConfigError("force at or above the pad's cap has no unique compression")
    return float(brentq(lambda d: float(normal_force(np.array(d), 0.0, params)) - force, 0.0, 10 * params.thickness))


def _coulomb_slip(
    spring: np.ndarray, anchor: np.ndarray, point_xy: np.ndarray, force_normal: np.ndarray, params: PadParams
) -> None:
    """Coulomb: cap the spring forces ``(M, 2)`` N at ``mu`` x the normal force, in place; the anchors
    of the pads that slip are dragged along (in place) so that their springs carry just the cap."""
    magnitude = np.hypot(spring[:, 0], spring[:, 1])
    limit = params.friction_coefficient * force_normal
    slipping = magnitude > limit
    if slipping.any():
        scale = limit[slipping] / magnitude[slipping]
        spring[slipping] *= scale[:, None]
        anchor[slipping] = point_xy[slipping] + spring[slipping] / params.shear_stiffness


def shear_step(
    anchor_xy: np.ndarray, point_xy: np.ndarray, force_normal: np.ndarray, params: PadParams
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the stick-slip shear model.

    Parameters
    ----------
    anchor_xy : (M, 2)
        Surface point each pad is tied to (NaN when the pad was not in contact).
    point_xy : (M, 2)
        Current pad centres (m, base xy).
    force_normal : (M,)
        Normal force magnitude (N); zero means no contact.

    Returns
    -------
    shear_xy : (M, 2) tangential force on the pads (N), new_anchor_xy : (M, 2).
    """
    contact = force_normal > 0.0
    all_in_contact = bool(contact.all())
    anchor = anchor_xy.copy()
    fresh = np.isnan(anchor[:, 0])
    if fresh.any():  # pads that just touched stick where they are
        fresh &= contact
        anchor[fresh] = point_xy[fresh]
    spring = np.subtract(anchor, point_xy)
    spring *= params.shear_stiffness
    _coulomb_slip(spring, anchor, point_xy, force_normal, params)
    if not all_in_contact:
        anchor[~contact] = np.nan
        spring[~contact] = 0.0
    return spring, anchor


def skew_matrices(r: np.ndarray) -> np.ndarray:
    """``(M, 3, 3)`` cross-product matrices: ``skew(r) @ f == cross(r, f)``."""
    z = np.zeros(len(r))
    x, y, w = r[:, 0], r[:, 1], r[:, 2]
    rows = [np.column_stack([z, -w, y]), np.column_stack([w, z, -x]), np.column_stack([-y, x, z])]
    return np.stack(rows, axis=1)


def wrench_matrix(lever_arms: np.ndarray) -> np.ndarray:
    """``(6, 3M)`` map from stacked point forces to the resultant force and moment about the origin of the arms."""
    m = len(lever_arms)
    G = np.zeros((6, 3 * m))
    G[0:3] = np.tile(np.eye(3), m)
    G[3:6] = np.concatenate(list(skew_matrices(lever_arms)), axis=1)
    return G


@dataclass(frozen=True)
class PadContactState:
    """Pad forces at one instant."""

    forces_base: np.ndarray  # (36, 3) N, on the skin, base frame
    forces_skin: np.ndarray  # (36, 3) N, on the skin, skin frame
    compression: np.ndarray  # (36,) m, mean over each footprint
    wrench_skin_origin: np.ndarray  # (6,) N, N m: resultant about the skin origin, base frame


class PadArray:
    """All pads of one skin against one world, with a cache for fast repeated evaluation.

    The surface under every footprint sample is looked up once per lateral pose
    and reused while the skin only moves along base z (a press); the lookup is
    refreshed when the skin moves sideways by more than ``lateral_tolerance`` or
    turns by more than ``rotation_tolerance``. Shear anchors persist between calls
    (call :meth:`reset` after teleporting).
    """

    def __init__(
        self,
        world,  # drivers.sim.world.World
        module_positions: np.ndarray,
        params: PadParams | None = None,
        lateral_tolerance: float = 5e-5,
        rotation_tolerance: float = 1e-4,
        moment_reference: np.ndarray | None = None,
    ) -> None:
        module_positions = np.asarray(module_positions, dtype=np.float64)
        if module_positions.ndim != 2 or module_positions.shape[1] != 3:
            raise ConfigError(f"module positions must be (M, 3), got {module_positions.shape}")
        self.world = world
        self.params = params or PadParams()
        self.module_positions = module_positions
        self.n_modules = len(module_positions)
        # Point (skin frame) about which the wrench's moment is taken; default the skin origin.
        self.moment_reference = np.zeros(3) if moment_reference is None else np.asarray(moment_reference, dtype=np.float64)
        self.lateral_tolerance = lateral_tolerance
        self.rotation_tolerance = rotation_tolerance
        offsets = footprint_offsets(self.params)
        self._n_samples = len(offsets)
        # Sample points in the skin frame, (M * K, 3), module-major.
        samples = module_positions[:, None, :].repeat(self._n_samples, axis=1)
        samples[:, :, :2] += offsets[None, :, :]
        self._samples_skin = samples.reshape(-1, 3)
        self._cache_key: tuple[float, float, np.ndarray] | None = None
        self._rotation_key: int | None = None
        self._anchor = np.full((self.n_modules, 2), np.nan)
        self._zero = np.zeros((self.n_modules, 3))
        self._zero.setflags(write=False)
        self._zero_wrench = np.zeros(6)
        self._zero_wrench.setflags(write=False)
        self._anchor_set = False
        self._contact: bytes | None = None  # which pads were in contact at the last full shear step
        self._idle: np.ndarray | None = None  # the others (None: every pad in contact)
        self._shift = np.zeros(2)
        self._buffer_centres = np.zeros((self.n_modules, 2))
        self._buffer_spring = np.zeros((self.n_modules, 2))
        self._free_key: int | None = None
        self._lowest_sample = 0.0
        # Sample forces (M K,), in units of the Hertz stiffness, -> module force vectors (3 M,) stacked over the
        # module normal forces (M,): one product per cycle gives both. Each sample adds k_h n / K to its
        # module's force and k_h / K to its normal force; the n entries change with the surface (_refresh).
        n_points = self.n_modules * self._n_samples
        columns = np.arange(n_points)
        module = columns // self._n_samples
        self._force_map = np.zeros((4 * self.n_modules, n_points))
        self._force_map[3 * self.n_modules + module, columns] = self.params.hertz_stiffness / self._n_samples
        self._normal_entries = ((3 * module[:, None] + np.arange(3)).ravel(), np.repeat(columns, 3))
        self._buffer_delta = np.empty(n_points)
        self._buffer_force = np.empty(n_points)
        self._buffer_damping = np.empty(n_points)

    def reset(self) -> None:
        """Forget the surface cache and the shear anchors."""
        self._cache_key = None
        self._anchor = np.full((self.n_modules, 2), np.nan)
        self._anchor_set = False
        self._contact = None

    def _refresh(self, T_base_skin: np.ndarray) -> None:
        R, t = T_base_skin[:3, :3], T_base_skin[:3, 3]
        points = self._samples_skin @ R.T + t
        height, normal = self.world.surface_at(points[:, :2])
        facing_down = -R[2, 2]  # skin +z against base -z
        nz = normal[:, 2]
        if facing_down < 0.3:  # height-field contact is meaningless for a skin facing sideways or up
            nz = np.zeros_like(nz)
        self._z0 = float(t[2])
        self._a = compression(height, nz, points[:, 2])  # at the cached pose
        self._nz = nz
        self._nz_bound = float(np.abs(nz).max())
        self._force_map[self._normal_entries] = (normal * (self.params.hertz_stiffness / self._n_samples)).ravel()
        self._centres_xy0 = (self.module_positions @ R.T + t)[:, :2]
        self._G = wrench_matrix((self.module_positions - self.moment_reference) @ R.T)
        self._GW: np.ndarray | None = None  # without shear, the wrench straight from the sample forces (on first use)
        self._R = R.copy()
        self._cache_key = (float(t[0]), float(t[1]), R.copy())

    def _cache_valid(self, T_base_skin: np.ndarray, rotation_key: int | None) -> bool:
        key = self._cache_key
        if key is None:
            return False
        if abs(T_base_skin[0, 3] - key[0]) > self.lateral_tolerance or abs(T_base_skin[1, 3] - key[1]) > self.lateral_tolerance:
            return False
        if rotation_key is not None and rotation_key == self._rotation_key:
            return True
        return float(np.abs(T_base_skin[:3, :3] - key[2]).max()) <= self.rotation_tolerance

    def _lowest(self, T_base_skin: np.ndarray, rotation_key: int | None) -> float:
        """Height (m) of the lowest footprint sample above the skin origin (negative: below), at this orientation."""
        if rotation_key is None or rotation_key != self._free_key:
            self._lowest_sample = float((self._samples_skin @ T_base_skin[2, :3]).min())
            self._free_key = rotation_key
        return self._lowest_sample

    def clear_of_world(self, skin_z: np.ndarray, T_base_skin: np.ndarray, rotation_key: int | None = None) -> np.ndarray:
        """Which of the skin-origin heights ``skin_z`` (m, base z) keep every pad off the world, at this orientation.

        Exactly where :meth:`evaluate` returns no force without looking the surface up. All
        False while pads hold shear anchors: their release is for :meth:`evaluate` to see.
        """
        skin_z = np.asarray(skin_z, dtype=np.float64)
        if self._anchor_set:
            return np.zeros(skin_z.shape, dtype=bool)
        return skin_z + self._lowest(T_base_skin, rotation_key) > self.world.top_height()

    def evaluate(
        self, T_base_skin: np.ndarray, velocity: np.ndarray | None = None, rotation_key: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pad forces ``(M, 3)`` (N, base frame, on the skin) and their wrench ``(6,)`` (base frame).

        The moment is taken about ``moment_reference``. ``velocity`` is the skin's
        linear velocity (m/s, base frame), for damping. ``rotation_key`` lets a
        caller that knows the rotation has not changed since the last call (same key)
        skip comparing rotation matrices.
        """
        # Free space: every footprint sample above the world's highest surface, so no pad can be compressed
        # (the result below would be zero too). Skipping the surface lookup makes travel between vertices cheap.
        if not self._anchor_set and float(T_base_skin[2, 3]) + self._lowest(T_base_skin, rotation_key) > self.world.top_height():
            return self._zero, self._zero_wrench
        if not self._cache_valid(T_base_skin, rotation_key):
            self._refresh(T_base_skin)
            self._rotation_key = rotation_key
        p = self.params
        dz = float(T_base_skin[2, 3]) - self._z0
        # Compression of every footprint sample: a - dz * n_z (the same law as compression()).
        delta = np.multiply(self._nz, dz, out=self._buffer_delta)
        np.subtract(self._a, delta, out=delta)
        deepest = float(delta.max())
        if not deepest > 0.0:
            if self._anchor_set:
                self._anchor[:] = np.nan
                self._anchor_set = False
                self._contact = None
            return self._zero, self._zero_wrench
        # normal_force() in units of the Hertz stiffness (the force map carries it), with the fewest array
        # operations: this runs at every simulated cycle in contact.
        np.maximum(delta, 0.0, out=delta)
        f = np.sqrt(delta, out=self._buffer_force)
        f *= delta
        vz = 0.0 if velocity is None else float(velocity[2])
        factor_bound, receding = 1.0, False
        if vz != 0.0 and p.damping != 0.0:
            # Hunt-Crossley: d(delta)/dt = -v_z n_z, so the factor is 1 - alpha v_z n_z.
            damping = np.multiply(self._nz, -p.damping * vz, out=self._buffer_damping)
            damping += 1.0
            f *= damping
            swing = p.damping * abs(vz) * self._nz_bound
            factor_bound, receding = 1.0 + swing, swing > 1.0
        bottom = p.bottom_out_fraction * p.thickness
        backing = 0.0
        if deepest > bottom:
            f += (p.backing_stiffness / p.hertz_stiffness) * np.maximum(delta - bottom, 0.0)
            backing = p.backing_stiffness * (deepest - bottom)
        # The clip of normal_force(), where it can bite: the cap beyond a bound on the largest sample force,
        # the floor (f < 0) only while a pad recedes faster than 1 / alpha.
        if p.hertz_stiffness * deepest * math.sqrt(deepest) * factor_bound + backing > p.max_force:
            np.minimum(f, p.max_force / p.hertz_stiffness, out=f)
        if receding:
            np.maximum(f, 0.0, out=f)
        mapped = self._force_map @ f
        forces = mapped[: 3 * self.n_modules].reshape(self.n_modules, 3)
        if not p.shear:
            if self._GW is None:
                self._GW = self._G @ self._force_map[: 3 * self.n_modules]
            return forces, self._GW @ f
        key = self._cache_key
        assert key is not None
        fn = mapped[3 * self.n_modules :]
        shift = self._shift
        shift[0] = float(T_base_skin[0, 3]) - key[0]
        shift[1] = float(T_base_skin[1, 3]) - key[1]
        centres = np.add(self._centres_xy0, shift, out=self._buffer_centres)
        forces[:, :2] += self._shear(centres, fn)
        return forces, self._G @ forces.ravel()

    def _shear(self, centres: np.ndarray, fn: np.ndarray) -> np.ndarray:
        """:func:`shear_step` on the pads' own anchors, in place; while the same pads as at the last full
        step are in contact (all of them anchored, the others idle), in the fewest array operations.
        Returns the shear forces (M, 2), N."""
        contact = fn > 0.0
        if self._contact is None or contact.tobytes() != self._contact:
            shear, self._anchor = shear_step(self._anchor, centres, fn, self.params)
            self._anchor_set = True
            self._contact = contact.tobytes()  # bytes: the cheapest equality test on 36 booleans
            self._idle = None if contact.all() else ~contact
            return shear
        idle = self._idle
        p = self.params
        spring = np.subtract(self._anchor, centres, out=self._buffer_spring)
        if idle is not None:
            spring[idle] = 0.0  # idle pads have no anchor (NaN): no shear
        spring *= p.shear_stiffness
        _coulomb_slip(spring, self._anchor, centres, fn, p)
        return spring

    def state(self, T_base_skin: np.ndarray, velocity: np.ndarray | None = None) -> PadContactState:
        """Full contact state (forces in both frames, compression) at a pose."""
        forces, wrench = self.evaluate(T_base_skin, velocity)
        dz = T_base_skin[2, 3] - self._z0
        delta = (self._a - dz * self._nz).reshape(self.n_modules, self._n_samples).mean(axis=1)
        return PadContactState(forces.copy(), forces @ T_base_skin[:3, :3], np.maximum(delta, 0.0), wrench)
