"""Simulated PrimeSense RGB-D camera (Asus Xtion Pro Live / Kinect v1 depth) over the simulated world.

Each frame ray-casts the world (open3d ``RaycastingScene``) through every pixel of
a 640 x 480 pinhole camera (f = 570.3 px) and turns the true depth into what a
structured-light sensor reports:

- lateral jitter: each pixel samples the scene through a ray displaced by a
  Gaussian offset of ``lateral_sigma_px`` (the correlation window's lateral error;
  0.8 px is the angle-independent term of Nguyen et al. 2012's lateral figure);
- axial noise and quantisation, the disparity model of Khoshelham & Oude Elberink
  (2012): disparity ``d = f b / z`` (baseline b = 7.5 cm) gets Gaussian noise of
  ``disparity_sigma`` (0.5 raw units of 1/8 px) and is quantised to 1/8 px, so the
  depth step is ``z^2 / (8 f b)`` (1.4 mm at 0.7 m) and the depth noise grows with
  ``z^2``;
- invalid pixels (NaN): beyond ``[min_range, max_range]``, where the surface is seen
  at more than ``max_incidence`` from its normal (grazing), where the projector,
  7.5 cm beside the camera, cannot light the surface (shadows), and nothing hit.

Not modelled: the correlation window's smoothing across depth edges (flying pixels
are not produced), IR interference, specular and dark (IR-absorbing) surfaces,
lens distortion, rolling exposure, the RGB image, and temporal noise correlation.
"""

from __future__ import annotations

import math
import os
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from drivers.camera.base import CameraBase, CameraFrame, Intrinsics, depth_to_points
from drivers.camera.segmentation import SegmentationError, SegmentationParams, segment_object
from drivers.errors import ConfigError, DeviceNotConnected
from drivers.sim.catalog import builtin_object
from drivers.sim.objects import BUILTIN_OBJECTS, ObjectModel
from drivers.sim.world import World


@dataclass(frozen=True)
class PrimeSenseNoise:
    """Noise and validity model of a PrimeSense structured-light depth sensor (see the module docstring)."""

    baseline: float = 0.075  # m, projector to IR camera, along camera +x
    disparity_sigma: float = 0.5 / 8.0  # px (0.5 raw units of 1/8 px)
    disparity_step: float = 1.0 / 8.0  # px
    lateral_sigma_px: float = 0.8
    min_range: float = 0.45  # m
    max_range: float = 3.5  # m
    max_incidence: float = math.radians(80.0)  # rad between the ray and the surface normal
    projector_shadows: bool = True
    enabled: bool = True  # False: exact depth, only range and hits decide validity

    def depth_sigma(self, z: np.ndarray | float, focal_px: float) -> np.ndarray:
        """Predicted standard deviation (m) of measured depth at true depth ``z`` (m), quantisation included.

        Quantisation of a noisy disparity adds about ``step^2 / 12`` to its variance.
        """
        z = np.asarray(z, dtype=np.float64)
        sigma_d = math.sqrt(self.disparity_sigma**2 + self.disparity_step**2 / 12.0)
        return z * z * sigma_d / (focal_px * self.baseline)


def look_at(
    eye: np.ndarray, target: np.ndarray, roll: float = 0.0, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """Camera pose ``T_base_camera`` (optical frame: x right, y down, z forward) looking from ``eye`` at ``target``."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:  # looking straight down: pick base -y as the image's right
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    if roll:
        c, s = math.cos(roll), math.sin(roll)
        x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def perturbed_pose(T: np.ndarray, translation_m: float, rotation_deg: float, seed: int = 0) -> np.ndarray:
    """``T`` moved by ``translation_m`` along a random direction and turned by ``rotation_deg`` about a
    random axis through its origin (seeded): a camera mounted off its nominal pose."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = math.radians(rotation_deg)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rotation = np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K
    direction = rng.normal(size=3)
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = rotation @ out[:3, :3]
    out[:3, 3] += translation_m * direction / np.linalg.norm(direction)
    return out


def handheld_views(
    n_views: int,
    target: np.ndarray,
    seed: int | np.random.Generator = 0,
    distance: tuple[float, float] = (0.6, 1.0),
    elevation_deg: tuple[float, float] = (35.0, 75.0),
    aim_jitter: float = 0.02,
    roll_jitter_deg: float = 6.0,
) -> list[np.ndarray]:
    """Camera poses of a person walking around the table holding the camera.

    Azimuths go once around the object with random spacing, elevation and distance
    vary, the aim wanders by ``aim_jitter`` (m) around ``target`` and the camera is
    rolled a little.
    """
    if n_views <= 0:
        raise ConfigError("n_views must be positive")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    target = np.asarray(target, dtype=np.float64)
    start = rng.uniform(0, 2 * np.pi)
    azimuths = start + 2 * np.pi * (np.arange(n_views) + rng.uniform(-0.35, 0.35, n_views)) / n_views
    poses = []
    for azimuth in azimuths:
        elevation = math.radians(rng.uniform(*elevation_deg))
        r = rng.uniform(*distance)
        eye = target + r * np.array(
            [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
        )
        aim = target + rng.normal(0.0, aim_jitter, 3) * (1.0, 1.0, 0.3)
        poses.append(look_at(eye, aim, roll=math.radians(rng.normal(0.0, roll_jitter_deg))))
    return poses


class SimCamera(CameraBase):
    """A simulated depth camera; implements :class:`~drivers.camera.base.Camera`.

    The pose is set with :meth:`set_pose` (or passed to :meth:`render`); frames
    carry it. Deterministic for a seed.
    """

    def __init__(
        self, world: World, intrinsics: Intrinsics | None = None, noise: PrimeSenseNoise | None = None, seed: int = 0
    ) -> None:
        self.world = world
        self.intrinsics = intrinsics or Intrinsics()
        self.noise = noise or PrimeSenseNoise()
        self._rng = np.random.default_rng(seed)
        self._rays32 = self.intrinsics.pixel_rays().reshape(-1, 3).astype(np.float32)
        self._T_base_camera = look_at(np.array([0.55, -0.6, 0.6]), np.array([0.55, 0.0, 0.0]))
        self._sequence = 0
        self._connected = False
        self._lock = threading.Lock()

    def connect(self) -> None:
        self._connected = True

    def close(self) -> None:
        self._connected = False


    @property
    def pose(self) -> np.ndarray:
        """The camera's true pose ``T_base_camera`` (the simulator's; a cell knows it only by calibration)."""
        return self._T_base_camera.copy()

    def set_pose(self, T_base_camera: np.ndarray) -> None:
        T = np.asarray(T_base_camera, dtype=np.float64)
        if T.shape != (4, 4):
            raise ConfigError("camera pose must be 4x4")
        self._T_base_camera = T.copy()

    def capture(self) -> CameraFrame:
        if not self._connected:
            raise DeviceNotConnected("simulated camera is not connected")
        return self.render(self._T_base_camera)

    def render(self, T_base_camera: np.ndarray, rng: np.random.Generator | None = None) -> CameraFrame:
        """One frame from a pose (no connection needed): depth image and its camera-frame cloud."""
        rng = rng or self._rng
        depth = self.depth_image(T_base_camera, rng)
        with self._lock:
            self._sequence += 1
            sequence = self._sequence
        return CameraFrame(
            sequence=sequence,
            host_time_ns=time.monotonic_ns(),
            points=depth_to_points(depth, self.intrinsics),
            depth=depth,
            T_base_camera=np.asarray(T_base_camera, dtype=np.float64).copy(),
            source="sim",
        )

    def depth_image(self, T_base_camera: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Measured depth (m along the optical axis), ``(H, W)`` float32, NaN where the sensor reports nothing."""
        rng = rng or self._rng
        intr, noise = self.intrinsics, self.noise
        rays_cam = self._rays32  # z = 1 in the camera frame
        if noise.enabled and noise.lateral_sigma_px > 0:
            jitter = rng.standard_normal((len(rays_cam), 2), dtype=np.float32) * np.float32(noise.lateral_sigma_px)
            rays_cam = rays_cam.copy()
            rays_cam[:, 0] += jitter[:, 0] / np.float32(intr.fx)
            rays_cam[:, 1] += jitter[:, 1] / np.float32(intr.fy)
        inverse_length = 1.0 / np.sqrt(np.einsum("ij,ij->i", rays_cam, rays_cam))
        R = np.asarray(T_base_camera[:3, :3], dtype=np.float32)
        origin = np.asarray(T_base_camera[:3, 3], dtype=np.float32)
        rays = np.empty((len(rays_cam), 6), dtype=np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = (rays_cam @ R.T) * inverse_length[:, None]
        distance, normal, _ = self.world.cast_rays_f32(rays)
        z = (distance * inverse_length).astype(np.float64)  # depth along the optical axis (ray z component is 1 / length)
        with np.errstate(invalid="ignore"):
            valid = (z >= noise.min_range) & (z <= noise.max_range)
        if noise.enabled:
            cos_incidence = np.abs(np.einsum("ij,ij->i", normal, rays[:, 3:]))
            valid &= cos_incidence > math.cos(noise.max_incidence)
            if noise.projector_shadows:
                valid &= ~self._projector_shadow(z.reshape(intr.height, intr.width)).reshape(-1)
        z[~valid] = np.nan
        if noise.enabled:
            fb = intr.fx * noise.baseline
            disparity = fb / z[valid] + rng.normal(0.0, noise.disparity_sigma, int(valid.sum()))
            disparity = np.round(disparity / noise.disparity_step) * noise.disparity_step
            z[valid] = np.where(disparity > 0, fb / np.maximum(disparity, 1e-9), np.nan)
        return z.reshape(intr.height, intr.width).astype(np.float32)

    def _projector_shadow(self, z: np.ndarray) -> np.ndarray:
        """Pixels the projector cannot light, from the true depth image ``(H, W)`` (NaN: nothing hit).

        The projector sits ``baseline`` along camera +x with parallel axes, so camera
        rows are epipolar lines. Along the segment from a surface point to the
        projector the image column grows by one pixel per pixel of disparity, so
        the point at column u is in shadow iff some column u + k (k >= 1) holds a
        surface with disparity above d(u) + k: ``max_{j > u} (d(j) - j) > d(u) - u``,
        one reverse cumulative maximum per row.
        """
        fb = self.intrinsics.fx * self.noise.baseline
        with np.errstate(divide="ignore", invalid="ignore"):
            disparity = np.where(np.isfinite(z), fb / z, -np.inf)
        columns = np.arange(z.shape[1], dtype=np.float64)
        e = disparity - columns
        ahead = np.full_like(e, -np.inf)
        ahead[:, :-1] = np.maximum.accumulate(e[:, :0:-1], axis=1)[:, ::-1]  # max over j > u of d(j) - j
        return ahead > e + 0.25  # a quarter-pixel tolerance keeps surfaces from shadowing themselves


@dataclass(frozen=True)
class CapturedView:
    label: str
    index: int  # view number within the object, 0-based
    points: np.ndarray  # (N, 3) object cloud, in the requested frame
    T_base_camera: np.ndarray
    object_pose: tuple[float, float, float]  # x, y (m), yaw (rad) on the table
    # The table plane the segmentation removed, in the cloud's frame: unit normal toward the camera's side
    # (up) and offset, height above the table = points @ normal + offset (m).
    table_normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    table_offset: float = 0.0
    frame: str = "camera"

    @property
    def sensor_position(self) -> np.ndarray:
        """The camera's optical centre in the cloud's frame (m)."""
        return np.zeros(3) if self.frame == "camera" else self.T_base_camera[:3, 3].copy()


@dataclass(frozen=True)
class ViewRig:
    """Where the person holding the camera stands, and how noisy the depth is.

    The defaults are the handheld capture of :func:`handheld_views`. ``noise_scale``
    multiplies the PrimeSense disparity and lateral noise (1: the Xtion-like default).
    """

    distance: tuple[float, float] = (0.6, 1.0)  # m, camera to the object's centre
    elevation_deg: tuple[float, float] = (35.0, 75.0)  # above the table plane
    noise_scale: float = 1.0

    def __post_init__(self) -> None:
        low, high = self.distance
        e_low, e_high = self.elevation_deg
        if not (0.3 <= low <= high <= 3.0):
            raise ConfigError(f"camera distance range must lie in [0.3, 3.0] m with min <= max, got {self.distance}")
        if not (5.0 <= e_low <= e_high <= 90.0):
            raise ConfigError(f"camera elevation range must lie in [5, 90] degrees with min <= max, got {self.elevation_deg}")
        if not (math.isfinite(self.noise_scale) and 0.0 <= self.noise_scale <= 10.0):
            raise ConfigError(f"depth noise scale must be in [0, 10], got {self.noise_scale}")

    def noise(self) -> PrimeSenseNoise:
        base = PrimeSenseNoise()
        if self.noise_scale == 1.0:
            return base
        return replace(
            base,
            disparity_sigma=base.disparity_sigma * self.noise_scale,
            lateral_sigma_px=base.lateral_sigma_px * self.noise_scale,
            enabled=self.noise_scale > 0,
        )

    def segmentation(self) -> SegmentationParams:
        """Table removal for this sensor's noise: the margins that keep noisy table points out grow with it.

        The default margins are about 2.5 sigma of the Xtion-like depth noise; a noisier sensor needs
        them scaled, or at 1 m its table's noise survives the margin and is taken for a thin object.
        A thin object below the grown margin is then not seen from far, and the view is retaken from
        closer (:func:`capture_object_views`), as a person holding the camera would.
        """
        base = SegmentationParams()
        if self.noise_scale <= 1.0:
            return base
        return replace(
            base,
            plane_threshold=base.plane_threshold * self.noise_scale,
            above_margin=base.above_margin * self.noise_scale,
            above_margin_per_depth2=base.above_margin_per_depth2 * self.noise_scale,
        )


def object_placements(
    n_poses: int, rng: np.random.Generator, centre: tuple[float, float] = (0.55, 0.0)
) -> list[tuple[float, float, float]]:
    """Poses (x, y, yaw) of an object on the table for ``n_poses`` capture sessions: spread yaw, a few cm apart."""
    base_yaw = rng.uniform(0, 2 * np.pi)
    placements = []
    for k in range(n_poses):
        yaw = (base_yaw + k * np.pi / max(n_poses, 1) + rng.normal(0, 0.2)) % (2 * np.pi)
        placements.append((centre[0] + rng.uniform(-0.05, 0.05), centre[1] + rng.uniform(-0.05, 0.05), float(yaw)))
    return placements


def capture_object_views(
    label: str,
    n_views: int = 40,
    n_poses: int = 2,
    seed: int = 0,
    frame: str = "camera",
    noise: PrimeSenseNoise | None = None,
    segmentation: SegmentationParams | None = None,
    table_height: float = 0.0,
    model: ObjectModel | None = None,
    rig: ViewRig | None = None,
) -> Iterator[CapturedView]:
    """Views of one object as the seed captured them: ``n_views`` over ``n_poses`` placements.

    ``label`` names a built-in object, or labels ``model`` (e.g. a user's mesh from
    :func:`~drivers.sim.objects.load_object`) when one is given.

    Each view is rendered, the table plane removed and the object cluster kept
    (:func:`~drivers.camera.segmentation.segment_object`), in the camera frame or the
    base frame (``frame``). A view whose segmentation fails (a thin object lost in the
    depth noise far away) is retaken from closer and higher up, up to five times.
    """

    if frame not in ("camera", "base"):
        raise ConfigError("frame must be 'camera' or 'base'")
    if n_poses <= 0 or n_views < n_poses:
        raise ConfigError("need at least one pose and one view per pose")
    if model is None:
        model = builtin_object(label)
    rig = rig or ViewRig()
    if noise is None and rig.noise_scale != 1.0:
        noise = rig.noise()
    if segmentation is None:
        segmentation = rig.segmentation()
    # Seeds per object: built-ins by their number, other objects by a stable hash of their label.
    object_number = list(BUILTIN_OBJECTS).index(label) if label in BUILTIN_OBJECTS else 1000 + zlib.crc32(label.encode()) % 100000
    rng = np.random.default_rng([seed, object_number])
    placements = object_placements(n_poses, rng)
    per_pose = [n_views // n_poses + (1 if k < n_views % n_poses else 0) for k in range(n_poses)]
    index = 0
    for placement, count in zip(placements, per_pose, strict=True):
        world = World(table_height=table_height)
        world.add(model, placement[:2], placement[2])
        camera = SimCamera(world, noise=noise)
        low, high = world.objects[0].world_bounds()
        target = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, table_height + (high[2] - low[2]) / 2])
        poses = handheld_views(
            count, target, np.random.default_rng([seed, object_number, len(placements), index]),
            distance=rig.distance, elevation_deg=rig.elevation_deg,
        )
        for T_planned in poses:
            T = T_planned
            for attempt in range(6):
                view_rng = np.random.default_rng([seed, object_number, index, attempt])
                if attempt:  # retake: step closer and look more from above, as a person would for a thin object
                    closer = (0.5, max(0.55, 0.9 - 0.1 * attempt))
                    T = handheld_views(1, target, view_rng, distance=closer, elevation_deg=(55.0, 80.0))[0]
                try:
                    points, (normal, offset) = segment_object(camera.render(T, view_rng).points, segmentation, view_rng)
                    break
                except SegmentationError:
                    continue
            else:
                raise SegmentationError(f"{label}: no usable object cluster in view {index} after 6 attempts")
            normal = np.asarray(normal, dtype=np.float64)
            if frame == "base":
                points = points @ T[:3, :3].T + T[:3, 3]
                normal = T[:3, :3] @ normal
                offset = float(offset) - float(normal @ T[:3, 3])
            yield CapturedView(label, index, points, T, placement, normal, float(offset), frame)
            index += 1


def _capture_label(
    label: str, model: ObjectModel | None, n_views: int, n_poses: int, seed: int, frame: str, output: Path, write: Callable,
    rig: ViewRig | None = None,
) -> int:
    for view in capture_object_views(label, n_views, n_poses, seed, frame, model=model, rig=rig):
        write(output / _label_dir(label) / f"{view.index:03d}.pcd", view)
    return n_views


def _label_dir(label: str) -> str:
    """Dataset folder of a label: a set object ``set/name`` is stored under its name alone."""
    return label.rpartition("/")[2]


def capture_dataset(
    objects: dict[str, ObjectModel | None],
    output: str | os.PathLike[str],
    write: Callable[[Path, CapturedView], object],
    n_views: int = 40,
    n_poses: int = 2,
    seed: int = 0,
    frame: str = "camera",
    jobs: int = 1,
    on_progress: Callable[[str, int], None] | None = None,
    rig: ViewRig | None = None,
) -> int:
    """Capture ``objects`` (label -> model, None for a built-in) into ``output/<label>/NNN.pcd``.

    ``write(path, view)`` writes one view's cloud (a module-level function when
    ``jobs > 1``: it runs in worker processes). The views of an object depend only
    on the seed and its label, so the dataset is the same for any ``jobs``.
    ``on_progress(label, n)`` is told of ``n`` more views written (per view with
    one job, per object with several). ``jobs`` is capped to the number of objects.

    Returns the number of clouds written.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if jobs < 1:
        raise ConfigError("jobs must be at least 1")
    jobs = min(jobs, len(objects))  # one object per worker: more workers would only be forked to idle
    output = Path(output)
    total = 0
    if jobs <= 1:
        for label, model in objects.items():
            for view in capture_object_views(label, n_views, n_poses, seed, frame, model=model, rig=rig):
                write(output / _label_dir(label) / f"{view.index:03d}.pcd", view)
                total += 1
                if on_progress is not None:
                    on_progress(label, 1)
        return total
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {
            pool.submit(_capture_label, label, model, n_views, n_poses, seed, frame, output, write, rig): label
            for label, model in objects.items()
        }
        for future in as_completed(futures):
            count = future.result()
            total += count
            if on_progress is not None:
                on_progress(futures[future], count)
    return total
