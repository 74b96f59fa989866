"""``vtac calibrate``: skin force models, module positions and tare, written to a versioned calibration file."""

from __future__ import annotations

import argparse

from vtac import argtypes
from vtac.commands.calibrate.cell import run_camera, run_table
from vtac.commands.calibrate.skin import run_force, run_geometry, run_record_force, run_show, run_tare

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


def _add_cell_devices(command: argparse.ArgumentParser, arm_help: str, skin_help: str) -> None:
    """The flags every cell calibration command starts with: the file it writes and the devices it uses."""
    command.add_argument("-o", "--output", required=True, metavar="CELL",
                         help="cell calibration file (.json); an existing one of this cell and skin is updated")
    command.add_argument("--arm", default="sim", metavar="ARM", help=arm_help)
    command.add_argument("--skin", default="sim", metavar="SKIN", help=skin_help)
    command.add_argument("--calibration", metavar="CAL", help="skin calibration (module positions, force models)")


def _add_cell_flags(command: argparse.ArgumentParser) -> None:
    """The flags every cell calibration command ends with."""
    command.add_argument("--sim-exact", action="store_true",
                         help="simulated cell: exact devices (no imperfections: the skin on its nominal geometry and optics, "
                              "the arm's measurements exact); default those of [sim] (docs/simulated-cell.md)")
    command.add_argument("--json", action="store_true", help="machine-readable summary")
    command.add_argument("--force", action="store_true", help="replace CELL even if it is of another cell or skin")


def _register_table(sub: argparse._SubParsersAction) -> None:
    table = sub.add_parser(
        "table", help="touch the bare table at three or more points and fit its plane (a cell calibration)",
        description="Touch the bare table with the skin at each --at point (default: four corners around the "
        "exploration area), fit the table plane to where the modules met it, and write the cell calibration.",
    )
    _add_cell_devices(table, arm_help="sim (default: a bare simulated table) or fri:HOST:PORT",
                      skin_help="sim (default), serial:URL or can:INTERFACE:CHANNEL")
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
    _add_cell_flags(table)
    table.set_defaults(func=run_table)


def _register_camera(sub: argparse._SubParsersAction) -> None:
    camera = sub.add_parser(
        "camera", help="find the depth camera's pose: a ball seen by the camera and touched by the skin",
        description="Put a ball at three to six places; at each the camera sees it and the skin touches it, and the "
        "rigid transform between the two sets of centres is the camera's pose in the base frame (a cell calibration).",
    )
    _add_cell_devices(camera, arm_help="sim (default)", skin_help="sim (default)")
    camera.add_argument("--places", type=argtypes.integer(3, 6), default=6, help="ball places (3 to 6, default 6)")
    camera.add_argument("--ball-radius", type=argtypes.number(0.01, 0.1, unit="m"), default=0.04, metavar="M",
                        help="the ball's radius (m, default 0.04)")
    camera.add_argument("--seed", type=argtypes.seed, default=0, help="simulated skin, arm and camera noise")
    # exploration.config.SimConfig's defaults, written out so that building the parser imports nothing more.
    camera.add_argument("--sim-camera-error-mm", type=argtypes.number(0.0, 50.0, unit="mm"), default=10.0, metavar="MM",
                        help="simulated cell: how far the camera is off its nominal mounting (default 10 mm, as sessions')")
    camera.add_argument("--sim-camera-error-deg", type=argtypes.number(0.0, 5.0, unit="deg"), default=1.0, metavar="DEG",
                        help="simulated cell: how far it is turned off its nominal mounting (default 1 degree, as sessions')")
    _add_cell_flags(camera)
    camera.set_defaults(func=run_camera)


def _register_show(sub: argparse._SubParsersAction) -> None:
    show = sub.add_parser("show", help="summarise a calibration file")
    show.add_argument("calibration", metavar="CAL")
    show.add_argument("--png", metavar="PATH", help="figure of module positions, nominal vs calibrated")
    show.add_argument("--json", action="store_true", help="print the file's parts as JSON (force models summarised)")
    show.add_argument("--force", action="store_true", help="replace --png if it exists")
    show.set_defaults(func=run_show)
