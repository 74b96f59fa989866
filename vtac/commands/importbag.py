"""``vtac import``: a real camera's ROS recordings (PointCloud2 in a rosbag2 or ROS 1 bag) as a visual dataset."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from vtac import argtypes


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "import",
        help="import the PointCloud2 clouds of a ROS bag as DATASET/LABEL/NNN.pcd",
        description="Read sensor_msgs/msg/PointCloud2 messages from a rosbag2 recording (MCAP or SQLite: its directory "
        "or one of its files) or a ROS 1 .bag and write one cloud per message into a visual dataset folder; "
        "--segment removes the table plane and keeps the object cluster as 'vtac capture' does.",
    )
    parser.add_argument("bag", metavar="BAG", help="rosbag2 directory (or a file of it) or ROS 1 .bag file")
    parser.add_argument("--topic", required=True, metavar="TOPIC", help="PointCloud2 topic, e.g. /camera/depth/color/points")
    parser.add_argument("-o", "--output", required=True, metavar="DATASET/LABEL", help="the object's folder in the dataset")
    parser.add_argument("--segment", action="store_true",
                        help="remove the table plane and keep the largest cluster (clouds in the camera's optical frame)")
    parser.add_argument("--every", type=argtypes.positive_int, default=1, metavar="N",
                        help="keep every N-th message (a 30 Hz camera gives near-identical neighbours)")
    parser.add_argument("--max", type=argtypes.positive_int, metavar="N", help="stop after N clouds")
    parser.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the segmentation's RANSAC (default 0)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument("--force", action="store_true", help="replace the clouds LABEL already holds")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from drivers.camera.rosbag import read_bag_clouds
    from drivers.camera.segmentation import SegmentationError, segment_object
    from outputs import OutputExistsError, check_output_dir
    from recognition.clouds import CLOUD_SUFFIXES, write_cloud
    from recognition.geometry import CloudGeometry, sidecar_path, write_geometry
    from vtac.cli import UsageError

    folder = check_output_dir(args.output)
    if folder.name in ("", ".", ".."):
        raise UsageError(f"{args.output}: give DATASET/LABEL, the folder is the object's label")
    existing = sorted(p for p in folder.iterdir() if p.suffix.lower() in CLOUD_SUFFIXES) if folder.is_dir() else []
    if existing and not args.force:
        raise OutputExistsError(f"{folder}: holds {len(existing)} clouds already (give --force to replace them)")
    started = time.monotonic()
    written: list[Path] = []
    skipped = 0
    read = 0
    rng = np.random.default_rng(args.seed)
    try:
        for cloud in read_bag_clouds(args.bag, args.topic):
            read += 1
            if cloud.index % args.every:
                continue
            count = sum(1 for p in written if p.suffix == ".pcd")
            if args.max is not None and count >= args.max:
                break
            path = folder / f"{count:03d}.pcd"
            if args.segment:
                try:
                    points, (normal, offset) = segment_object(cloud.points, seed=rng)
                except SegmentationError as exc:
                    skipped += 1
                    print(f"vtac import: warning: message {cloud.index}: no object cluster ({exc}); skipped", file=sys.stderr)
                    continue
                write_cloud(path, points, overwrite=args.force)
                written.append(path)
                geometry = CloudGeometry.of_camera_view("camera", normal, float(offset), np.eye(4))
                written.append(write_geometry(path, geometry, overwrite=args.force))
            else:
                if len(cloud.points) == 0:
                    skipped += 1
                    continue
                written.append(write_cloud(path, cloud.points, overwrite=args.force))
    except BaseException:
        for path in written:  # the files of this import only: a half-imported label is worse than none
            path.unlink(missing_ok=True)
        raise
    clouds = [p for p in written if p.suffix == ".pcd"]
    if not clouds:
        raise UsageError(f"{args.bag}: no cloud written from {args.topic} ({read} messages, {skipped} without an object)")
    summary = {
        "output": str(folder), "clouds": len(clouds), "messages": read, "skipped": skipped,
        "sidecars": sum(1 for p in clouds if sidecar_path(p).is_file()) if args.segment else 0,
        "seconds": round(time.monotonic() - started, 3),
    }  # fmt: skip
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        print(f"wrote {len(clouds)} clouds of {read} messages on {args.topic} to {folder}"
              + (f" ({skipped} skipped)" if skipped else ""), file=sys.stderr)  # fmt: skip
    return 0
