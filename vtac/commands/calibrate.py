"""``vtac calibrate``: skin force models, module positions and tare, written to a versioned calibration file."""

from __future__ import annotations

import argparse
import json

from vtac import argtypes

# Written out here so that building the parser imports no numerical library (a test checks them):
# the skin's 6 x 6 modules, a module's full-scale normal force (drivers.skin.optics.FULL_SCALE_NORMAL_N) and
# the fewest frames a tare takes (calibration.tare.TareConfig.min_frames).
N_MODULES = 36
FULL_SCALE_NORMAL_N = 10.0
MIN_TARE_FRAMES = 10
# A simulated module displaced by half the 8.33 mm pitch would overlap its neighbour.
MAX_MODULE_OFFSET_MM = 4.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="calibrate the skin (force, geometry, tare) and inspect calibrations", description=__doc__
    )
    sub = parser.add_subparsers(dest="calibrate_command", metavar="STEP", required=True)
    _register_record(sub)
    _register_force(sub)
    _register_geometry(sub)
    _register_tare(sub)
    _register_table(sub)
    _register_camera(sub)
    _register_show(sub)


def _register_record(sub: argparse._SubParsersAction) -> None:
    record = sub.add_parser("record-force", help="record a force-calibration run on the simulated indenter rig")
    record.add_argument("-o", "--output", required=True, metavar="FILE", help="recording (.npz)")
    record.add_argument("--seed", type=argtypes.seed, default=0, help="simulated skin (optics and serial number)")
    record.add_argument("--trials", type=argtypes.positive_int, default=8, help="load trials per module")
    record.add_argument("--steps", type=argtypes.positive_int, default=10, help="load steps per trial")
    record.add_argument("--dead-modules", type=argtypes.integer(0, N_MODULES - 1), nargs="*", default=[], metavar="M",
                        help="modules with their emitters off")
    record.add_argument("--force", action="store_true", help="replace FILE if it exists")
    record.set_defaults(func=run_record_force)


def _register_force(sub: argparse._SubParsersAction) -> None:
    force = sub.add_parser("force", help="fit per-module force models from a recording")
    force.add_argument("--recording", required=True, metavar="FILE", help="force recording (.npz from record-force)")
    force.add_argument("--calibration", metavar="CAL", help="calibration to update (geometry kept); nominal if omitted")
    force.add_argument("-o", "--output", required=True, metavar="CAL", help="calibration file to write (.json)")
    force.add_argument("--table", action="store_true", help="print the per-module table")
    force.add_argument("--force", action="store_true",
                       help="replace CAL if it exists (updating --calibration in place needs none)")
    force.set_defaults(func=run_force)


def _register_geometry(sub: argparse._SubParsersAction) -> None:
    geometry = sub.add_parser("geometry", help="estimate module positions and mounting from plate and sphere presses")
    geometry.add_argument("--arm", default="sim", metavar="ARM", help="sim (default: carries a perturbed skin) or fri:HOST:PORT")
    geometry.add_argument("--skin", default="sim", metavar="SKIN", help="sim (default), serial:URL or can:INTERFACE:CHANNEL")
    geometry.add_argument(
        "--calibration", metavar="CAL", help="calibration with force models (simulated: fitted first if omitted)"
    )
    geometry.add_argument("--sphere", metavar="X,Y,Z,R", help="real devices: the sphere's top (base frame, m) and radius (m)")
    geometry.add_argument("--plate", metavar="H,X,Y", help="real devices: the plate's top height and a point over its middle (m)")
    geometry.add_argument("--seed", type=argtypes.seed, default=0, help="simulated skin (optics and serial number)")
    geometry.add_argument("--perturbation-seed", type=argtypes.seed, default=1, help="seed of the simulated skin's true geometry")
    geometry.add_argument(
        "--max-offset-mm", type=argtypes.number(0.0, MAX_MODULE_OFFSET_MM, unit="mm"), default=2.0,
        help="largest in-plane module displacement of the simulated skin"
    )
    geometry.add_argument("--iterations", type=argtypes.positive_int, default=3, help="mirror-balance iterations per module")
    geometry.add_argument("-o", "--output", required=True, metavar="CAL", help="calibration file to write (.json)")
    geometry.add_argument("--png", metavar="PATH", help="figure of nominal, calibrated (and simulated true) module positions")
    geometry.add_argument("--json", action="store_true", help="machine-readable summary")
    geometry.add_argument("--force", action="store_true",
                          help="replace CAL and --png if they exist (updating --calibration in place needs none)")
    geometry.set_defaults(func=run_geometry)


def _register_tare(sub: argparse._SubParsersAction) -> None:
    tare = sub.add_parser("tare", help="take a tare with the skin off contact")
    tare.add_argument(
        "--skin", default="sim", metavar="SKIN", help="sim (default, unloaded), serial:URL or can:INTERFACE:CHANNEL"
    )
    tare.add_argument("--arm", metavar="ARM", help="fri:HOST:PORT: also check the arm's measured wrench")
    tare.add_argument("--seed", type=argtypes.seed, default=0, help="simulated skin")
    tare.add_argument(
        "--load-n", type=argtypes.number(0.0, FULL_SCALE_NORMAL_N, unit="N"), default=0.0,
        help="simulated skin: a steady normal load on module 14 (N, up to its full scale), to see a rejection",
    )
    tare.add_argument("--calibration", metavar="CAL", help="calibration to update; nominal for the skin if omitted")
    tare.add_argument(
        "--frames", type=argtypes.integer(MIN_TARE_FRAMES), default=50,
        help=f"frames averaged (default 50, at least {MIN_TARE_FRAMES})",
    )
    tare.add_argument("-o", "--output", metavar="CAL", help="where to write (default: --calibration in place)")
    tare.add_argument("--force", action="store_true", help="replace CAL if it exists and is not --calibration")
    tare.set_defaults(func=run_tare)


def _register_table(sub: argparse._SubParsersAction) -> None:
    table = sub.add_parser(
        "table", help="touch the bare table at three or more points and fit its plane (a cell calibration)",
        description="Touch the bare table with the skin at each --at point (default: four corners around the "
        "exploration area), fit the table plane to where the modules met it, and write the cell calibration.",
    )
    table.add_argument("-o", "--output", required=True, metavar="CELL",
                       help="cell calibration file (.json); an existing one of this cell and skin is updated")
    table.add_argument("--arm", default="sim", metavar="ARM", help="sim (default: a bare simulated table) or fri:HOST:PORT")
    table.add_argument("--skin", default="sim", metavar="SKIN", help="sim (default), serial:URL or can:INTERFACE:CHANNEL")
    table.add_argument("--calibration", metavar="CAL", help="skin calibration (module positions, force models)")
    table.add_argument(
        "--at", nargs=2, type=argtypes.finite, action="append", metavar=("X", "Y"),
        help="a touch point (base frame, m), given three or more times; the table there must be clear",
    )
    table.add_argument(
        "--expected-height", type=argtypes.finite, default=0.0, metavar="M",
        help="roughly where the table top is (base z, m): touches search within 20 mm of it (default 0)",
    )
    table.add_argument("--seed", type=argtypes.seed, default=0, help="simulated skin and arm")
    table.add_argument(
        "--sim-table-height", type=argtypes.number(-0.01, 0.1, unit="m"), default=0.0, metavar="M",
        help="simulated cell: the true table height (m), unknown to the procedure",
    )
    table.add_argument("--sim-exact", action="store_true",
                        help="simulated cell: exact devices (no imperfections: the skin on its nominal geometry and optics, "
                             "the arm's measurements exact); default those of [sim] (docs/simulated-cell.md)")
    table.add_argument("--json", action="store_true", help="machine-readable summary")
    table.add_argument("--force", action="store_true", help="replace CELL even if it is of another cell or skin")
    table.set_defaults(func=run_table)


def _register_camera(sub: argparse._SubParsersAction) -> None:
    camera = sub.add_parser(
        "camera", help="find the depth camera's pose: a ball seen by the camera and touched by the skin",
        description="Put a ball at three to six places; at each the camera sees it and the skin touches it, and the "
        "rigid transform between the two sets of centres is the camera's pose in the base frame (a cell calibration).",
    )
    camera.add_argument("-o", "--output", required=True, metavar="CELL",
                        help="cell calibration file (.json); an existing one of this cell and skin is updated")
    camera.add_argument("--arm", default="sim", metavar="ARM", help="sim (default)")
    camera.add_argument("--skin", default="sim", metavar="SKIN", help="sim (default)")
    camera.add_argument("--calibration", metavar="CAL", help="skin calibration (module positions, force models)")
    camera.add_argument("--places", type=argtypes.integer(3, 6), default=6, help="ball places (3 to 6, default 6)")
    camera.add_argument("--ball-radius", type=argtypes.number(0.01, 0.1, unit="m"), default=0.04, metavar="M",
                        help="the ball's radius (m, default 0.04)")
    camera.add_argument("--seed", type=argtypes.seed, default=0, help="simulated skin, arm and camera noise")
    # exploration.config.SimConfig's defaults, written out so that building the parser imports nothing more.
    camera.add_argument("--sim-camera-error-mm", type=argtypes.number(0.0, 50.0, unit="mm"), default=10.0, metavar="MM",
                        help="simulated cell: how far the camera is off its nominal mounting (default 10 mm, as sessions')")
    camera.add_argument("--sim-camera-error-deg", type=argtypes.number(0.0, 5.0, unit="deg"), default=1.0, metavar="DEG",
                        help="simulated cell: how far it is turned off its nominal mounting (default 1 degree, as sessions')")
    camera.add_argument("--sim-exact", action="store_true",
                        help="simulated cell: exact devices (no imperfections: the skin on its nominal geometry and optics, "
                             "the arm's measurements exact); default those of [sim] (docs/simulated-cell.md)")
    camera.add_argument("--json", action="store_true", help="machine-readable summary")
    camera.add_argument("--force", action="store_true", help="replace CELL even if it is of another cell or skin")
    camera.set_defaults(func=run_camera)


def _register_show(sub: argparse._SubParsersAction) -> None:
    show = sub.add_parser("show", help="summarise a calibration file")
    show.add_argument("calibration", metavar="CAL")
    show.add_argument("--png", metavar="PATH", help="figure of module positions, nominal vs calibrated")
    show.add_argument("--json", action="store_true", help="print the file's parts as JSON (force models summarised)")
    show.add_argument("--force", action="store_true", help="replace --png if it exists")
    show.set_defaults(func=run_show)


def _replaces(args: argparse.Namespace, path: str) -> bool:
    """Whether ``path`` may be replaced: with --force, or when it is the --calibration being updated."""
    from outputs import same_file

    return bool(args.force) or same_file(path, getattr(args, "calibration", None))


def _check_outputs(args: argparse.Namespace, *paths: str | None) -> None:
    """Before any recording, fit or device motion: every output writable, none replaced unless :func:`_replaces`."""
    from outputs import check_output

    for path in paths:
        if path is not None:
            check_output(path, overwrite=_replaces(args, path))


def run_record_force(args: argparse.Namespace) -> int:
    from vtac.app.benches import record_force_on_simulated_rig

    _check_outputs(args, args.output)
    recording = record_force_on_simulated_rig(args.seed, args.trials, args.steps, tuple(args.dead_modules))
    path = recording.save(args.output, overwrite=args.force)
    print(f"{path}: {recording.n_frames} frames of skin {recording.serial_number}, {recording.procedure['trials']} load trials")
    return 0


def run_force(args: argparse.Namespace) -> int:
    from calibration.errors import InsufficientDataError
    from calibration.force import ForceRecording, fit_force_calibration, summarize_fit
    from calibration.model import SkinCalibration

    _check_outputs(args, args.output)
    recording = ForceRecording.load(args.recording)
    base = SkinCalibration.load(args.calibration, expected_serial=recording.serial_number) if args.calibration else None
    try:
        result = fit_force_calibration(recording, base)
    except InsufficientDataError as exc:  # nothing is written: say which recording could not be fitted
        raise InsufficientDataError(f"{args.recording}: {exc}") from exc
    path = result.calibration.save(args.output, overwrite=_replaces(args, args.output))
    if args.table:
        print(summarize_fit(result))
    details = result.calibration.records["force"].details
    heldout = details.get("mean_heldout_rmse_n", [float("nan")] * 3)
    print(
        f"{path}: skin {recording.serial_number}, {details['usable_modules']}/36 modules usable, "
        f"mean held-out RMSE Fx {heldout[0]:.4f} Fy {heldout[1]:.4f} Fz {heldout[2]:.4f} N; "
        f"dead {details['dead_modules']}, saturated {details['saturated_modules']}, failed {details['failed_modules']}"
    )
    return 0


def _floats(text: str | None, n: int, flag: str) -> tuple[float, ...]:
    from vtac.cli import UsageError

    try:
        values = tuple(float(v) for v in (text or "").split(","))
    except ValueError:
        values = ()
    if len(values) != n:
        raise UsageError(f"{flag} expects {n} comma-separated numbers (metres)")
    return values


def _real_devices(skin_spec: str, arm_spec: str | None):  # -> (skin, arm or None), not connected
    from drivers.arm.config import ArmConfig, make_arm
    from drivers.skin.config import SkinConfig, make_skin
    from exploration.devices import parse_arm, parse_skin
    from vtac.cli import UsageError

    skin_options, arm_options = parse_skin(skin_spec), parse_arm(arm_spec) if arm_spec else None
    if skin_options["type"] == "sim" or (arm_options is not None and arm_options["type"] == "sim"):
        raise UsageError("a simulated skin goes with the simulated arm (their physics is shared) and vice versa")
    return make_skin(SkinConfig(**skin_options)), (make_arm(ArmConfig(**arm_options)) if arm_options else None)


def _print_geometry(args: argparse.Namespace, summary: dict) -> None:
    if args.json:
        print(json.dumps(summary))
        return
    line = f"{summary['calibration']}: {summary['presses']} presses"
    if "error_after_rms_mm" in summary:
        line += (
            f" ({summary['simulated_time_s']:.0f} s simulated); module positions vs truth: "
            f"rms {summary['error_before_rms_mm']:.3f} mm nominal -> {summary['error_after_rms_mm']:.3f} mm calibrated "
            f"(max {summary['error_after_max_mm']:.3f} mm)"
        )
    else:
        line += f"; modules moved {summary['shift_rms_mm']:.3f} mm rms from the previous calibration"
    print(line)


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
    skin, arm = _real_devices(args.skin, args.arm)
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


def run_geometry(args: argparse.Namespace) -> int:
    from calibration.force import fit_force_calibration
    from calibration.geometry import GeometryConfig, PlateReference, SphereReference, calibrate_geometry
    from calibration.model import SkinCalibration
    from calibration.report import plot_module_positions
    from vtac.app.benches import calibrate_geometry_on_simulated_bench, perturbed_skin, record_force_on_simulated_rig

    config = GeometryConfig(iterations=args.iterations)
    _check_outputs(args, args.output, args.png)
    if args.skin != "sim" or args.arm != "sim":
        if not args.calibration:
            from vtac.cli import UsageError

            raise UsageError("real devices need --calibration with force models")
        x, y, z, radius = _floats(args.sphere, 4, "--sphere")
        height, px, py = _floats(args.plate, 3, "--plate")
        base = SkinCalibration.load(args.calibration)
        skin, arm = _real_devices(args.skin, args.arm)
        assert arm is not None
        with arm, skin:
            result = calibrate_geometry(
                arm, skin, base, SphereReference((x, y, z), radius), PlateReference(height, (px, py)), config
            )
        path = result.calibration.save(args.output, overwrite=_replaces(args, args.output))
        if args.png:
            plot_module_positions(result.calibration, args.png, overwrite=args.force)
        shift = result.details["shift_from_previous_rms_m"] * 1e3
        _print_geometry(
            args,
            {"calibration": str(path), "serial_number": base.serial_number, "presses": result.presses, "shift_rms_mm": shift},
        )
        return 0

    if args.calibration:
        base = SkinCalibration.load(args.calibration)
    else:
        base = fit_force_calibration(record_force_on_simulated_rig(args.seed)).calibration
    truth = perturbed_skin(args.perturbation_seed, max_offset_m=args.max_offset_mm * 1e-3)
    run = calibrate_geometry_on_simulated_bench(base, truth, skin_seed=args.seed, config=config)
    calibration = run.result.calibration  # type: ignore[attr-defined]
    path = calibration.save(args.output, overwrite=_replaces(args, args.output))
    if args.png:
        plot_module_positions(calibration, args.png, truth_ee=truth.module_positions_ee(), overwrite=args.force)
    summary = {
        "calibration": str(path),
        "serial_number": calibration.serial_number,
        "presses": run.result.presses,  # type: ignore[attr-defined]
        "error_before_rms_mm": run.error_before_rms_m * 1e3,
        "error_after_rms_mm": run.error_after_rms_m * 1e3,
        "error_after_max_mm": run.error_after_max_m * 1e3,
        "simulated_time_s": run.sim_time_s,
    }
    _print_geometry(args, summary)
    return 0


def run_tare(args: argparse.Namespace) -> int:
    import contextlib
    import sys

    import numpy as np

    from calibration.model import SkinCalibration, nominal_calibration
    from calibration.tare import TareConfig, tare_skin
    from vtac.app.benches import simulated_skin
    from vtac.cli import UsageError

    _check_outputs(args, args.output or args.calibration)
    if args.skin == "sim":
        if args.arm:
            raise UsageError("the simulated skin is tared on its own (no arm): drop --arm")
        load = np.zeros((36, 3))
        load[14, 2] = -args.load_n  # pressing: along -z of the skin frame
        opened, arm = simulated_skin(args.seed, lambda: load), None
    elif args.load_n:
        raise UsageError(f"--load-n loads the simulated skin only; {args.skin} carries whatever rests on it")
    else:
        opened, arm = _real_devices(args.skin, args.arm)
    with contextlib.ExitStack() as stack:
        skin = stack.enter_context(opened)  # a driver, or the simulated skin's context (which yields its driver)
        if arm is not None:
            stack.enter_context(arm)
        serial = skin.identify().serial_number
        calibration = (
            SkinCalibration.load(args.calibration, expected_serial=serial) if args.calibration else nominal_calibration(serial)
        )
        updated, result = tare_skin(skin, calibration, arm=arm, config=TareConfig(n_frames=args.frames))
    output = args.output or args.calibration
    where = f"{updated.save(output, overwrite=_replaces(args, output))}: " if output else ""
    print(f"{where}tare of skin {serial} from {result.n_frames} frames, count noise max {result.std.max():.1f} rms")
    if calibration.tare_counts is None:
        # Only a previous zero (and force models) shows a steady load: the count spread sees load changes only.
        print(f"vtac calibrate: note: {args.calibration or 'the nominal calibration'} has no previous zero, so a steady "
              "load on the skin could not be detected; tare again with a force calibration (vtac calibrate force)",
              file=sys.stderr)
    return 0


def run_show(args: argparse.Namespace) -> int:
    from calibration.model import SkinCalibration
    from calibration.report import plot_module_positions, summary_lines

    _check_outputs(args, args.png)
    calibration = SkinCalibration.load(args.calibration)
    if args.json:
        data = calibration.to_dict()
        data["force_models"] = (
            None
            if calibration.force_models is None
            else [
                {"kind": m["kind"], "dead": m["dead"], "saturated": m["saturated"], "stats": m["stats"]}
                for m in data["force_models"]
            ]
        )
        print(json.dumps(data))
    else:
        print("\n".join(summary_lines(calibration)))
    if args.png:
        print(f"figure: {plot_module_positions(calibration, args.png, overwrite=args.force)}")
    return 0
