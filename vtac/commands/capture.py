"""``vtac capture`` (a simulated visual dataset) and ``vtac objects`` (the built-in objects)."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from vtac import argtypes


def register(subparsers: argparse._SubParsersAction) -> None:
    capture = subparsers.add_parser(
        "capture",
        help="capture a visual dataset with the simulated RGB-D camera",
        description="Render views of built-in objects with the simulated Xtion-like camera, remove the table plane, "
        "keep the object cluster and write DIR/<label>/NNN.pcd (like a person walking around the table with a camera).",
    )
    capture.add_argument(
        "--object", default="all", metavar="NAME",
        help="built-in object name, 'all' (default: the seed's 15), set:SET (a procedural set, see 'vtac objects'), "
        "SET/NAME, or a mesh file (STL, OBJ, PLY)",
    )
    capture.add_argument("--mesh-scale", type=argtypes.positive, default=1.0, metavar="S",
                         help="mesh units to metres (0.001 for mm)")
    capture.add_argument("--views", type=argtypes.positive_int, default=40, metavar="N", help="views per object (default 40)")
    capture.add_argument("--poses", type=argtypes.positive_int, default=2, metavar="P",
                         help="placements of each object on the table (default 2)")
    capture.add_argument("--seed", type=argtypes.seed, default=0, help="random seed (default 0)")
    capture.add_argument(
        "--frame",
        choices=("camera", "base"),
        default="camera",
        help="frame of the written clouds: the camera's own (default) or the robot base",
    )
    capture.add_argument(
        "--distance", type=argtypes.positive, nargs=2, default=(0.6, 1.0), metavar=("MIN", "MAX"),
        help="camera distance to the object, metres (default 0.6 1.0)",
    )
    capture.add_argument(
        "--elevation", type=argtypes.number(0.0, 90.0, unit="deg"), nargs=2, default=(35.0, 75.0), metavar=("MIN", "MAX"),
        help="camera elevation above the table, degrees (default 35 75)",
    )
    capture.add_argument(
        "--depth-noise", type=argtypes.non_negative, default=1.0, metavar="SCALE",
        help="multiply the depth sensor's disparity and lateral noise (default 1: Xtion-like)",
    )
    capture.add_argument("-j", "--jobs", type=argtypes.positive_int, default=1, metavar="N",
                         help="worker processes, one object each (default 1)")
    capture.add_argument("-o", "--output", required=True, metavar="DIR", help="dataset directory")
    capture.add_argument("--force", action="store_true",
                         help="replace the clouds of the captured objects if DIR already holds some")
    capture.set_defaults(func=run_capture)

    objects = subparsers.add_parser("objects", help="list the built-in objects and their dimensions")
    objects.add_argument("--json", action="store_true", help="one JSON object per line")
    objects.set_defaults(func=run_objects)


def run_capture(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from drivers.errors import ConfigError
    from drivers.sim.camera import ViewRig, capture_dataset
    from drivers.sim.catalog import is_object_name
    from drivers.sim.object_sets import object_set_names, set_members
    from drivers.sim.objects import MESH_SUFFIXES, ObjectModel, builtin_object_names, load_object
    from vtac.cli import UsageError

    models: dict[str, ObjectModel | None]
    if args.object == "all":
        models = dict.fromkeys(builtin_object_names())
    elif args.object.startswith("set:"):
        set_name = args.object[4:]
        if set_name == "seed":
            models = dict.fromkeys(builtin_object_names())
        elif set_name in object_set_names():
            models = dict.fromkeys(set_members(set_name))
        else:
            raise UsageError(f"unknown object set {set_name!r}; sets: seed, {', '.join(object_set_names())}")
    elif Path(args.object).suffix.lower() in MESH_SUFFIXES:
        user = load_object(args.object, scale=args.mesh_scale)
        models = {user.name: user}
    elif is_object_name(args.object):
        models = {args.object: None}
    else:
        raise UsageError(f"unknown object {args.object!r}; see 'vtac objects', or give a mesh file")
    try:
        rig = ViewRig(tuple(args.distance), tuple(args.elevation), args.depth_noise)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    names = list(models)
    if args.views <= 0 or args.poses <= 0 or args.views < args.poses:
        raise UsageError("--views and --poses must be positive, with at least one view per pose")
    if args.jobs < 1:
        raise UsageError("--jobs must be at least 1")
    output = check_dataset_output(args.output, names, args.views, overwrite=args.force)
    from rich.console import Console

    console = Console(file=sys.stderr)
    columns = (TextColumn("{task.description:<14}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=False) as progress:
        task = progress.add_task("capture", total=len(names) * args.views)

        def advance(label: str, n: int) -> None:
            progress.update(task, description=label, advance=n)

        write = functools.partial(write_view, overwrite=args.force)  # picklable, for the worker processes
        written = capture_dataset(
            models, output, write, args.views, args.poses, args.seed, args.frame, args.jobs, advance, rig=rig
        )
    print(f"wrote {written} clouds of {len(names)} objects to {output}", file=sys.stderr)
    return 0


def write_view(path, view, *, overwrite: bool = False) -> None:  # type: ignore[no-untyped-def]  # (Path, CapturedView)
    """Write one captured view: its cloud and its geometry sidecar (the table plane removed, the camera's position).

    Module level: ``capture -j N`` calls it in worker processes. Existing files only with ``overwrite``.
    """
    import numpy as np

    from recognition.clouds import write_cloud
    from recognition.geometry import CloudGeometry, write_geometry

    write_cloud(path, view.points, overwrite=overwrite)
    pose = np.eye(4) if view.frame == "camera" else view.T_base_camera
    geometry = CloudGeometry.of_camera_view(view.frame, view.table_normal, view.table_offset, pose)
    write_geometry(path, geometry, overwrite=overwrite)


def check_dataset_output(directory: str, labels: list[str], views: int, *, overwrite: bool) -> Path:
    """Check, before any rendering, that ``directory/<label>/NNN.pcd`` and its sidecar ``NNN.json`` may be written.

    An object that already has clouds in ``directory`` is refused unless ``overwrite``: replacing some of
    them would silently mix two captures. With ``overwrite``, clouds beyond the ``views`` written stay
    and are named in a note.
    """
    from drivers.sim.camera import _label_dir
    from outputs import OutputExistsError, check_output_dir
    from recognition.clouds import CLOUD_SUFFIXES

    output = check_output_dir(directory)
    for label in labels:
        folder = output / _label_dir(label)
        names = [f"{index:03d}.pcd" for index in range(views)]
        sidecars = [f"{index:03d}.json" for index in range(views)]
        check_output_dir(folder, names + sidecars, overwrite=True)  # no special file among them, whatever --force says
        existing = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in CLOUD_SUFFIXES) if folder.is_dir() else []
        if existing and not overwrite:
            raise OutputExistsError(f"{folder}: holds {len(existing)} clouds already (give --force to replace them)")
        others = sorted(set(existing) - set(names))
        if others:
            print(f"vtac capture: note: {folder} keeps {len(others)} clouds this capture does not replace "
                  f"({others[0]}{', ...' if len(others) > 1 else ''})", file=sys.stderr)
    return output


def run_objects(args: argparse.Namespace) -> int:
    from drivers.sim.object_sets import OBJECT_SETS
    from drivers.sim.objects import BUILTIN_OBJECTS

    builders = dict(BUILTIN_OBJECTS)
    for set_name, members in OBJECT_SETS.items():
        builders.update({f"{set_name}/{name}": build for name, build in members.items()})
    for name, build in builders.items():
        model = build()
        length, width, height = (float(v) for v in model.dimensions)
        if args.json:
            print(
                json.dumps(
                    {
                        "name": name, "set": name.partition("/")[0] if "/" in name else "seed",
                        "length_m": length, "width_m": width, "height_m": height, "description": model.description,
                    }
                )
            )
        else:
            print(f"{name:<24} {length * 1e3:6.1f} x {width * 1e3:5.1f} x {height * 1e3:5.1f} mm  {model.description}")
    return 0
