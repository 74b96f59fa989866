"""``vtac describe`` (point-cloud descriptors) and ``vtac equalize`` (MLS + voxel grid)."""

from __future__ import annotations

import argparse
import json
import time

from vtac import argtypes

DESCRIPTOR_NAMES = ("esf", "shot", "clue", "concat", "pfh", "fpfh", "si")
MAX_POINTS = 100_000  # recognition.equalize.MAX_POINTS, repeated so that --help needs no heavy import
MAX_POINTS_HELP = (
    f"cap on the points MLS takes (default {MAX_POINTS:,}, about 1 GB); a bigger cloud is voxel-reduced first, "
    "with a warning, or refused when even a voxel grid of the leaf leaves more"
)
ORIENTATIONS = ("centroid", "viewpoint", "up")


def register(subparsers: argparse._SubParsersAction) -> None:
    describe = subparsers.add_parser(
        "describe",
        help="compute a global descriptor of point clouds",
        description="Compute one global descriptor per cloud (equalized first unless --no-equalize), all in one process.",
    )
    describe.add_argument("clouds", nargs="+", metavar="CLOUD", help=".pcd, .ply, .xyz, .txt or .npy file (metres)")
    describe.add_argument("--descriptor", "-d", choices=DESCRIPTOR_NAMES, default="clue", help="descriptor (default clue)")
    describe.add_argument("--no-equalize", action="store_true", help="skip MLS + voxel-grid equalization")
    describe.add_argument("--max-points", type=int, default=MAX_POINTS, metavar="N", help=MAX_POINTS_HELP)
    describe.add_argument("--shot-radius", type=argtypes.positive, help="SHOT support radius, m (default: encloses the cloud)")
    describe.add_argument("--normal-radius", type=argtypes.positive, help="normal estimation radius, m (default 0.01)")
    describe.add_argument("--normal-orientation", choices=ORIENTATIONS, help="normal sign convention (default centroid)")
    describe.add_argument(
        "--viewpoint", type=argtypes.finite, nargs=3, metavar=("X", "Y", "Z"),
        help="viewpoint of --normal-orientation viewpoint, m",
    )
    describe.add_argument("--seed", type=argtypes.seed, help="sampler seed of ESF, CLUE, PFH, FPFH (default 0)")
    describe.add_argument("--json", action="store_true", help='one JSON object per line: {"path", "descriptor", "values"}')
    describe.set_defaults(func=run_describe)

    equalize = subparsers.add_parser(
        "equalize",
        help="MLS upsampling + voxel grid of a cloud",
        description="Equalize a cloud as the recognizer does: MLS (order 2, local-plane upsampling), then a voxel grid.",
    )
    equalize.add_argument("input", metavar="IN", help="input cloud")
    equalize.add_argument("output", metavar="OUT", help="output cloud (format from the suffix)")
    equalize.add_argument("--search-radius", type=argtypes.positive, default=0.06, help="MLS radius, m (default 0.06)")
    equalize.add_argument("--polynomial-order", type=int, default=2, choices=(0, 1, 2), help="MLS order (default 2)")
    equalize.add_argument("--upsampling-step", type=argtypes.positive, default=0.0003, help="lattice step, m (default 0.0003)")
    equalize.add_argument("--upsampling-radius", type=argtypes.positive, default=0.005, help="disc radius, m (default 0.005)")
    equalize.add_argument("--leaf", type=argtypes.positive, default=0.005, help="voxel size, m (default 0.005)")
    equalize.add_argument("--force", action="store_true", help="replace OUT if it exists")
    equalize.add_argument("--max-points", type=int, default=MAX_POINTS, metavar="N", help=MAX_POINTS_HELP)
    equalize.set_defaults(func=run_equalize)


def _descriptor_params(args: argparse.Namespace) -> dict[str, object]:
    from recognition.descriptors import DESCRIPTORS, DescriptorError

    accepted = set(DESCRIPTORS[args.descriptor]().get_params())
    given = {
        "shot_radius": ("--shot-radius", args.shot_radius),
        "normal_radius": ("--normal-radius", args.normal_radius),
        "normal_orientation": ("--normal-orientation", args.normal_orientation),
        "viewpoint": ("--viewpoint", tuple(args.viewpoint) if args.viewpoint else None),
        "seed": ("--seed", args.seed),
    }
    params: dict[str, object] = {}
    for key, (flag, value) in given.items():
        if value is None:
            continue
        if key not in accepted:
            raise DescriptorError(f"{flag} does not apply to the {args.descriptor} descriptor")
        params[key] = value
    return params


def _check_max_points(value: int) -> None:
    from recognition.equalize import EqualizationError

    if value < 1:
        raise EqualizationError(f"--max-points must be a positive number of points, got {value}")


def run_describe(args: argparse.Namespace) -> int:
    from recognition.cloud_checks import check_recognisable
    from recognition.clouds import load_points
    from recognition.descriptors import make_descriptor
    from recognition.equalize import Equalizer

    _check_max_points(args.max_points)
    descriptor = make_descriptor(args.descriptor, **_descriptor_params(args))
    equalizer = Equalizer(enabled=not args.no_equalize, max_points=args.max_points)
    for path in args.clouds:
        start = time.perf_counter()
        raw = load_points(path)
        if args.no_equalize and len(raw) > args.max_points:
            from vtac.cli import UsageError

            # Without equalization's pre-reduction, normals and SHOT take about 1 KB per point: refuse before them.
            raise UsageError(
                f"{path}: {len(raw)} points, above the cap of {args.max_points} (--max-points) for a descriptor of the raw "
                "cloud; leave out --no-equalize (equalization voxel-reduces big clouds) or raise --max-points"
            )
        check_recognisable(raw, path)
        points = equalizer.transform_one(raw)
        values = descriptor.compute(points)
        if args.json:
            print(json.dumps({"path": path, "descriptor": args.descriptor, "values": values.tolist()}), flush=True)
        else:
            head = " ".join(f"{v:.4g}" for v in values[:6])
            elapsed = time.perf_counter() - start
            print(f"{path}: {args.descriptor} ({len(values)}) from {len(points)} points in {elapsed:.3f} s: {head} ...")
    return 0


def run_equalize(args: argparse.Namespace) -> int:
    from recognition.cloud_checks import check_recognisable
    from recognition.clouds import check_cloud_output, load_points, write_cloud
    from recognition.equalize import equalize

    _check_max_points(args.max_points)
    check_cloud_output(args.output, overwrite=args.force)  # before the equalization
    points = load_points(args.input)
    check_recognisable(points, args.input)
    start = time.perf_counter()
    out = equalize(
        points,
        search_radius=args.search_radius,
        polynomial_order=args.polynomial_order,
        upsampling_step=args.upsampling_step,
        upsampling_radius=args.upsampling_radius,
        leaf=args.leaf,
        max_points=args.max_points,
    )
    elapsed = time.perf_counter() - start
    write_cloud(args.output, out, overwrite=args.force)
    print(f"{args.input}: {len(points)} points -> {len(out)} points in {args.output} ({elapsed:.3f} s)")
    return 0
