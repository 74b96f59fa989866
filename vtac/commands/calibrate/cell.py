"""``vtac calibrate`` of the cell: the table plane and the depth camera's pose (a cell calibration file)."""

from __future__ import annotations

import argparse
import json

from vtac.commands.calibrate.common import real_devices


def _cell_file(args: argparse.Namespace):  # -> CellCalibration | None: the file -o updates, checked before any motion
    """The cell calibration ``-o`` names, to be updated (its other parts kept), or None for a new file.

    A file that is not a cell calibration is replaced only with --force.
    """
    from pathlib import Path

    from calibration.cell import CellCalibration
    from calibration.errors import CalibrationFormatError
    from outputs import check_output
    from vtac.cli import UsageError

    path = Path(args.output)
    check_output(path, overwrite=True)  # a regular file we may write, not a device or a symlink to one
    if not path.exists() or args.force:
        return None
    try:
        return CellCalibration.load(path)
    except CalibrationFormatError as exc:
        raise UsageError(f"{exc}; give --force to replace it") from None


def _cell_devices(args: argparse.Namespace, world, **sim_options):  # -> (Devices, cell name), connected
    from vtac.cli import UsageError

    if args.skin == "sim" and args.arm == "sim":
        from vtac.app.cell import session_imperfections, simulated_devices

        # The cell the sessions run on: the same skin (its seed) with the same imperfections as [sim]'s defaults.
        if not getattr(args, "sim_exact", False):
            sim_options.setdefault("imperfections", session_imperfections())
        devices = simulated_devices(world=world, seed=args.seed, skin_seed=args.seed, **sim_options)
        return devices, devices.cell
    skin, arm = real_devices(args.skin, args.arm)
    if arm is None:
        raise UsageError("real devices need --arm fri:HOST:PORT")
    from exploration.devices import Devices

    devices = Devices(arm=arm, skin=None, cell=args.arm)  # type: ignore[arg-type]
    try:
        arm.connect()
        devices._closers.append(arm.close)
        devices.connect_skin(skin)
    except BaseException:
        devices.close()
        raise
    return devices, args.arm


def _updated_cell(args: argparse.Namespace, previous, cell: str, serial: str):  # -> CellCalibration
    """The calibration to update: ``previous`` when it is this cell's and skin's (else refused, or replaced
    with --force), or a new one."""
    from calibration.cell import CellCalibration

    if previous is None:
        return CellCalibration(cell, serial)
    previous.require(cell, serial, str(args.output))
    return previous


def run_table(args: argparse.Namespace) -> int:
    import numpy as np

    from calibration.model import SkinCalibration
    from calibration.table import calibrate_table, default_touch_points
    from drivers.sim.world import World
    from vtac.cli import UsageError

    points = [(float(x), float(y)) for x, y in args.at] if args.at else default_touch_points()
    if len(points) < 3:
        raise UsageError(f"--at: a plane needs three or more touch points, got {len(points)}")
    previous = _cell_file(args)
    base = SkinCalibration.load(args.calibration) if args.calibration else None
    simulated = args.skin == "sim" and args.arm == "sim"
    # The simulated cell: the bare table, as a user clears it before calibrating; its height is the simulator's alone.
    devices, cell = _cell_devices(args, World(table_height=args.sim_table_height))
    with devices:
        serial = devices.skin.identify().serial_number
        calibration = _updated_cell(args, previous, cell, serial)
        result = calibrate_table(devices.arm, devices.skin, base, points, args.expected_height, frames_per_reading=8)
    path = calibration.with_table(result.plane).save(args.output, overwrite=True)
    plane = result.plane
    centre_height = float(plane.height_at(*np.mean(points, axis=0)))
    summary: dict[str, object] = {
        "cell_calibration": str(path),
        "cell": cell,
        "skin_serial": serial,
        "touches": len(result.touches),
        "points": int(len(plane.points)),
        "presses": result.presses,
        "height_at_centre_m": centre_height,
        "tilt_deg": plane.tilt_deg,
        "residual_rms_mm": plane.residual_rms_m * 1e3,
        "residual_max_mm": plane.residual_max_m * 1e3,
    }
    if simulated:  # scoring against the simulator's truth, which the procedure never read
        summary["height_error_mm"] = (centre_height - args.sim_table_height) * 1e3
    if args.json:
        print(json.dumps(summary))
    else:
        line = (
            f"{path}: table plane from {summary['touches']} touches ({summary['points']} module points, "
            f"{result.presses} steps): z = {centre_height * 1e3:.3f} mm at the centre, tilt {plane.tilt_deg:.4f} deg, "
            f"residuals rms {plane.residual_rms_m * 1e3:.4f} mm, max {plane.residual_max_m * 1e3:.4f} mm"
        )
        if simulated:
            line += f"; error vs the simulated table {(centre_height - args.sim_table_height) * 1e3:+.4f} mm"
        print(line)
    return 0


def run_camera(args: argparse.Namespace) -> int:
    import numpy as np

    from calibration.camera import CameraCalibration, CameraCalibrationConfig, default_ball_places, pose_difference
    from calibration.cell import CameraPose
    from calibration.model import SkinCalibration
    from calibration.sampling import SkinForceReader
    from drivers.camera.segmentation import segment_object
    from drivers.sim.objects import sphere_fixture
    from drivers.sim.world import World
    from exploration.contacts import module_positions_ee
    from vtac.cli import UsageError

    if args.skin != "sim" or args.arm != "sim":
        raise UsageError(
            "vtac calibrate camera runs on the simulated cell only: vtac has no live depth-camera driver yet "
            "(docs/calibration.md gives the procedure for a real cell)"
        )
    places = default_ball_places()[: args.places] if args.places <= 6 else None
    if places is None or len(places) < 3:
        raise UsageError("--places: the ball goes to 3 to 6 places")
    previous = _cell_file(args)
    base = SkinCalibration.load(args.calibration) if args.calibration else None
    world = World(table_height=0.0, raster_resolution=0.0002)  # a fine raster: the ball's curvature is the measurement
    # The arm in this process: the ball moves between places, and an arm process would keep the first world.
    devices, cell = _cell_devices(
        args, world, arm="inprocess", camera_error=(args.sim_camera_error_mm * 1e-3, args.sim_camera_error_deg)
    )
    ball = sphere_fixture(args.ball_radius)

    def place(k: int) -> None:  # the simulator moves the ball (on a real cell, a person)
        for placed in list(world.objects):
            world.remove(placed.name)
        world.add(ball, places[k], 0.0, name="ball")

    with devices:
        serial = devices.skin.identify().serial_number
        calibration = _updated_cell(args, previous, cell, serial)

        def ball_points() -> np.ndarray:
            points, _ = segment_object(devices.camera.capture().points, seed=args.seed)
            return points

        reader = SkinForceReader(devices.skin.using(base), n_frames=8)
        settle = getattr(devices.arm, "settle", None)
        procedure = CameraCalibration(
            devices.arm, reader, module_positions_ee(base), ball_points, devices.T_base_camera,
            CameraCalibrationConfig(ball_radius_m=args.ball_radius), settle if callable(settle) else None,
        )
        result = procedure.run(place, len(places))
        true_pose = devices.camera.pose  # scoring only: the simulator's truth
        assumed = devices.T_base_camera
    residuals = result.residuals_m
    camera = CameraPose(result.T_base_camera, float(np.sqrt(np.mean(residuals**2))), len(places))
    path = calibration.with_camera(camera).save(args.output, overwrite=True)
    error_mm, error_deg = pose_difference(result.T_base_camera, true_pose)
    before_mm, before_deg = pose_difference(assumed, true_pose)
    summary = {
        "cell_calibration": str(path), "cell": cell, "skin_serial": serial, "places": len(places),
        "presses": result.presses, "residual_rms_mm": camera.residual_rms_m * 1e3,
        "residual_max_mm": float(residuals.max()) * 1e3,
        "error_mm": error_mm * 1e3, "error_deg": error_deg, "nominal_error_mm": before_mm * 1e3, "nominal_error_deg": before_deg,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{path}: camera pose from the ball at {len(places)} places ({result.presses} steps): residuals rms "
            f"{summary['residual_rms_mm']:.3f} mm, max {summary['residual_max_mm']:.3f} mm; vs the simulated camera "
            f"{error_mm * 1e3:.2f} mm, {error_deg:.3f} deg (its nominal mounting: {before_mm * 1e3:.1f} mm, {before_deg:.2f} deg)"
        )
    return 0
